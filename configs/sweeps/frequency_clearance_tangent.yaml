# The 32 x 32 frequency x clearance map of configs/sweeps/frequency_clearance.yaml solved by tangent
# starts (qdz.workflows.tangent_starts): the 8 x 8 seeds (the middles of blocks of 4 x 4 points)
# from qdz's guess, every other point from its seed's tangent prediction with the seed's
# multipliers and penalty.  The results depend on seed_stride, not on the batch size or the
# shard count; they differ from the guess-started map's (the gait NLP's cost is flat, so its
# optima are not isolated).  Figures: BENCHMARKS.md section 6.
description: "32 x 32 frequency x clearance, stepping in place, tangent starts"
base: ../paper/gait4.yaml
grid:
  frequency: {start: 2.0, stop: 3.0, num: 32}
  clearance: {start: 0.08, stop: 0.16, num: 32}
warm_start: tangent
seed_stride: 4
