prior_profile: bags/simulated/example_output/subject.yaml
output_profile: bags/simulated/example_output/subject.yaml
fits:
- test_kind: isometric
  r_squared: 0.9999989322347915
  rms_residual: 0.014048885633539407
  residual_unit: N m
  n_samples: 5
  n_effective: 5.0
  converged: true
  not_identifiable: []
  warnings: []
  estimates:
    muscles.knee_extensor.max_torque_nm:
      value: 76.29164716968323
      std_error: 0.013634580479942498
      ci95:
      - 76.26492339194255
      - 76.31837094742392
      initial: 105.0
      bounds:
      - -.inf
      - .inf
      unit: N m
      identifiable: true
      reason: ''
    muscles.knee_extensor.torque_angle.a0:
      value: 0.263254692519439
      std_error: 0.0005073504868008831
      ci95:
      - 0.2622602855653093
      - 0.2642490994735687
      initial: 0.133
      bounds:
      - -.inf
      - .inf
      unit: '1'
      identifiable: true
      reason: ''
    muscles.knee_extensor.torque_angle.a1_per_rad:
      value: 1.3608378075221101
      std_error: 0.001290876626075148
      ci95:
      - 1.3583076893350028
      - 1.3633679257092175
      initial: 1.495
      bounds:
      - -.inf
      - .inf
      unit: 1/rad
      identifiable: true
      reason: ''
    muscles.knee_extensor.torque_angle.a2_per_rad2:
      value: -0.6283988237110169
      std_error: 0.000815882277916082
      ci95:
      - -0.6299979529757324
      - -0.6267996944463013
      initial: -0.66
      bounds:
      - -.inf
      - .inf
      unit: 1/rad^2
      identifiable: true
      reason: ''
