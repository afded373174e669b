prior_profile: bags/simulated/example_output/subject.yaml
output_profile: bags/simulated/example_output/subject.yaml
fits:
- test_kind: activation
  r_squared: 0.9997282410379851
  rms_residual: 0.5004942871921464
  residual_unit: N m
  n_samples: 4556
  n_effective: 4556.0
  converged: true
  not_identifiable: []
  warnings: []
  estimates:
    muscles.knee_extensor.activation.pole_hz:
      value: 2.2023042956618504
      std_error: 0.004096071630426501
      ci95:
      - 2.1942740066267326
      - 2.210334584696968
      initial: 3.0
      bounds:
      - 0.2
      - 10.0
      unit: Hz
      identifiable: true
      reason: ''
    muscles.knee_extensor.activation.delay_s:
      value: 0.029835973752184348
      std_error: 0.00022930808624957154
      ci95:
      - 0.029386418574243747
      - 0.03028552893012495
      initial: 0.04
      bounds:
      - 0.0
      - 0.2
      unit: s
      identifiable: true
      reason: ''
    muscles.knee_extensor.recruitment.threshold_us:
      value: 100.01206758604303
      std_error: 0.12558257999671607
      ci95:
      - 99.76586475900788
      - 100.25827041307818
      initial: 80.0
      bounds:
      - 0.0
      - 500.0
      unit: us
      identifiable: true
      reason: ''
    muscles.knee_extensor.recruitment.saturation_us:
      value: 379.98021233998105
      std_error: 0.12764296236571512
      ci95:
      - 379.7299701631887
      - 380.2304545167734
      initial: 450.0
      bounds:
      - 1.0
      - 500.0
      unit: us
      identifiable: true
      reason: ''
    knee_extensor.baseline_nm:
      value: -10.653887228401793
      std_error: 0.011613933804236764
      ci95:
      - -10.676656177213617
      - -10.631118279589968
      initial: -10.591939959131391
      bounds:
      - -510.59193995913137
      - 489.40806004086863
      unit: N m
      identifiable: true
      reason: ''
    knee_extensor.gain_nm:
      value: 76.00983616300863
      std_error: 0.02119206925143673
      ci95:
      - 75.96828941854324
      - 76.05138290747402
      initial: 77.75089201149169
      bounds:
      - 0.0
      - 1000.0
      unit: N m
      identifiable: true
      reason: ''
