"""Iterations per grid point of a window of a sweep's map, by start: qdz's guess, the seed's z
(a `neighbour` start), and the tangent prediction from the seed with its multipliers and penalty
(`qdz.solver.implicit.predict`, `qdz.solver.WarmStart`).

    python scripts/tangent_window.py configs/sweeps/frequency_clearance.yaml --window 5

The seed is the window's centre, solved from the guess; every other point of the window (a
square of side ``--window`` grid points around it, so at most (window - 1) / 2 grid steps away
in each axis) is solved from each start.  Prints one line per point and the median, p95 and max
per start, and writes them as JSON with ``--json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from qdz.solver.driver import solve_problem
from qdz.solver.implicit import predict
from qdz.solver.types import WarmStart
from qdz.workflows.pipeline import nlp_for, robot_for
from qdz.workflows.programs import gait_problem
from qdz.workflows.runtime import enable_float64
from qdz.workflows.sweep import load_sweep

STARTS = ("guess", "neighbour", "tangent")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("--window", type=int, default=5)
    ap.add_argument("--starts", default=",".join(STARTS))
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    enable_float64()
    from qdz.gait.guess import initial_guess

    cfg = load_sweep(args.config)
    shape = cfg.shape
    points = {tuple(p["grid_index"]): p for p in cfg.points()}
    centre = tuple(n // 2 for n in shape)
    half = args.window // 2
    window = [
        idx
        for idx in points
        if all(abs(i - c) <= half for i, c in zip(idx, centre)) and idx != centre
    ]
    seed_spec = cfg.spec_at(points[centre]["params"])
    robot = robot_for(seed_spec)
    nlp = nlp_for(seed_spec, robot)
    options = seed_spec.options()

    @jax.jit
    def solve(z0, p, warm):
        return solve_problem(gait_problem(nlp, z0, p), z0, options, warm)

    @jax.jit
    def solve_cold(z0, p):
        return solve_problem(gait_problem(nlp, z0, p), z0, options)

    def guess(spec, p):
        return jnp.asarray(nlp.layout.ravel(initial_guess(nlp, p, spec.standing_height)))

    p_seed = seed_spec.params(robot)
    seed = solve_cold(guess(seed_spec, p_seed), p_seed)
    print(f"seed {centre}: {int(seed.iterations)} iterations, status {int(seed.status)}")
    z_seed = seed.z
    t0 = time.perf_counter()
    predictor = jax.jit(lambda z, p, dp: predict(lambda q: gait_problem(nlp, z, q), p, z, dp))
    rows, kinds = [], args.starts.split(",")
    for idx in sorted(window):
        spec = cfg.spec_at(points[idx]["params"])
        p = spec.params(robot)
        row = {"grid_index": list(idx)}
        for kind in kinds:
            if kind == "guess":
                res = solve_cold(guess(spec, p), p)
            elif kind == "neighbour":
                res = solve_cold(z_seed, p)
            else:
                dp = jax.tree.map(
                    lambda a, b: jnp.where(jnp.isfinite(b - a), b - a, 0.0), p_seed, p
                )
                z_pred, _ = predictor(z_seed, p_seed, dp)
                if not rows:
                    print(f"first prediction (compile included): {time.perf_counter() - t0:.1f} s")
                res = solve(z_pred, p, WarmStart.of(seed))
            row[kind] = int(res.iterations) if bool(res.converged) else None
            row[kind + "_status"] = int(res.status)
        rows.append(row)
        print(json.dumps(row), flush=True)
    summary = {}
    for kind in kinds:
        its = np.array([r[kind] for r in rows if r[kind] is not None], float)
        summary[kind] = dict(
            converged=int(its.size),
            of=len(rows),
            median=float(np.median(its)) if its.size else None,
            p95=float(np.percentile(its, 95)) if its.size else None,
            max=float(its.max()) if its.size else None,
        )
        print(kind, summary[kind])
    if args.json:
        with open(args.json, "x") as fh:
            json.dump({"seed": list(centre), "rows": rows, "summary": summary}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
