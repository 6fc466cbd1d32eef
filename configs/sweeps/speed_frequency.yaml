# The speed x frequency map of the Vision 60's diagonal amble (the base is Table I's amble): an
# 11 x 8 grid, 88 gaits, over 0-1.0 m/s and 1.8-3.2 Hz, each solved from qdz's guess.  At
# 1.0 m/s and 1.8 Hz a step covers v T = 1.0 / 3.6 = 0.28 m.  Figures: BENCHMARKS.md section 5.
description: "11 x 8 speed x frequency, the Vision 60's amble"
base: ../paper/amble.yaml
grid:
  speed: {start: 0.0, stop: 1.0, num: 11}
  frequency: {start: 1.8, stop: 3.2, num: 8}
warm_start: none
