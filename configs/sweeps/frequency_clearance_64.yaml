# The 64 x 64 version of frequency_clearance.yaml (4,096 gaits) for the multi-GPU scaling run:
# batches of 1,024 lanes split over the visible GPUs.
description: "64 x 64 frequency x clearance, stepping in place"
base: ../paper/gait4.yaml
grid:
  frequency: {start: 2.0, stop: 3.0, num: 64}
  clearance: {start: 0.08, stop: 0.16, num: 64}
batch_size: 1024
warm_start: none
