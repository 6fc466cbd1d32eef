# Ma & Ames (ICRA 2020), Table I, gait 4 with the full-body formulation (the paper's baseline, its ref. [22]).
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
# Stance toes at least 12.5 cm either side of the centreline (qdz.spec, "stance_width").  The
# decomposed gait 4 stands them 12.8 cm out, so the bound leaves it unchanged (same arrays, to the
# bit); the full-body optimum without it stands the front toes 12.0 cm out and rolls over at 1.85 s
# in the replay, with it walks 20 s (BENCHMARKS.md, session 17).
stance_width: 0.125
