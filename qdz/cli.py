"""The ``qdz`` command line.  Each subcommand is a thin layer over the Python API.

Exit status: 0 success, 1 a check or solve that ran but failed, 2 bad input (one message naming
the file, key and value; no traceback).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from . import __version__
from .errors import InputError


def _setup(args) -> None:
    from .runtime import enable_compilation_cache, enable_float64

    enable_float64()
    if not getattr(args, "no_cache", False):
        enable_compilation_cache(getattr(args, "cache_dir", None))


def cmd_check_model(args) -> int:
    """Load a robot config, print its summary, and check its dynamics against MuJoCo C."""
    from .checks import run_checks
    from .model import LEG_NAMES, load_robot

    robot = load_robot(args.config)
    q = robot.quad
    if not args.json:
        print(f"robot      {robot.name}  ({robot.config.file})")
        print(f"asset      {robot.config.asset}  sha256 {robot.asset_hash[:16]}")
        print(f"mass       {robot.mass:.4f} kg (front biped {robot.front.mj_model.body_subtreemass[0]:.4f}, "
              f"rear biped {robot.rear.mj_model.body_subtreemass[0]:.4f})")
        print(f"dof        {q.n} ({q.n_base} base + 12 joints), {len(q.inputs)} actuators")
        print("mirror S   hip roll %+d, hip pitch %+d, knee %+d" % tuple(robot.mirror))
        for leg in robot.config.legs:
            sl = robot.leg_slice(leg.index)
            lims = ", ".join(f"[{lo:+.3g}, {hi:+.3g}]" for lo, hi in robot.joint_range[sl.start - 6:sl.stop - 6])
            print(f"leg {leg.index} {LEG_NAMES[leg.index]}   '{leg.label}': joints {', '.join(leg.joints)}; "
                  f"toe {leg.toe}; limits {lims}")
        print(f"torques    |u| <= {', '.join(f'{v:g}' for v in sorted(set(robot.torque_limit)))} N m (actuator limits)")
        print(f"checking dynamics at {args.states} random states (first run compiles, ~1 min) ...", flush=True)
    t0 = time.perf_counter()
    checks = run_checks(robot, args.states, args.seed)
    elapsed = time.perf_counter() - t0
    ok = all(c.passed for c in checks)
    if args.json:
        print(json.dumps({"robot": robot.name, "config": str(robot.config.file), "mass": robot.mass,
                          "passed": ok, "seconds": elapsed,
                          "checks": [{"name": c.name, "error": c.error, "tol": c.tol, "passed": c.passed}
                                     for c in checks]}, indent=2))
    else:
        width = max(len(c.name) for c in checks)
        for c in checks:
            print(f"  {'ok  ' if c.passed else 'FAIL'}  {c.name:<{width}}  {c.error:9.2e}  (tol {c.tol:.0e})")
        print(f"{'all checks passed' if ok else 'SOME CHECKS FAILED'} in {elapsed:.1f} s")
    return 0 if ok else 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="qdz", description="Rapid quadruped gait generation by decomposition into two bipeds (Ma & Ames, ICRA 2020).")
    parser.add_argument("--version", action="version", version=f"qdz {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("check-model", help="load a robot config and check its dynamics against MuJoCo C",
                       description=cmd_check_model.__doc__)
    p.add_argument("config", help="robot config YAML (e.g. configs/robots/vision60.yaml)")
    p.add_argument("--states", type=int, default=5, help="number of random states to check (default 5)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random states (default 0)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    _cache_args(p)
    p.set_defaults(func=cmd_check_model)
    return parser


def _cache_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cache-dir", default=None,
                   help="JAX compilation cache directory (default $QDZ_CACHE_DIR or ~/.cache/qdz/jax)")
    p.add_argument("--no-cache", action="store_true", help="do not use the JAX compilation cache")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "states", 1) < 1:
        parser.error("--states must be at least 1")
    try:
        _setup(args)
        return args.func(args)
    except InputError as exc:
        print(f"qdz: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("qdz: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
