# The 32 x 32 frequency x clearance map of frequency_clearance.yaml, solved by continuation: the
# 16 seeds (every 8th point of each axis) start from qdz's guess, every other point from a solved
# neighbour one grid step nearer a seed, inside the same compiled pool (qdz.workflows.sweep,
# "Continuation"): 30 to 90 iterations a point against 65 to 350 from the guess.  Sized for one
# GPU: one batch of 1,024 points on pool lanes (--pool-lanes, default a quarter of the batch); the
# batch size is part of the library's identity here (the batches decide the starts).  Measured on
# one H200: 307.6 s, 1,022 / 1,024 converged, slower than frequency_clearance.yaml's pool from the
# guess (90.2 s, older code): it halves the work, but a few warm starts needed 580-990 iterations
# and the chain of dependent solves, not the lane count, set the time.
description: "32 x 32 frequency x clearance, stepping in place, by continuation from 16 seeds"
base: ../paper/gait4.yaml
grid:
  frequency: {start: 2.0, stop: 3.0, num: 32}
  clearance: {start: 0.08, stop: 0.16, num: 32}
batch_size: 1024
warm_start: continuation
seed_stride: 8
