# State of the stimulator bridge and its device.

uint8 STATE_UNCONFIGURED = 0
uint8 STATE_INACTIVE = 1
uint8 STATE_ACTIVE = 2
uint8 STATE_FAULT = 3
uint8 STATE_EMERGENCY_STOP = 4

# Fault codes (why output is zero or a command was rejected).
uint8 FAULT_NONE = 0
uint8 FAULT_COMMAND_REJECTED = 1
uint8 FAULT_DEADMAN_TIMEOUT = 2
uint8 FAULT_NO_ACK = 3
uint8 FAULT_NEGATIVE_ACK = 4
uint8 FAULT_ELECTRODE_ERROR = 5
uint8 FAULT_DEVICE_EMERGENCY_STOP = 6
uint8 FAULT_DEVICE_LOST = 7
uint8 FAULT_GARBAGE_RESPONSE = 8
uint8 FAULT_TRANSPORT_ERROR = 9

std_msgs/Header header

uint8 state
# Last fault code (FAULT_*) and a human-readable reason naming the problem and the way out.
uint8 fault
string fault_reason
# Transport in use: 'mock', 'serial_sciencemode2', ...
string transport
bool output_enabled
bool emergency_stop_latched

uint64 frames_sent
uint64 frames_acknowledged
uint64 frames_rejected
uint64 commands_received
uint64 commands_rejected

# Pulse width and current currently delivered per channel (after limits and rate limiting).
float64[4] pulse_width_us
float64[4] current_ma
