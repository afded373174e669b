# State of the simulated (or measured) leg.
# Sign conventions (also in fes_model.conventions): hip angle = thigh relative to trunk,
# flexion positive; knee angle = knee flexion positive; torques positive in the flexion
# direction of each joint. Units: rad, rad/s, N m, N.

std_msgs/Header header

float64 hip_angle_rad
float64 hip_velocity_rad_s
float64 knee_angle_rad
float64 knee_velocity_rad_s
# Thigh angle from the vertical, rad (trunk angle + hip angle).
float64 thigh_angle_rad
float64 trunk_angle_rad

# Muscle activations after activation dynamics, dimensionless [0, 1], indexed as
# MuscleExcitation (hip flexor, hip extensor, knee flexor, knee extensor).
float64[4] activation
# Active torque produced by each muscle, N m (positive magnitude).
float64[4] muscle_torque_nm
# Fitness (fatigue state) per muscle, 1 = fresh.
float64[4] fitness

# Joint torques (flexion positive), N m.
float64 hip_active_torque_nm
float64 hip_passive_torque_nm
float64 hip_net_torque_nm
float64 knee_active_torque_nm
float64 knee_passive_torque_nm
float64 knee_net_torque_nm

# Ground reaction force applied on the shank-foot, N, at the point below (relative to the hip).
bool grf_applied
float64 grf_x_n
float64 grf_y_n
float64 grf_point_x_m
float64 grf_point_y_m
