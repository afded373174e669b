# ROS parameters of every node for the subject profile 'able_bodied' (node_name: ros__parameters: form).
# Load with:  --ros-args --params-file config/params/able_bodied.yaml
# The subject's model, recruitment and stimulation calibration are in config/subjects/able_bodied.yaml.

plant:
  ros__parameters:
    subject_profile: able_bodied     # the simulated ('true') person, config/subjects/
    physics_rate_hz: 1000.0            # integration step rate, Hz
    publish_rate_hz: 100.0             # tick and LegState/JointState rate, Hz (physics 1 kHz)
    input_mode: excitation             # 'excitation' (MuscleExcitation) or 'stimulation'
    input_timeout_s: 0.1               # hold a silent excitation this long, s ...
    stale_decay_time_constant_s: 0.05  # ... then decay it to zero with this time constant, s
    plan_hold_max_s: 0.3               # s, a late excitation's plan is played this long (as the bridge)
    gait_timeout_s: 0.5                # then: fixed hip, no GRF, trunk angle held
    grf_point: world                   # GRF at the recorded CoP ('world') or 'body_fixed'
    fatigue: false                     # Riener-form fatigue (fitness), off by default
    initial_hip_angle_rad: 0.0
    initial_hip_velocity_rad_s: 0.0
    initial_knee_angle_rad: 0.0
    initial_knee_velocity_rad_s: 0.0
    publish_clock: false               # publish /clock (sim-time mode)
    real_time_factor: 1.0              # simulated s per wall s of the tick timer
    hold_until_start: true             # leg held after start/reset until gait or command
    catch_up: true                     # keep pace with the wall clock after late ticks
    max_catch_up_s: 0.05               # longer lags (the machine stalled) are waited out, s
    lock_step: false                   # advance lock_step_period_s per command instead
    lock_step_period_s: 0.02           # s

controller:
  ros__parameters:
    subject_profile: able_bodied
    solver: fast                 # 'fast' (real-time iteration) | 'ipopt' (to convergence)
    model: full                  # 'full' (activation states) | 'reduced' (4 states)
    horizon_steps: 25            # 25 x 20 ms = 0.5 s
    step_s: 0.02                 # s, the stimulation update period
    substeps: 4                  # RK4 substeps per step (5 ms: the model is stiff at 20 ms)
    # s, command path latency added to the muscle delays in the prediction (a 5 ms substep
    # grid): set at least the path's upper percentiles, not its median. Leg state -> delivered
    # stimulation takes 2-4 ms p50 on a quiet Intel 2-core VM, 4-7 ms p50 and 10-15 ms p99 on
    # the AMD one (loop_latency benchmark). Modelled shorter than it is, the controller trusts
    # a brake that comes later than it plans: after a 300 ms stall in stance the knee
    # hyperextended (to -15 deg) in 7 of 8 runs with 5 ms, in none with 10 ms (README, "The
    # real-time loop"); unstalled, 10 ms costs about 0.4 deg knee RMS. Measure it on your set-up.
    command_latency_s: 0.010
    lambda1: 0.5                 # eq. 8 weights as in the paper
    lambda2: 0.5
    control_rate_hz: 50.0        # Hz
    max_consecutive_failures: 5
    state_timeout_s: 0.1         # s
    plan_hold_max_s: 0.3         # s, the bridge's (and plant's) plan hold: missed steps after a
                                 # stall are accounted with the plan rows they played
    use_delivered_stimulation: true  # what the bridge delivered when its limits changed the last
                                     # command (/fes/stimulation/limited) replaces it

stimulator_bridge:
  ros__parameters:
    subject_profile: able_bodied
    # Safety limits below are read-only parameters (fixed at start). Recruitment calibration:
    # saturation 350 us at 60 mA (config/subjects/able_bodied.yaml);
    # the bridge refuses to configure when full excitation would need more than these limits.
    transport: mock                    # 'mock' (in-process RehaStim2) or 'serial' (ScienceMode2)
    serial_port: ''                    # e.g. /dev/ttyUSB0, or the sciencemode2_emulator pty
    autostart: true
    channel_numbers: [1, 2, 3, 4]      # RehaStim2 channels (module A) of bridge channels 0-3
    channel_muscles: [0, 1, 2, 3]      # hip flexor, hip extensor, knee flexor, knee extensor
    max_pulse_width_us: [400.0, 400.0, 400.0, 400.0]
    max_current_ma: [70.0, 70.0, 70.0, 70.0]
    # Rate limits act per delivered update from the delivered value, onsets included: an update
    # raises a channel by at most rate x min(time since the previous update, rate_limit_period_s).
    max_pulse_width_rate_us_per_s: [5000.0, 5000.0, 5000.0, 5000.0]   # 100 us per 20 ms step
    # Pulse-width modulation at fixed current: the current may reach its calibrated value within
    # one 20 ms step when a channel starts (a 40 mA/step ramp made the first pulses of every
    # burst sub-threshold); the modulated pulse width stays limited to 100 us per step.
    max_current_rate_ma_per_s: [5000.0, 5000.0, 5000.0, 5000.0]       # 100 mA per 20 ms step
    rate_limit_period_s: 0.02          # s, the control period (the credit of one update)
    # Charge limits. Full excitation: 350 us at 60 mA = 21 uC, 33 Hz single pulses = 693 uC/s;
    # triplets or a higher frequency_hz at the same pulses are refused at configure.
    max_charge_per_pulse_uc: [28.0, 28.0, 28.0, 28.0]            # uC per pulse phase
    max_charge_per_s_uc: [1000.0, 1000.0, 1000.0, 1000.0]        # uC per second
    command_source_node: controller    # the only node whose excitations are accepted
    # s: when the next excitation is late by more than one period, the plan the controller sent
    # with the last one is played forward (every limit applies) for at most this long; then the
    # dead-man stops the output
    plan_hold_max_s: 0.3
    deadman_timeout_s: 0.1             # five 20 ms periods, the plant's input_timeout_s: on a loaded PC
                                       # commands come up to ~45 ms apart; at 40 ms the output
                                       # dropped to zero for a few ms several times a second
    frequency_hz: 0.0                  # 0 = calibration frequency of the subject (33 Hz)
    pulse_modes: [single, single, single, single]
    inter_pulse_interval_s: 0.008      # doublets/triplets only; RehaStim2 minimum 8 ms
    ack_timeout_s: 0.1                 # ScienceMode2 MaxResponseTime
    init_timeout_s: 2.0
