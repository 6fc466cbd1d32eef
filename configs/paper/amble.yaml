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
# (qdz.gait.spec, "stance_width"; the widths tried: docs/decisions.md#stance-width).
stance_width: 0.14
bezier_degree: 5
# Solved to the paper's own equality-constraint tolerance (Sec. IV: 1e-5), not qdz's gait default
# 1e-6.  Under the symmetric ansatz the decomposed impact (20) has six rows more than unknowns, and
# a strike with an impulse closes them exactly only on a hypersurface of poses; the amble strikes
# with ~0.5 N s a toe and its impact rows stop near 6e-6 (docs/decisions.md#amble-tolerance).
# qdz validate then holds the rows the solver imposes to this tolerance too (qdz.sim.validation,
# SOLVER_BOUND); the physical checks (eq. (1), eq. (2)'s momentum, 1e-4) are unchanged.  Its
# endgame at this tolerance is slow (stationarity, every inner solve at its cap): 533-574
# iterations from five perturbed starts (docs/decisions.md#ls-refine); the cap of 2000 leaves room
# for the rounding of another machine.
solver: {tol_violation: 1.0e-5, max_iter: 2000}
