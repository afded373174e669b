# One sample of the desired gait and of the measured inputs the leg model takes (paper Fig. 3).
# Angles: rad, from the vertical, flexion positive; hip angle is thigh relative to trunk,
# knee angle is knee flexion. Forces in N, positions in m, world frame x forward, y up (REP 103
# planar: the sagittal plane).

# Gait events (bit flags) for the sample.
uint8 EVENT_NONE = 0
uint8 EVENT_HEEL_STRIKE = 1
uint8 EVENT_TOE_OFF = 2

# Time of this sample relative to the message stamp, s (0 for the current sample).
float64 time_from_stamp_s

float64 hip_angle_rad
float64 hip_velocity_rad_s
float64 knee_angle_rad
float64 knee_velocity_rad_s
# Trunk angle from the vertical, rad (forward lean positive).
float64 trunk_angle_rad
# Hip joint acceleration in the world frame, m/s^2.
float64 hip_acceleration_x_m_s2
float64 hip_acceleration_y_m_s2
# Ground reaction force on the leg, N, and whether the foot is in stance.
bool in_stance
float64 grf_x_n
float64 grf_y_n
# Centre of pressure, relative to the hip joint, world axes, m.
float64 cop_x_m
float64 cop_y_m
uint8 events
