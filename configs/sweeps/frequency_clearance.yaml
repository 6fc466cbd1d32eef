# The frequency x clearance map of stepping in place (the base is Table I's gait 4): a 32 x 32
# grid, 1,024 gaits, over 2.0-3.0 Hz and 8-16 cm.  Sized for one GPU (batches of 1,024 lanes);
# on a CPU pass --batch-size 16 or so.
description: "32 x 32 frequency x clearance, stepping in place"
base: ../paper/gait4.yaml
grid:
  frequency: {start: 2.0, stop: 3.0, num: 32}
  clearance: {start: 0.08, stop: 0.16, num: 32}
batch_size: 1024
warm_start: none
