# Subject profile: paraplegic, incomplete T10 lesion (the paper's second subject).
# ASSUMPTIONS (stated, not published for this subject): body 75 kg / 1.75 m as the able-bodied
# profile (the paper gives no anthropometrics); joint torques 50 % of able-bodied (the paper:
# 'generated 50 % of the able-bodied joint torques'); same torque-angle/velocity shapes; same
# passive moments (spasticity not modelled); knee damping during FES 1.53 N m s/rad.
# Every parameter: unit in the key name, source in the comment. Loaded and validated by
# fes_model.profile.load_profile('able_bodied'). Sign conventions: fes_model.conventions
# (angles in rad, flexion positive; passive moments flexion positive).
name: paraplegic_t10
description: >-
  Paraplegic (incomplete T10), modelled as the 75 kg / 1.75 m adult with 50 % of the
  able-bodied joint torques, faster activation (SCI quadriceps torque rise ~80 ms vs ~120 ms),
  damping measured during FES, higher recruitment threshold. Assumptions listed in comments.
body:
  mass_kg: 75.0          # the paper's / Anderson et al. 2007 reference subject
  height_m: 1.75         # idem
gravity_m_s2: 9.80665    # standard gravity
segments:
  # Winter 2009 Table 4.1 (Dempster): fes_model.anthropometry.winter_segment('thigh', 75, 1.75)
  thigh:
    mass_kg: 7.5                          # 0.100 M
    length_m: 0.42875                     # 0.245 H
    com_from_proximal_m: 0.18564875       # 0.433 L from the hip
    inertia_com_kg_m2: 0.14383831079      # m (0.323 L)^2
  # Winter 'leg' = shank + foot (knee to ankle length)
  shank_foot:
    mass_kg: 4.575                        # 0.061 M
    length_m: 0.4305                      # 0.246 H
    com_from_proximal_m: 0.260883         # 0.606 L from the knee
    inertia_com_kg_m2: 0.14673174123      # m (0.416 L)^2
passive:
  # Riener and Edrich 1999 (J Biomech 32:539-544) hip moment, other joints at 0, converted to
  # rad: exp(1.4655 - 0.0750 phiH) - exp(1.3403 + 0.0305 phiH) + 8.072 (phi in deg).
  hip:
    c1_nm: 4.329707553                    # exp(1.4655)
    c2_per_rad: -4.297183463              # -0.0750 per deg
    c3_nm: 3.820189390                    # exp(1.3403)
    c4_per_rad: 1.747521275               # 0.0305 per deg
    c5_nm: 8.072                          # Riener and Edrich 1999
    c6_nm_per_rad: 0.0                    # no linear term in Riener's fit
    c7_nm: 0.0                            # no hyperextension stop at the hip
    c8_per_rad: 0.0
    damping_nm_s_per_rad: 1.0             # ASSUMPTION: no published hip damping (0.5-2)
  # Riener and Edrich 1999 knee moment, other joints at 0: exp(1.800 - 0.0352 phiK)
  # - exp(-3.971 + 0.0495 phiK) - 4.820 + exp(2.220 - 0.150 phiK) (phi in deg).
  knee:
    c1_nm: 6.049647464                    # exp(1.800)
    c2_per_rad: -2.016811439              # -0.0352 per deg
    c3_nm: 0.018854569                    # exp(-3.971)
    c4_per_rad: 2.836141086               # 0.0495 per deg
    c5_nm: -4.820                         # Riener and Edrich 1999
    c6_nm_per_rad: 0.0                    # no linear term in Riener's fit
    c7_nm: 9.207330866                    # exp(2.220): hyperextension stop (extra slot)
    c8_per_rad: -8.594366927              # -0.150 per deg
    damping_nm_s_per_rad: 1.53            # during FES, pendulum tests in paraplegics
                                          # (1.53 +- 1.03)
muscles:
  # Strength and torque-angle/velocity: Anderson, Madigan, Nussbaum 2007 (young male):
  # f(phi) = a0 + a1 phi + a2 phi^2 (normalized, rad, flexion positive: maxima at the tabulated
  # angles, checked by test); torque-velocity G = 1 + b1 v_shortening.
  # max_factor (eccentric bound of G) 1.5: ASSUMPTION (Hill-type eccentric plateau 1.3-1.8).
  # Activation (eq. 4): ASSUMPTION pole 3 Hz = 2 Hz x 120/80 (SCI torque rise ~80 ms vs
  # ~120 ms able-bodied), top of the paper's 1-3 Hz; delay 40 ms (paper range 20-50 ms).
  # Recruitment: ASSUMPTION (higher than able-bodied, within docs/model.md ranges): current
  # fixed 80 mA, pulse-width threshold 80 us, saturation 450 us, 33 Hz; current-modulation
  # alternative at 300 us: 20 mA -> 100 mA.
  hip_flexor:
    max_torque_nm: 73.0  # 50 % of Anderson 2007 146 N m at -12 deg
    torque_angle: {a0: 0.969, a1_per_rad: -0.097, a2_per_rad2: -0.227}
    torque_velocity: {b1_s_per_rad: -0.119, max_factor: 1.5}
    activation: {pole_hz: 3.0, delay_s: 0.040}
    recruitment: &recruitment_sci
      modulation: pulse_width
      threshold_us: 80.0
      saturation_us: 450.0
      current_ma: 80.0
      threshold_ma: 20.0
      saturation_ma: 100.0
      pulse_width_us: 300.0
      frequency_hz: 33.0
  hip_extensor:
    max_torque_nm: 103.5  # 50 % of Anderson 2007 207 N m at 53 deg
    torque_angle: {a0: 0.647, a1_per_rad: 0.713, a2_per_rad2: -0.383}
    torque_velocity: {b1_s_per_rad: -0.158, max_factor: 1.5}
    activation: {pole_hz: 3.0, delay_s: 0.040}
    recruitment: *recruitment_sci
  knee_flexor:
    max_torque_nm: 56.0  # 50 % of Anderson 2007 112 N m at 30 deg
    torque_angle: {a0: 0.894, a1_per_rad: 0.329, a2_per_rad2: -0.315}
    torque_velocity: {b1_s_per_rad: -0.125, max_factor: 1.5}
    activation: {pole_hz: 3.0, delay_s: 0.040}
    recruitment: *recruitment_sci
  knee_extensor:
    max_torque_nm: 105.0  # 50 % of Anderson 2007 210 N m at 65 deg
    torque_angle: {a0: 0.133, a1_per_rad: 1.495, a2_per_rad2: -0.660}
    torque_velocity: {b1_s_per_rad: -0.165, max_factor: 1.5}
    activation: {pole_hz: 3.0, delay_s: 0.040}
    recruitment: *recruitment_sci
fatigue:
  # Riener, Quintern, Schmidt 1996 form. ASSUMPTION: chronic SCI torque falls ~67 % after 180
  # contractions (~90 s of activation): exp(-90 s / 80 s) ~ 0.33; slow recovery.
  fatigue_time_constant_s: 80.0
  recovery_time_constant_s: 300.0
  fitness_min: 0.05
