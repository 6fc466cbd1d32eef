# qd12 trot at 0.6 m/s: the diagonal two-beat step of trot_03.yaml at twice the speed, lower toes
# (5 cm) and a fixed cadence of 3.3 Hz, a step of v T = 0.6 / 6.6 = 9.1 cm (the leg's reach is
# 0.426 m).  Froude number v^2 / (g l) = 0.086, the Vision 60's at 0.8 m/s.  Solved: SUCCESS, 768
# iterations, 0.218 m tall; its swing toe strikes at 0.7 m/s downwards.
description: "qd12: trot at 0.6 m/s"
robot: ../robots/qd12.yaml
formulation: decomposed
nodes: 11
frequency: 3.3          # gait-cycle frequency, Hz: step duration T = 1 / (2 f) = 0.152 s
clearance: 0.05         # swing-toe height at mid-step, m
speed: 0.6              # m/s forward
torque_limit: 35.55     # the knee motor's; the actuators bound the other joints at 23.7 N m
friction: 0.6
bezier_degree: 5
