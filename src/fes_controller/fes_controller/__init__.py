"""fes_controller: receding-horizon optimal control of hip and knee (paper eq. 8)."""
