"""What the ScienceMode1 and ScienceMode2 codecs share: channels, pulse groups, module slots.

Pure module (no ROS, no I/O). Both RehaStim generations have eight channels on two modules
(channels 1-4 and 5-8), give every channel of a module a 1.5 ms slot, code the channels of a
channel list as a bit mask (bit 0 is channel 1) and send single pulses, doublets or triplets
with the same codes 0, 1 and 2 (ScienceMode1 table 6, ScienceMode2 section 4.3). What differs
(framing, checks, ranges, time codes) stays in :mod:`~fes_stimulator_bridge.sciencemode1` and
:mod:`~fes_stimulator_bridge.sciencemode2`, which re-export these names.
"""

from typing import Sequence, Tuple

# Pulse group modes.
PULSE_SINGLE = 0
PULSE_DOUBLET = 1
PULSE_TRIPLET = 2
PULSES_PER_GROUP = {PULSE_SINGLE: 1, PULSE_DOUBLET: 2, PULSE_TRIPLET: 3}

NUM_DEVICE_CHANNELS = 8
#: Channels 1 to this one are on module A, the others on module B.
LAST_CHANNEL_OF_MODULE_A = 4
#: Every selected channel of a module gets a 1.5 ms slot.
CHANNEL_SLOT_S = 0.0015


def channel_mask(channels: Sequence[int]) -> int:
    """Bit mask of 1-based channel numbers (bit 0 is channel 1)."""
    mask = 0
    for ch in channels:
        if not 1 <= ch <= NUM_DEVICE_CHANNELS:
            raise ValueError(f'channel {ch} outside 1-{NUM_DEVICE_CHANNELS}')
        mask |= 1 << (ch - 1)
    return mask


def channels_from_mask(mask: int) -> Tuple[int, ...]:
    """1-based channel numbers of a mask, increasing."""
    return tuple(ch for ch in range(1, NUM_DEVICE_CHANNELS + 1) if mask & (1 << (ch - 1)))


def busiest_module_channels(channels: Sequence[int]) -> int:
    """Return how many of ``channels`` the busier module (A: 1-4, B: 5-8) has."""
    module_a = sum(1 for ch in channels if ch <= LAST_CHANNEL_OF_MODULE_A)
    return max(module_a, len(channels) - module_a)


def max_pulses_per_group(pulse_modes: Sequence[int]) -> int:
    """Return the largest number of pulses per group of the pulse modes (1 for none)."""
    return max((PULSES_PER_GROUP[m] for m in pulse_modes), default=1)
