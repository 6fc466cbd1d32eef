# The speed x frequency map of the second robot, qd12 (the base is its 0.3 m/s trot): a 7 x 8
# grid, 56 gaits, over 0-0.6 m/s and 2.6-4.0 Hz (around its trots' 3.0-3.6 Hz cadence; its legs
# are 0.43 m, 0.6 of the Vision 60's), each solved from qdz's guess.  Figures: BENCHMARKS.md
# section 8.
description: "7 x 8 speed x frequency, qd12's trot"
base: ../qd12/trot_03.yaml
grid:
  speed: {start: 0.0, stop: 0.6, num: 7}
  frequency: {start: 2.6, stop: 4.0, num: 8}
warm_start: none
