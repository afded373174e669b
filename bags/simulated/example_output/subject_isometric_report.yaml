prior_profile: bags/simulated/example_output/subject.yaml
output_profile: bags/simulated/example_output/subject.yaml
fits:
- test_kind: isometric
  r_squared: 0.9999989322347915
  rms_residual: 0.014048885633544402
  residual_unit: N m
  n_samples: 5
  n_effective: 5.0
  converged: true
  not_identifiable: []
  warnings: []
  estimates:
    muscles.knee_extensor.max_torque_nm:
      value: 76.29164716916588
      std_error: 0.013634580552739506
      ci95:
      - 76.26492339128251
      - 76.31837094704926
      initial: 105.0
      bounds:
      - -.inf
      - .inf
      unit: N m
      identifiable: true
      reason: ''
    muscles.knee_extensor.torque_angle.a0:
      value: 0.26325469257050366
      std_error: 0.0005073504743669041
      ci95:
      - 0.26226028564074455
      - 0.26424909950026276
      initial: 0.133
      bounds:
      - -.inf
      - .inf
      unit: '1'
      identifiable: true
      reason: ''
    muscles.knee_extensor.torque_angle.a1_per_rad:
      value: 1.3608378074058047
      std_error: 0.0012908765242464187
      ci95:
      - 1.3583076894182817
      - 1.3633679253933277
      initial: 1.495
      bounds:
      - -.inf
      - .inf
      unit: 1/rad
      identifiable: true
      reason: ''
    muscles.knee_extensor.torque_angle.a2_per_rad2:
      value: -0.6283988236471583
      std_error: 0.000815882201201356
      ci95:
      - -0.6299979527615129
      - -0.6267996945328036
      initial: -0.66
      bounds:
      - -.inf
      - .inf
      unit: 1/rad^2
      identifiable: true
      reason: ''
