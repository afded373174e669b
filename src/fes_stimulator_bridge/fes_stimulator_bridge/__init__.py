"""fes_stimulator_bridge: the safe 4-channel stimulator driver (mock, ScienceMode2)."""
