# qd12 amble: the paper's diagonal amble (Ma & Ames, ICRA 2020, Table I: 0.35 m/s, 2.83 Hz, 13 cm)
# scaled to qd12's leg by Froude similarity (lengths by 0.426 / 0.53 = 0.80, times and speeds by its
# square root, 0.90): 0.31 m/s, 3.15 Hz, 10.4 cm, here 8 cm.  The same diagonal step domain as the
# trots (FL + RR swing while FR + RL stand); what makes it the amble is the paper's proportions,
# held fixed: its cadence is the paper's scaled, not the solver's choice (the 0.3 m/s trot's
# solver picks 3.56 Hz and stands 0.277 m tall; this one crouches at 0.196 m), its steps the
# highest of the forward gaits (8 cm against 7 and 5), a step of v T = 0.31 / 6.3 = 4.9 cm.
# Solved: SUCCESS, 634 iterations.
description: "qd12: diagonal amble (Table I, amble, Froude-scaled)"
robot: ../robots/qd12.yaml
formulation: decomposed
nodes: 11
frequency: 3.15         # gait-cycle frequency, Hz: step duration T = 1 / (2 f) = 0.159 s
clearance: 0.08         # swing-toe height at mid-step, m
speed: 0.31             # m/s forward
torque_limit: 35.55     # the knee motor's; the actuators bound the other joints at 23.7 N m
friction: 0.6
bezier_degree: 5
