# Diagnostics of one controller step.

uint8 STATUS_OK = 0
uint8 STATUS_SOLVER_FAILED_REUSED = 1
uint8 STATUS_SOLVER_FAILED_ZERO = 2
uint8 STATUS_STALE_STATE = 3
uint8 STATUS_NO_REFERENCE = 4
uint8 STATUS_DEADLINE_MISSED = 5

std_msgs/Header header
uint8 status
string status_text
# Solver name and path: 'fast' (real-time iteration) or 'ipopt'.
string solver
string solver_return_status
uint32 iterations
uint32 consecutive_failures
# Wall time of the solve, s.
float64 solve_time_s
bool deadline_missed

# Cost terms of eq. 8 over the horizon (dimensionless) and total.
float64 cost_total
float64 cost_hip_tracking
float64 cost_knee_tracking
float64 cost_excitation

# Current tracking errors, desired minus actual, rad.
float64 hip_error_rad
float64 knee_error_rad
# True where the commanded excitation is at its bound of 1, indexed as MuscleExcitation.
bool[4] saturated
