# The frequency x clearance map of stepping in place (the base is Table I's gait 4): a 32 x 32
# grid, 1,024 gaits, over 2.0-3.0 Hz and 8-16 cm.  No batch_size: the sweep picks one for the
# device (qdz.workflows.sweep.default_batch_size): 2 lanes per CPU device, so the progress bar and
# the manifest advance every 2 gaits, and 256 per GPU (4 commits of the map on one GPU).  The GPU
# timings of this map ran one batch of 1,024 on a pool of 512 lanes:
#   qdz sweep configs/sweeps/frequency_clearance.yaml --out lib/fc --batch-size 1024 --lanes pool --pool-lanes 512
description: "32 x 32 frequency x clearance, stepping in place"
base: ../paper/gait4.yaml
grid:
  frequency: {start: 2.0, stop: 3.0, num: 32}
  clearance: {start: 0.08, stop: 0.16, num: 32}
warm_start: none
