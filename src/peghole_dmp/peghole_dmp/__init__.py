"""Dynamic movement primitives, admittance control, UR3 inverse kinematics and ruckig smoothing; skill execution node."""
