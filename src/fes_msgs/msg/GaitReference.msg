# The gait reference at the stamp time with a preview window over the controller's horizon.
# sample[0] is the current sample (time_from_stamp_s = 0); sample[k] follows at
# time_from_stamp_s = k * preview_step_s. A receiver must not assume a fixed length.

std_msgs/Header header
# Spacing of the preview samples, s.
float64 preview_step_s
# Maximum absolute hip and knee angles of the whole reference trajectory, rad (eq. 8 normalizers).
float64 hip_angle_max_rad
float64 knee_angle_max_rad
GaitSample[] sample
