prior_profile: bags/simulated/example_output/subject.yaml
output_profile: bags/simulated/example_output/subject.yaml
fits:
- test_kind: isokinetic
  r_squared: 0.9991109770509542
  rms_residual: 0.5922069540887005
  residual_unit: N m
  n_samples: 2662
  n_effective: 2300.283954873277
  converged: true
  not_identifiable: []
  warnings: []
  estimates:
    muscles.knee_extensor.torque_velocity.b1_s_per_rad:
      value: -0.22038695877795067
      std_error: 0.00019440447754310385
      ci95:
      - -0.2207681854065521
      - -0.22000573214934924
      initial: -0.165
      bounds:
      - -2.0
      - 0.0
      unit: s/rad
      identifiable: true
      reason: ''
    knee_extensor.strength_scale:
      value: 1.0002978023097067
      std_error: 0.0002012864256046422
      ci95:
      - 0.9999030802004925
      - 1.0006925244189209
      initial: 1.0
      bounds:
      - 0.2
      - 5.0
      unit: '1'
      identifiable: true
      reason: ''
    muscles.knee_extensor.torque_velocity.max_factor:
      value: 1.4003589560760785
      std_error: 0.0006669717821941412
      ci95:
      - 1.3990510263045444
      - 1.4016668858476127
      initial: 1.5
      bounds:
      - 1.0
      - 2.0
      unit: '1'
      identifiable: true
      reason: ''
