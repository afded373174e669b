"""Safe 4-channel stimulator bridge: excitation to pulse mapping, mock and ScienceMode2 serial transports, device emulator."""
