"""Receding-horizon optimal controller (CasADi) tracking hip and knee trajectories with minimal stimulation (paper eq. 8)."""
