# Co-design of the Vision 60 for the paper's five gaits (qdz.workflows.codesign): the lower legs'
# length and the trunk's centre of mass (forward), total mass fixed, optimised for the gaits'
# optimal cost with a torque term, each step re-solving the five gaits warm and taking the
# envelope theorem's gradient.  Run: python scripts/codesign.py configs/experiments/codesign_vision60.yaml --out OUT
description: "Vision 60: lower-leg length and trunk centre of mass for gaits 1-4 and the amble"
gaits: [../paper/gait1.yaml, ../paper/gait2.yaml, ../paper/gait3.yaml, ../paper/gait4.yaml, ../paper/amble.yaml]
# Every gait's cost gets w sum_j ||u_j||^2: at 1e-6 (m/s)^2 per (N m)^2 it is ~1e4 times the
# trunk-vibration term at the paper's solutions, so the metric is the least squared torque a gait
# of each spec needs (docs/decisions.md#codesign-metric).
torque_weight: 1.0e-6
parameters:                # the change allowed from the robot's own value
  lower_leg_length: [-0.04, 0.04]   # m (the Vision 60's: 0.28 m from the knee axis)
  trunk_com_x: [-0.03, 0.03]        # m, forward of the trunk frame's origin
optimizer: {learning_rate: 0.1, steps: 12}   # optax adam, on changes in half-range units
check: {step: 0.05, tol_stationarity: 1.0e-6}   # the final gradient against central differences (tightened solves)
seconds: 20                # the final robot's replays
