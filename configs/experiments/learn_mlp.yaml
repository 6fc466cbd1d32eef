# Training config of `qdz learn` (qdz.learn.train): an MLP from the library's varying spec
# numbers to the PCA coordinates of the NLP's solution vector, full-batch AdamW.  On a 4 x 4
# frequency x clearance library of the 5-node gait 1 (4 inner points held out) it predicts the
# held-out z to 0.18 of its spread; 64 x 64, 3e-3, decay 1e-5 to 0.29 (it overfits 12 points).
# On the 8 x 8 frequency x clearance map of the 11-node gait 4 (10 inner points held out): 0.76;
# 64 x 64, 3e-3, 1e-4: 0.77; 32, 1e-2, 1e-2: 0.80; the library's mean 0.86, a least-squares
# quadratic 0.83: there the solutions are no smooth function of the spec (BENCHMARKS.md, 10).
description: "MLP 32 tanh, AdamW 1e-3 cosine, decay 1e-3, early stopping on held-out grid points"
hidden: [32]              # tanh layers
learning_rate: 1.0e-3     # peak step; cosine decay to 1 % of it over `steps`
weight_decay: 1.0e-3      # decoupled weight decay: small libraries overfit
steps: 10000              # full-batch steps at most
eval_every: 50            # steps per compiled scan between validation losses
patience: 3000            # stop after this many steps without a better validation loss
validation: 0.15          # held-out fraction, drawn among the grid's inner points
seed: 0
