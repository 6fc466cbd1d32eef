"""The robot: MJCF loading, the leg map, the MJX dynamics, the biped decomposition, and the
MuJoCo C reference they are tested against.  Knows no gait."""
