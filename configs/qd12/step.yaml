# qd12 stepping in place: the paper's gait 1 (Ma & Ames, ICRA 2020, Table I: 2.5 Hz, 11 cm) scaled
# to qd12's leg by Froude similarity.  Lengths scale by the ratio of the legs' reach, hip-pitch
# joint to toe: 0.426 m (0.213 + 0.213, assets/qd12/qd12.xml) over the Vision 60's 0.53 m (0.25 +
# 0.28), 0.80; times by its square root, 0.90.  So 2.5 Hz -> 2.8 Hz and 11 cm -> 8.8 cm, here 7 cm.
# Solved: SUCCESS, 59 iterations, 0.271 m tall; replayed 20 s, drifting at -0.04 m/s.
description: "qd12: stepping in place (Table I, gait 1, Froude-scaled)"
robot: ../robots/qd12.yaml
formulation: decomposed
nodes: 11
frequency: 2.8          # gait-cycle frequency, Hz: step duration T = 1 / (2 f) = 0.179 s
clearance: 0.07         # swing-toe height at mid-step, m
speed: 0.0
# |u| bound 35.55 N m, the knee motor's; the actuators' own limits (23.7 N m abduction and thigh,
# 35.55 N m knee) bound each joint below it (qdz takes the smaller of the two).
torque_limit: 35.55
friction: 0.6
bezier_degree: 5
