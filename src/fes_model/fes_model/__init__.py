"""fes_model: the planar leg model with four equivalent muscles and the plant node."""
