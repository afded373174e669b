# One frame sent to (or received from) a stimulator, for the run's recording.

uint8 DIRECTION_TO_DEVICE = 0
uint8 DIRECTION_FROM_DEVICE = 1

std_msgs/Header header
# Monotonic clock time stamp when the frame was written or read, nanoseconds.
uint64 monotonic_ns
uint8 direction
# Protocol command name, e.g. 'StartChannelListMode', 'Watchdog'.
string command
uint8 packet_number
# Raw bytes on the wire.
uint8[] data
