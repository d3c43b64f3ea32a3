"""Vehicle models, the hyper-state control law, fixed-wing simulator, controller/simulator/MAVLink nodes."""
