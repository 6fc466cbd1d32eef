# The default robustness study (qdz robustness GAIT_DIR... --config this file).
# Each rollout lasts `seconds`; every level is run with seeds 0 .. seeds - 1 (qdz.sim.perturb says
# what each kind's level is).  Sized for the paper's five gaits x three controllers on a 2-core
# machine: 5 x 3 x (20 levels x 20 seeds + 1 nominal) = 6,015 rollouts of 3 s, ~0.3 s of CPU
# each (BENCHMARKS.md, closed loop).
# 3 s: a push comes at 1.0 s plus up to 2 T = 0.4 s of random phase, and pushed robots fall
# 0.5-1.9 s after it (median 1.0 s; 441 falls of 1,200 pushes of the paper gaits); under the other
# kinds the falls came at 0.2-2.8 s.  A shorter rollout counts those falls as survivals; this one
# misses the 9 % of pushed falls that come later than the 1.6 s the latest push leaves (pd and
# pd-feedforward only), so their push survival is an upper bound (docs/decisions.md#replay-cost).
seconds: 3.0
seeds: 20
controllers: [pd, pd-feedforward, hzd]
perturbations:
  push:                     # impulse on the trunk (N s), 50 ms, at a random phase after `start`
    # up to 24: hzd survives 8 N s on every paper gait and falls in more than 5 % of the pushes
    # from 12 (the amble) or 24 (gaits 1-4); pd survives 2-4, pd-feedforward not 2
    levels: [2.0, 4.0, 6.0, 8.0, 12.0, 16.0, 20.0, 24.0]
    direction: random       # degrees from +x, or random
    start: 1.0
  payload:                  # kg on the trunk, centre of mass uniform in +- com_box (m)
    levels: [5.0]
    com_box: [0.10, 0.05, 0.05]
  strength:                 # motor torque factor
    levels: [0.7]
  friction:                 # sliding friction coefficient (nominal 0.6)
    levels: [0.4, 0.25]
  rough:                    # RMS height of a random height field (m)
    levels: [0.01]
  step:                     # height of a band 0.3 m wide across the path (m; negative: a trench)
    levels: [0.03, -0.03]
  slope:                    # degrees, random azimuth
    levels: [5.0]
  noise:                    # joint-angle noise (rad; rates 20 x that per second)
    levels: [0.01]
  delay:                    # sensor delay (ms)
    levels: [2.0, 5.0]
