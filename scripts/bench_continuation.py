"""A sweep grid solved as one compiled pool, by continuation and from qdz's guess, in one process
(docs/decisions.md#continuation).

    python scripts/bench_continuation.py configs/sweeps/frequency_clearance_continuation.yaml \
        --pool-lanes 128 [--guesses guesses.npy] [--order continuation,none]

Both runs use the same compiled program (:func:`qdz.workflows.pipeline.batch_program`,
``lanes='pool'``): the continuation passes the grid's parents
(:func:`qdz.workflows.sweep.continuation_parents`, the config's ``seed_stride``), the other run
none (every point from its guess), so the difference is the warm starts alone.  Prints, per run:
converged points, iterations (median, max, sum), solve time (compile apart) and the time per pool
iteration.  ``--guesses``: qdz's initial guesses of every
point, read from this .npy file if it exists, else computed and written there (they take ~30 ms
a point on the CPU).  Nothing is written to a gait library.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("--pool-lanes", type=int, default=128)
    ap.add_argument("--guesses", type=Path, default=None)
    ap.add_argument(
        "--order", default="continuation,none", help="runs, in this order (continuation, none)"
    )
    args = ap.parse_args(argv)

    import qdz

    qdz.enable_float64()
    import jax
    import jax.numpy as jnp

    from qdz.gait.guess import initial_guess
    from qdz.workflows.pipeline import batch_program, nlp_for
    from qdz.workflows.sweep import continuation_parents, load_sweep

    cfg = load_sweep(args.config)
    points = cfg.points()
    specs = [cfg.spec_at(p["params"]) for p in points]
    nlp = nlp_for(specs[0])
    t0 = time.perf_counter()
    if args.guesses is not None and args.guesses.is_file():
        z0 = np.load(args.guesses, allow_pickle=False)
        if z0.shape != (len(points), nlp.layout.size):
            raise SystemExit(
                f"{args.guesses}: shape {z0.shape}, expected {(len(points), nlp.layout.size)}"
            )
    else:
        with jax.default_device(jax.devices("cpu")[0]):
            z0 = np.stack(
                [
                    np.asarray(
                        nlp.layout.ravel(initial_guess(nlp, s.params(), s.standing_height)), float
                    )
                    for s in specs
                ]
            )
        if args.guesses is not None:
            np.save(args.guesses, z0, allow_pickle=False)
    print(
        f"{len(points)} points {cfg.shape}, guesses in {time.perf_counter() - t0:.1f} s; "
        f"device {jax.devices()[0].device_kind}",
        flush=True,
    )
    params = jax.tree.map(lambda *a: jnp.stack(a), *[s.params() for s in specs])
    z0 = jnp.asarray(z0)
    options = cfg.base.options()
    depth, parents = continuation_parents(cfg.shape, cfg.seed_stride)
    program, compile_s = batch_program(
        nlp,
        z0,
        params,
        options,
        lanes="pool",
        pool_lanes=args.pool_lanes,
        parent_slots=parents.shape[1],
    )
    print(
        f"compile {compile_s:.1f} s ({program.source}); pool of {args.pool_lanes} lanes; "
        f"{int(np.sum(depth == 0))} seeds (stride {cfg.seed_stride}), depth up to "
        f"{int(depth.max())}",
        flush=True,
    )
    out = {}
    for run in args.order.split(","):
        if run not in ("continuation", "none"):
            raise SystemExit(f"--order: unknown run {run!r}")
        par = jnp.asarray(parents) if run == "continuation" else None
        t0 = time.perf_counter()
        res = jax.block_until_ready(program(z0, params, options, par))
        solve_s = time.perf_counter() - t0
        it = np.asarray(res.iterations)
        ok = np.asarray(res.converged)
        out[run] = solve_s
        print(
            f"{run}: {int(ok.sum())}/{len(ok)} converged; iterations median {np.median(it):.0f}, "
            f"max {it.max()}, "
            f"sum {it.sum()} (seeds: median {np.median(it[depth == 0]):.0f}, max "
            f"{it[depth == 0].max()}); "
            f"solve {solve_s:.2f} s, {1e3 * solve_s / len(ok):.1f} ms a gait, "
            f"{1e6 * solve_s / it.sum():.0f} us per lane-iteration",
            flush=True,
        )
    if len(out) == 2:
        print(
            f"none / continuation solve time: {out['none'] / out['continuation']:.2f}", flush=True
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
