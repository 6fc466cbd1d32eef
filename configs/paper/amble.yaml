# Ma & Ames (ICRA 2020), Table I: the diagonal amble at 0.35 m/s, 2.83 Hz, 13 cm clearance.
description: "Table I: diagonal amble"
robot: ../robots/vision60.yaml
formulation: decomposed
nodes: 11
frequency: 2.83        # gait-cycle frequency, Hz: step duration T = 1 / (2 f)
clearance: 0.13        # swing-toe height at mid-step, m
speed: 0.35            # m/s forward
torque_limit: 50.0
friction: 0.6
# Stance toes at least 14 cm either side of the centreline (the hips are 15.75 cm out).  Without it
# the cheapest amble stands both diagonal toes on the centreline and rolls over in the replay
# (qdz.spec, "stance_width"; the widths tried, BENCHMARKS.md, sessions 14-15).
stance_width: 0.14
bezier_degree: 5
