prior_profile: bags/simulated/example_output/subject.yaml
output_profile: bags/simulated/example_output/subject.yaml
fits:
- test_kind: activation
  r_squared: 0.9997282410379851
  rms_residual: 0.5004942871921899
  residual_unit: N m
  n_samples: 4556
  n_effective: 4556.0
  converged: true
  not_identifiable: []
  warnings: []
  estimates:
    muscles.knee_extensor.activation.pole_hz:
      value: 2.2023042957168397
      std_error: 0.004096071638892357
      ci95:
      - 2.1942740066651245
      - 2.210334584768555
      initial: 3.0
      bounds:
      - 0.2
      - 10.0
      unit: Hz
      identifiable: true
      reason: ''
    muscles.knee_extensor.activation.delay_s:
      value: 0.029835973754758185
      std_error: 0.00022930808632593583
      ci95:
      - 0.029386418576667874
      - 0.030285528932848495
      initial: 0.04
      bounds:
      - 0.0
      - 0.2
      unit: s
      identifiable: true
      reason: ''
    muscles.knee_extensor.recruitment.threshold_us:
      value: 100.01206758725253
      std_error: 0.12558258013379572
      ci95:
      - 99.76586475994864
      - 100.25827041455642
      initial: 80.0
      bounds:
      - 0.0
      - 500.0
      unit: us
      identifiable: true
      reason: ''
    muscles.knee_extensor.recruitment.saturation_us:
      value: 379.9802123398872
      std_error: 0.12764296202108824
      ci95:
      - 379.7299701637705
      - 380.23045451600393
      initial: 450.0
      bounds:
      - 1.0
      - 500.0
      unit: us
      identifiable: true
      reason: ''
    knee_extensor.baseline_nm:
      value: -10.653887228480766
      std_error: 0.011613933806316768
      ci95:
      - -10.67665617729667
      - -10.631118279664863
      initial: -10.591939959131395
      bounds:
      - -510.5919399591314
      - 489.4080600408686
      unit: N m
      identifiable: true
      reason: ''
    knee_extensor.gain_nm:
      value: 76.00983616301428
      std_error: 0.021192069260817167
      ci95:
      - 75.9682894185305
      - 76.05138290749807
      initial: 77.75089201149177
      bounds:
      - 0.0
      - 1000.0
      unit: N m
      identifiable: true
      reason: ''
