# Ma & Ames (ICRA 2020), Table I, gait 4 with the full-body formulation (the paper's baseline, its
# ref. [22]).
name: gait4_full
description: "Table I, gait 4, full-body formulation (the baseline)"
robot: ../robots/vision60.yaml
formulation: full
nodes: 11
frequency: 2.6          # gait-cycle frequency, Hz: step duration T = 1 / (2 f)
clearance: 0.13         # swing-toe height at mid-step, m
speed: 0.0
torque_limit: 50.0
friction: 0.6
bezier_degree: 5
# Stance toes at least 12.5 cm either side of the centreline (qdz.gait.spec, "stance_width").  The
# decomposed gait 4 stands them 12.8 cm out, so the bound leaves it unchanged (same arrays, to the
# bit); the full-body optimum without it stands the front toes 12.0 cm out and rolls over at 1.85 s
# in the replay, with it walks 20 s (docs/decisions.md#gait4-full-body).
stance_width: 0.125
# The LM damping's floor 1e-12 (Options' default; the gait default is 1e-14, qdz.gait.spec).  At
# 1e-14 the full-body solve from the guess converges (189 iterations) to a cheaper optimum (cost
# 7.8e-8 against 4.3e-7) that rolls over at 6.5 s in the replay; at 1e-12 it walks 20 s
# (docs/decisions.md#gait4-full-body, #damping-floor).  The full-body NLP's optima differ in how
# the trunk's roll is carried, which the replay tells apart.
solver:
  delta_min: 1.0e-12
