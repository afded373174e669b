rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 18980000000
  starting_time:
    nanoseconds_since_epoch: 1700000000000000000
  message_count: 5506
  topics_with_message_count:
  - topic_metadata:
      name: /fes/leg_state
      type: fes_msgs/msg/LegState
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline: &id001
          sec: 0
          nsec: 0
        lifespan: &id002
          sec: 0
          nsec: 0
        liveliness: automatic
        liveliness_lease_duration: &id003
          sec: 0
          nsec: 0
        avoid_ros_namespace_conventions: false
      type_description_hash: ''
    message_count: 4556
  - topic_metadata:
      name: /fes/stimulation/delivered
      type: fes_msgs/msg/StimulationCommand
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline: *id001
        lifespan: *id002
        liveliness: automatic
        liveliness_lease_duration: *id003
        avoid_ros_namespace_conventions: false
      type_description_hash: ''
    message_count: 950
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - ramps_knee_extensor_0.mcap
  files:
  - path: ramps_knee_extensor_0.mcap
    starting_time:
      nanoseconds_since_epoch: 1700000000000000000
    duration:
      nanoseconds: 18980000000
    message_count: 5506
  custom_data:
    simulated: 'true'
    generator: fes_model.identification.examples
    true_profile: paraplegic_t10 with passive.hip.c1_nm=3.5, passive.hip.c3_nm=4.5,
      passive.hip.c5_nm=7.0, passive.hip.damping_nm_s_per_rad=1.6, passive.knee.c1_nm=7.5,
      passive.knee.c5_nm=-3.8, passive.knee.c7_nm=7.0, passive.knee.damping_nm_s_per_rad=0.9,
      muscles.knee_extensor.max_torque_nm=80.0, muscles.knee_extensor.torque_angle.a0=0.25,
      muscles.knee_extensor.torque_angle.a1_per_rad=1.3, muscles.knee_extensor.torque_angle.a2_per_rad2=-0.6,
      muscles.knee_extensor.activation.pole_hz=2.2, muscles.knee_extensor.activation.delay_s=0.03,
      muscles.knee_extensor.recruitment.threshold_us=100.0, muscles.knee_extensor.recruitment.saturation_us=380.0,
      muscles.knee_extensor.torque_velocity.b1_s_per_rad=-0.22, muscles.knee_extensor.torque_velocity.max_factor=1.4
    noise: angle 0.3 deg, velocity 0.03 rad/s, torque 0.5 N m RMS, 240 Hz
    simulator: fes_model.plant.Plant (1 kHz RK4); clamped tests in its dynamometer
      mode (Plant.clamp)
  ros_distro: jazzy
