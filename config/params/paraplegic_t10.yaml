# ROS parameters of every node for the subject profile 'paraplegic_t10' (node_name: ros__parameters: form).
# Load with:  --ros-args --params-file config/params/paraplegic_t10.yaml
# The subject's model, recruitment and stimulation calibration are in config/subjects/paraplegic_t10.yaml.

plant:
  ros__parameters:
    subject_profile: paraplegic_t10

controller:
  ros__parameters:
    subject_profile: paraplegic_t10

stimulator_bridge:
  ros__parameters:
    subject_profile: paraplegic_t10
    # Safety limits below are read-only parameters (fixed at start). Recruitment calibration:
    # saturation 450 us at 80 mA (config/subjects/paraplegic_t10.yaml);
    # the bridge refuses to configure when full excitation would need more than these limits.
    transport: mock                    # 'mock' (in-process RehaStim2) or 'serial' (ScienceMode2)
    serial_port: ''                    # e.g. /dev/ttyUSB0, or the sciencemode2_emulator pty
    autostart: true
    channel_numbers: [1, 2, 3, 4]      # RehaStim2 channels (module A) of bridge channels 0-3
    channel_muscles: [0, 1, 2, 3]      # hip flexor, hip extensor, knee flexor, knee extensor
    max_pulse_width_us: [500.0, 500.0, 500.0, 500.0]
    max_current_ma: [90.0, 90.0, 90.0, 90.0]
    max_pulse_width_rate_us_per_s: [5000.0, 5000.0, 5000.0, 5000.0]   # 100 us per 20 ms step
    max_current_rate_ma_per_s: [2000.0, 2000.0, 2000.0, 2000.0]       # 40 mA per 20 ms step
    deadman_timeout_s: 0.04            # two 20 ms control periods
    frequency_hz: 0.0                  # 0 = calibration frequency of the subject (33 Hz)
    pulse_modes: [single, single, single, single]
    inter_pulse_interval_s: 0.008      # doublets/triplets only; RehaStim2 minimum 8 ms
    ack_timeout_s: 0.1                 # ScienceMode2 MaxResponseTime
    init_timeout_s: 2.0
