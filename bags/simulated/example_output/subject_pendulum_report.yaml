prior_profile: /work/main/install/fes_model/share/fes_model/config/subjects/paraplegic_t10.yaml
output_profile: bags/simulated/example_output/subject.yaml
fits:
- test_kind: pendulum
  r_squared: 0.990855779240783
  rms_residual: 0.46207454231200995
  residual_unit: N m
  n_samples: 2284
  n_effective: 177.15047482942467
  converged: true
  not_identifiable: []
  warnings: []
  estimates:
    passive.hip.c1_nm:
      value: 3.4946200780825585
      std_error: 0.06891227328973024
      ci95:
      - 3.358581201286613
      - 3.6306589548785038
      initial: 4.329707553
      bounds:
      - 0.0
      - 200.0
      unit: N m
      identifiable: true
      reason: ''
    passive.hip.c3_nm:
      value: 4.4294076093149535
      std_error: 0.10792841177967999
      ci95:
      - 4.216347450188466
      - 4.642467768441441
      initial: 3.82018939
      bounds:
      - 0.0
      - 200.0
      unit: N m
      identifiable: true
      reason: ''
    passive.hip.c5_nm:
      value: 6.899606623885652
      std_error: 0.20767425892120214
      ci95:
      - 6.4896394065179885
      - 7.309573841253315
      initial: 8.072
      bounds:
      - -60.0
      - 60.0
      unit: N m
      identifiable: true
      reason: ''
    passive.hip.damping_nm_s_per_rad:
      value: 1.604435399758025
      std_error: 0.03829505988445412
      ci95:
      - 1.5288375898931315
      - 1.6800332096229185
      initial: 1.0
      bounds:
      - 0.0
      - 20.0
      unit: N m s/rad
      identifiable: true
      reason: ''
    passive.knee.c1_nm:
      value: 7.891880571683027
      std_error: 0.5696569672752183
      ci95:
      - 6.767327712117818
      - 9.016433431248236
      initial: 6.049647464
      bounds:
      - 0.0
      - 200.0
      unit: N m
      identifiable: true
      reason: ''
    passive.knee.c5_nm:
      value: -3.9306378084999993
      std_error: 0.24654360070485254
      ci95:
      - -4.417336518613724
      - -3.4439390983862745
      initial: -4.82
      bounds:
      - -60.0
      - 60.0
      unit: N m
      identifiable: true
      reason: ''
    passive.knee.c7_nm:
      value: 6.357751807917368
      std_error: 0.6811317881919219
      ci95:
      - 5.013137866274962
      - 7.702365749559774
      initial: 9.207330866
      bounds:
      - 0.0
      - 200.0
      unit: N m
      identifiable: true
      reason: ''
    passive.knee.damping_nm_s_per_rad:
      value: 0.9113241626502676
      std_error: 0.040158056837250634
      ci95:
      - 0.8320486332612023
      - 0.990599692039333
      initial: 1.53
      bounds:
      - 0.0
      - 20.0
      unit: N m s/rad
      identifiable: true
      reason: ''
