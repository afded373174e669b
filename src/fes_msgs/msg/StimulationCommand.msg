# Stimulation delivered (or to be delivered) by a 4-channel stimulator.
#
# One entry per stimulator channel; channel[i] is the 1-based hardware channel number and
# muscle[i] is the MuscleExcitation index the channel drives. Hardware units are kept and named:
# pulse width in microseconds, current in milliamperes. A pulse width of 0 means no pulse.

# Pulse modes (ScienceMode Channel List Mode).
uint8 PULSE_MODE_SINGLE = 0
uint8 PULSE_MODE_DOUBLET = 1
uint8 PULSE_MODE_TRIPLET = 2

uint8 NUM_CHANNELS = 4

# header.stamp: the stamp of the data this command derives from (the excitation's stamp, i.e.
# the leg state the controller solved on); stop and dead-man commands carry the time they
# were issued.
std_msgs/Header header

# 1-based stimulator channel numbers.
uint8[4] channel
# MuscleExcitation index driven by each channel.
uint8[4] muscle
# Pulse width per channel, microseconds (0 = off, otherwise 20-500 us on RehaStim2).
float64[4] pulse_width_us
# Pulse amplitude per channel, milliamperes.
float64[4] current_ma
# PULSE_MODE_* per channel.
uint8[4] pulse_mode
# Stimulation frequency, Hz (the inverse of the main stimulation period).
float64 frequency_hz
# Excitation this command was computed from, dimensionless [0, 1] (for the record).
float64[4] excitation
