# A 5 x 5 frequency x clearance library around Table I's gait 4 (stepping in place at 2.6 Hz,
# 13 cm clearance) to train and measure a learned start (`qdz learn`): 25 solves from qdz's guess.
description: "5 x 5 grid around gait 4 for qdz learn"
base: ../paper/gait4.yaml
grid:
  frequency: {start: 2.4, stop: 2.8, num: 5}   # gait-cycle frequency, Hz
  clearance: {start: 0.11, stop: 0.15, num: 5} # swing-toe height at mid-step, m
batch_size: 4
warm_start: none
