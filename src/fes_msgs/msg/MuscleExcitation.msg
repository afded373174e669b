# Normalized excitation of the four equivalent muscles, as commanded by a controller.
#
# The array is indexed by the constants below; the order is fixed across the whole suite:
#   0 hip flexor, 1 hip extensor, 2 knee flexor, 3 knee extensor.
# Each value is dimensionless in [0, 1]: 0 = no stimulation, 1 = maximum (saturation).

uint8 HIP_FLEXOR = 0
uint8 HIP_EXTENSOR = 1
uint8 KNEE_FLEXOR = 2
uint8 KNEE_EXTENSOR = 3
uint8 NUM_MUSCLES = 4

# header.stamp: the stamp of the leg state the command was computed from (so the delay of the
# whole loop can be measured downstream); a zero command without a state carries now.
std_msgs/Header header

# Excitation per muscle, dimensionless, [0, 1]; exactly NUM_MUSCLES entries.
float64[4] excitation
