# Ma & Ames (ICRA 2020), Table I, gait 3: stepping in place at 2.2 Hz with 15 cm clearance.
description: "Table I, gait 3: stepping in place"
robot: ../robots/vision60.yaml
formulation: decomposed
nodes: 11
frequency: 2.2          # gait-cycle frequency, Hz: step duration T = 1 / (2 f)
clearance: 0.15         # swing-toe height at mid-step, m
speed: 0.0
torque_limit: 50.0
friction: 0.6
bezier_degree: 5
