prior_profile: bags/simulated/example_output/subject.yaml
output_profile: bags/simulated/example_output/subject.yaml
fits:
- test_kind: isokinetic
  r_squared: 0.9991082916951609
  rms_residual: 0.594353849556757
  residual_unit: N m
  n_samples: 2548
  n_effective: 2195.563818648342
  converged: true
  not_identifiable: []
  warnings: []
  estimates:
    muscles.knee_extensor.torque_velocity.b1_s_per_rad:
      value: -0.2203873647348189
      std_error: 0.00019538952143203695
      ci95:
      - -0.22077053267862892
      - -0.22000419679100888
      initial: -0.165
      bounds:
      - -2.0
      - 0.0
      unit: s/rad
      identifiable: true
      reason: ''
    knee_extensor.strength_scale:
      value: 1.0003132557952878
      std_error: 0.00020592810813905343
      ci95:
      - 0.9999094211925414
      - 1.0007170903980342
      initial: 1.0
      bounds:
      - 0.2
      - 5.0
      unit: '1'
      identifiable: true
      reason: ''
    muscles.knee_extensor.torque_velocity.max_factor:
      value: 1.4003373224260096
      std_error: 0.0006724980108299252
      ci95:
      - 1.399018522532661
      - 1.4016561223193582
      initial: 1.5
      bounds:
      - 1.0
      - 2.0
      unit: '1'
      identifiable: true
      reason: ''
