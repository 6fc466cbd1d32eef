"""Example: one experiment config through qdz's Python API (what `qdz solve`, `qdz validate` and
`qdz replay` do, in a script you can change).

    python scripts/run_experiment.py configs/paper/amble.yaml --out out/amble [--seconds 20]

Solves the spec, writes the gait directory, validates it against the full quadruped with MuJoCo C
and replays it under the PD law (22), printing one line per stage.
"""

from __future__ import annotations

import argparse

import qdz


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("spec", help="gait spec YAML")
    ap.add_argument("--out", required=True, help="gait directory to write")
    ap.add_argument("--seconds", type=float, default=20.0, help="replay duration")
    ap.add_argument("--force", action="store_true", help="replace an existing gait directory")
    args = ap.parse_args()

    qdz.enable_float64()
    qdz.enable_compilation_cache()
    spec = qdz.load_spec(args.spec)
    sol = qdz.solve_spec(spec)
    qdz.write_solution(sol, args.out, force=args.force)
    print(
        f"solve     {sol.status} in {sol.iterations} iterations, {sol.timings['solve_s']:.2f} s "
        f"(+ {sol.timings['compile_s']:.0f} s compile), max violation {sol.max_violation:.1e}"
    )

    gait = qdz.load_gait(args.out)
    robot = qdz.load_robot(spec.robot)
    val = qdz.validate(gait, robot)
    worst = max(val.checks, key=lambda c: c.value / c.tol if c.tol > 0 else 0.0)
    print(
        f"validate  {'passed' if val.passed else 'FAILED'}; closest to its bound: {worst.name} "
        f"{worst.value:.2e}"
    )

    rep = qdz.replay(gait, robot, seconds=args.seconds)
    print(
        f"replay    survived {rep.survived:.1f} of {args.seconds:g} s, speed {rep.speed:+.3f} m/s, "
        f"mean |u| (HR, HP, K) {', '.join(f'{v:.2f}' for v in rep.torque_mean)} N m"
    )


if __name__ == "__main__":
    main()
