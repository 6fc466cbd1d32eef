# configs/sweeps/frequency_clearance_tangent.yaml (the 32 x 32 frequency x clearance map by tangent
# starts: 64 seeds from qdz's guess, every other point from its seed's tangent prediction) with a
# cap on the warm starts, for pool lanes (--lanes pool; other lane modes refuse it): a point
# started from its seed's tangent still running after warm_max_iter iterations ends there
# MAX_ITERATIONS instead of holding its pool of 256 lanes to the 1,000-iteration cap
# (qdz.solver.solve_pool).  The seeds, and points whose seed failed, start cold and keep 1,000.
# 200: above every child of the lockstep run (slowest 155; median 7, p95 33) and four times the
# pool run's p95 (54), so the pool ends after ~200 steps instead of 1,000; a child that would
# converge later (the pool run had one at 303) is given up.  The cap is part of the library's
# identity.  Figures: BENCHMARKS.md section 6.
description: "32 x 32 frequency x clearance, stepping in place, tangent starts, warm starts capped at 200 iterations"
base: ../paper/gait4.yaml
grid:
  frequency: {start: 2.0, stop: 3.0, num: 32}
  clearance: {start: 0.08, stop: 0.16, num: 32}
warm_start: tangent
seed_stride: 4
warm_max_iter: 200
