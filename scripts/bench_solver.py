"""Benchmark (not a test): qdz's AL/LM solver against IPOPT on the textbook problems of
tests/test_solver.py — iterations and solve time, compile excluded, medians of repeated runs.

    python scripts/bench_solver.py [--repeat 20]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=20)
    args = ap.parse_args()
    jax.config.update("jax_enable_x64", True)
    from test_solver import PROBLEMS

    from qdz.solver import ipopt, solve

    print(
        f"machine: {platform.processor() or platform.machine()}, {jax.device_count()} "
        f"{jax.default_backend()} "
        f"device(s), jax {jax.__version__}"
    )
    print(
        "| problem | qdz iters | qdz time (ms) | IPOPT iters | IPOPT time (ms) | IPOPT / qdz time |"
    )
    print("|---|---|---|---|---|---|")
    for name, (kwargs, z0, _) in PROBLEMS.items():
        kw = dict(kwargs)
        objective = kw.pop("objective")
        fn = jax.jit(lambda z: solve(objective, z, **kw))
        z0a = jnp.asarray(z0)
        res = jax.block_until_ready(fn(z0a))
        times = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(z0a))
            times.append(time.perf_counter() - t0)
        ours = statistics.median(times)
        ip_times, ip = [], None
        for _ in range(max(3, args.repeat // 4)):
            ip = ipopt.solve_ipopt(objective, z0, **kw)
            ip_times.append(ip["wall_time"])
        theirs = statistics.median(ip_times)
        print(
            f"| {name} | {int(res.iterations)} ({int(res.outer_iterations)} outer) | "
            f"{ours * 1e3:.2f} | "
            f"{ip['iterations']} | {theirs * 1e3:.2f} | {theirs / ours:.1f} |"
        )


if __name__ == "__main__":
    main()
