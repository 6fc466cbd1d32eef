# Training config of `qdz learn` (qdz.learn.train): an MLP from the library's varying spec
# numbers to the PCA coordinates of the NLP's solution vector, full-batch AdamW.
description: "MLP 64 x 64 tanh, AdamW 3e-3 cosine, early stopping on held-out grid points"
hidden: [64, 64]          # tanh layers
learning_rate: 3.0e-3     # peak step; cosine decay to 1 % of it over `steps`
weight_decay: 1.0e-5      # a 5 x 5 library trains on ~21 points: a little decay
steps: 10000              # full-batch steps at most
eval_every: 50            # steps per compiled scan between validation losses
patience: 3000            # stop after this many steps without a better validation loss
validation: 0.15          # held-out fraction, drawn among the grid's inner points
seed: 0
