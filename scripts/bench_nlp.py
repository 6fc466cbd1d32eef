"""Benchmark (not a test): cost of one evaluation of the gait NLP's constraints and of their
node-wise Jacobian, for both formulations, at the initial guess of a paper gait.

Reports the compile time of each jitted function and the median of repeated calls (compile
excluded), and the decomposed / full ratios, on whatever machine it runs.

    python scripts/bench_nlp.py [--spec configs/paper/gait4.yaml] [--nodes 11] [--repeat 50]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import time
from pathlib import Path

import jax

ROOT = Path(__file__).resolve().parent.parent


def _median_ms(fn, args, repeat):
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--spec", default=str(ROOT / "configs" / "paper" / "gait4.yaml"))
    ap.add_argument("--nodes", type=int, default=11)
    ap.add_argument("--repeat", type=int, default=50)
    args = ap.parse_args()
    jax.config.update("jax_enable_x64", True)
    import qdz
    from qdz.gait.guess import initial_guess
    from qdz.gait.nlp import GaitNLP
    from qdz.gait.spec import load_spec

    spec = load_spec(args.spec)
    robot = qdz.load_robot(spec.robot)
    p = spec.params()
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
    ).stdout.strip()
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"{jax.device_count()} {jax.default_backend()} device(s), jax {jax.__version__}, commit "
        f"{commit}"
    )
    print(f"spec: {spec.name}, K = {args.nodes} nodes, median of {args.repeat} calls")
    print(
        "| formulation | variables | equalities | inequalities | constraints: compile (s) | "
        "constraints (ms) "
        "| + Jacobians: compile (s) | + Jacobians (ms) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    rows = {}
    for form in ("decomposed", "full"):
        nlp = GaitNLP.create(robot, form, args.nodes, spec.bezier_degree)
        z = nlp.layout.ravel(initial_guess(nlp, p))
        out = {}
        for name, fn in (("values", nlp.constraints), ("jacobians", nlp.constraints_jac)):
            t0 = time.perf_counter()
            compiled = jax.jit(fn).lower(z, p).compile()
            out[name + "_compile"] = time.perf_counter() - t0
            out[name] = _median_ms(compiled, (z, p), args.repeat)
        c, g = nlp.constraints(z, p)
        rows[form] = out
        print(
            f"| {form} | {nlp.layout.size} | {c.size} | {g.size} | {out['values_compile']:.1f} | "
            f"{out['values']:.2f} | {out['jacobians_compile']:.1f} | {out['jacobians']:.2f} |"
        )
    d, f = rows["decomposed"], rows["full"]
    print(
        f"full / decomposed time: constraints {f['values'] / d['values']:.2f}, "
        f"with Jacobians {f['jacobians'] / d['jacobians']:.2f}"
    )


if __name__ == "__main__":
    main()
