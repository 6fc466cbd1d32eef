# The 32 x 32 map of frequency_clearance.yaml with each LM retry in the next solver step
# (qdz.solver.Options.retry): the same algorithm, bit for bit the same results on the CPU (the
# library's identity leaves retry out), one damping per lane per step instead of a retry loop that
# runs until a batch's last lane is done with it.  The GPU A/B against frequency_clearance.yaml
# (one H200, one batch of 1,024 on a pool of 512 lanes): solve 80.5 s against 90.1 s (1.12x;
# compile 96.5 s against 76.8 s); on a GPU the libraries agree in status, not point for point (the
# programs round differently).  No batch_size: the device's default (frequency_clearance.yaml);
# the A/B's command:
#   qdz sweep configs/sweeps/frequency_clearance_next_step.yaml --out lib/fc-next --batch-size 1024 --lanes pool --pool-lanes 512
description: "32 x 32 frequency x clearance, stepping in place, LM retries in the next step"
base: ../paper/gait4.yaml
grid:
  frequency: {start: 2.0, stop: 3.0, num: 32}
  clearance: {start: 0.08, stop: 0.16, num: 32}
warm_start: none
solver: {retry: next-step}
