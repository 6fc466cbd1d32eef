# A 2 x 2 smoke sweep around Table I's gait 4 (stepping in place at 2.6 Hz, 13 cm clearance):
# one batch of four lanes (mapped one by one on the CPU, vmapped on a GPU).  About 4 minutes on a
# 2-core CPU with the compilation cache empty, under 2 minutes with it warm.
description: "2 x 2 smoke sweep around gait 4"
base: ../paper/gait4.yaml
grid:
  frequency: [2.5, 2.7]      # gait-cycle frequency, Hz (step duration T = 1 / (2 f))
  clearance: [0.12, 0.14]    # swing-toe height at mid-step, m
batch_size: 4
warm_start: none
