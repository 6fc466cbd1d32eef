# qd12 trot at 0.3 m/s.  qdz's NLP has one step domain: the diagonal pair FL + RR swings while FR +
# RL stands, then the relabeled mirror step; every forward gait here is a diagonal two-beat gait.
# The trots are the low, quick ones: 5 cm clearance and a cadence that rises with speed (3.0 Hz
# here, 3.3 Hz at 0.6 m/s), a step of v T = 0.3 / 6 = 5 cm.  The amble (amble.yaml) is the paper's
# amble scaled to qd12: higher steps (8 cm) at its own speed and frequency.
description: "qd12: trot at 0.3 m/s"
robot: ../robots/qd12.yaml
formulation: decomposed
nodes: 11
frequency: 3.0          # gait-cycle frequency, Hz: step duration T = 1 / (2 f) = 0.167 s
clearance: 0.05         # swing-toe height at mid-step, m
speed: 0.3              # m/s forward
torque_limit: 35.55     # the knee motor's; the actuators bound the other joints at 23.7 N m
friction: 0.6
bezier_degree: 5
