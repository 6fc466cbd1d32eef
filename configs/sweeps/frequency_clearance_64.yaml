# The 64 x 64 version of frequency_clearance.yaml (4,096 gaits) for the multi-GPU scaling run:
# batches of 1,024 lanes split over the visible GPUs (set here so that every device count runs the
# same batches; on a CPU pass e.g. --batch-size 2, or leave the choice to the sweep with a config
# without batch_size).
description: "64 x 64 frequency x clearance, stepping in place"
base: ../paper/gait4.yaml
grid:
  frequency: {start: 2.0, stop: 3.0, num: 64}
  clearance: {start: 0.08, stop: 0.16, num: 64}
batch_size: 1024
warm_start: none
