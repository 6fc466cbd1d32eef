# qd12 trot at 0.3 m/s.  qdz's NLP has one step domain: the diagonal pair FL + RR swings while FR +
# RL stands, then the relabeled mirror step; every forward gait here is a diagonal two-beat gait.
# The trots leave the cadence to the solver within bounds and lift the toes 5-7 cm; the amble
# (amble.yaml) is the paper's amble scaled to qd12, its cadence fixed at 3.15 Hz and its toes
# lifted 8 cm.  Here the solver picks 3.56 Hz (T = 0.140 s, a step of v T = 4.2 cm) and stands
# 0.277 m tall.
#
# Specs tried (10 s replays at k_p 120/120/160, k_d 5; speed: replay / plan 0.3 m/s):
#   3.0 Hz, 5 cm:                SUCCESS, 484 iterations, crouched 0.169 m, 0.177 m/s (touchdown
#                                 ~40 ms early: the swing toe ends its swing 4 mm above the floor)
#   3.0 Hz, 5 cm, base >= 0.21:  MAX_ITERATIONS (1000), violation 1.7e-5, stationarity 2.4e4
#   3.3 Hz, 5 cm:                MAX_ITERATIONS (1000), violation 7.6e-6, stationarity 1.8e2
#   3.0 Hz, 6.5 cm:              MAX_ITERATIONS (1000), violation 3.1e-5, stationarity 1.8e5
#   3.0 Hz, 5 cm, guess at 0.75 of the reach: MAX_ITERATIONS (859), violation 3.1e-7,
#                                 stationarity 6.2e-4, 0.331 m tall; falls (roll) at 2.4 s
#   2.8-3.2 Hz, 5 cm:            SUCCESS, 485 iterations, 3.2 Hz, 0.166 m, 0.199 m/s
#   2.8-3.2 Hz, 5 cm, base >= 0.20: SUCCESS, 507 iterations, 0.200 m, 0.094 m/s
#   2.8-3.2 Hz, 7 cm:            SUCCESS, 460 iterations, 3.2 Hz, 0.186 m, 0.231 m/s
#   2.5-2.9 Hz, 7 cm:            SUCCESS, 633 iterations, 2.9 Hz, 0.189 m; falls (roll) at 2.5 s
#   3.0-3.6 Hz, 7 cm (this one): SUCCESS, 611 iterations, 3.56 Hz, 0.277 m, 0.273 m/s (touchdown
#                                 12 ms early); 20 s without a fall
description: "qd12: trot at 0.3 m/s"
robot: ../robots/qd12.yaml
formulation: decomposed
nodes: 11
frequency: {min: 3.0, max: 3.6}  # gait-cycle frequency, Hz: step duration T = 1 / (2 f)
clearance: 0.07         # swing-toe height at mid-step, m
speed: 0.3              # m/s forward
torque_limit: 35.55     # the knee motor's; the actuators bound the other joints at 23.7 N m
friction: 0.6
bezier_degree: 5
