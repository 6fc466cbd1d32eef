"""The ``qdz`` command line.  Each subcommand is a thin layer over the Python API.

Exit status: 0 success, 1 a check, solve or replay that ran but failed (not converged, a check
failed, the robot fell), 2 bad input (one message naming the file, key and value; no traceback).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from qdz import __version__
from qdz.errors import InputError


def _setup(args) -> None:
    from qdz.workflows.runtime import (
        blas_thread_count,
        disable_program_cache,
        enable_compilation_cache,
        enable_float64,
    )

    enable_float64()
    blas_thread_count()  # a bad QDZ_BLAS_THREADS is refused before any work
    # Only the commands that compile JAX programs have the cache options (validate, replay and the
    # library commands run MuJoCo's C engine): the others leave the cache alone.
    if hasattr(args, "no_cache"):
        if args.no_cache:
            disable_program_cache()
        else:
            enable_compilation_cache(getattr(args, "cache_dir", None))


def cmd_check_model(args) -> int:
    """Load a robot config, print its summary, and check its dynamics against MuJoCo C."""
    from qdz.robot.model import LEG_JOINTS, LEG_NAMES, load_robot
    from qdz.robot.reference import run_checks

    robot = load_robot(args.config)
    q = robot.quad
    if not args.json:
        print(f"robot      {robot.name}  ({robot.config.file})")
        print(f"asset      {robot.config.asset}  sha256 {robot.asset_hash[:16]}")
        print(
            f"mass       {robot.mass:.4f} kg (front biped "
            f"{robot.front.mj_model.body_subtreemass[0]:.4f}, rear biped "
            f"{robot.rear.mj_model.body_subtreemass[0]:.4f})"
        )
        print(f"dof        {q.n} ({q.n_base} base + 12 joints), {len(q.inputs)} actuators")
        s = robot.mirror
        print(f"mirror S   hip roll {s[0]:+.0f}, hip pitch {s[1]:+.0f}, knee {s[2]:+.0f}")
        for leg in robot.config.legs:
            sl = robot.leg_slice(leg.index)
            lims = ", ".join(
                f"[{lo:+.3g}, {hi:+.3g}]"
                for lo, hi in robot.joint_range[sl.start - 6 : sl.stop - 6]
            )
            print(
                f"leg {leg.index} {LEG_NAMES[leg.index]}   '{leg.label}': joints "
                f"{', '.join(leg.joints)}; toe {leg.toe}; limits {lims}"
            )
        limits = ", ".join(f"{v:g}" for v in sorted(set(robot.torque_limit)))
        print(f"torques    |u| <= {limits} N m (actuator limits)")
        speeds = ", ".join(
            f"{kind.replace('_', ' ')} {v:g}"
            for kind, v in zip(LEG_JOINTS, robot.velocity_limit[:3])
        )
        print(f"speeds     |theta'| <= {speeds} rad/s (velocity_limits)")
        radius = ", ".join(f"{1e3 * r:g}" for r in robot.contact_radius)
        print(f"contact    foot-sphere centres, radius {radius} mm (the floor one radius below)")
        for note in robot.notes:
            print(f"note       {note}")
        print(
            f"checking dynamics at {args.states} random states (first run compiles, ~1 min) ...",
            flush=True,
        )
    t0 = time.perf_counter()
    checks = run_checks(robot, args.states, args.seed)
    elapsed = time.perf_counter() - t0
    ok = all(c.passed for c in checks)
    if args.json:
        print(
            json.dumps(
                {
                    "robot": robot.name,
                    "config": str(robot.config.file),
                    "mass": robot.mass,
                    "contact_radius": robot.contact_radius.tolist(),
                    "notes": list(robot.notes),
                    "passed": ok,
                    "seconds": elapsed,
                    "checks": [
                        {"name": c.name, "error": c.error, "tol": c.tol, "passed": c.passed}
                        for c in checks
                    ],
                },
                indent=2,
            )
        )
    else:
        width = max(len(c.name) for c in checks)
        for c in checks:
            print(
                f"  {'ok  ' if c.passed else 'FAIL'}  {c.name:<{width}}  {c.error:9.2e}  "
                f"(tol {c.tol:.0e})"
            )
        print(f"{'all checks passed' if ok else 'SOME CHECKS FAILED'} in {elapsed:.1f} s")
    return 0 if ok else 1


def cmd_solve(args) -> int:
    """Solve one gait spec and write its gait directory (gait.npz, gait.json, diagnostics.json)."""
    from qdz.gait.files import JSON
    from qdz.gait.spec import load_spec
    from qdz.workflows.pipeline import solve_spec, write_solution

    spec = load_spec(args.config)
    out = Path(args.out)
    if out.exists() and not args.force:
        raise InputError(out, None, None, "already exists; pass --force to replace it")
    if args.formulation:
        spec = spec.replace(formulation=args.formulation)
    if args.predict and not args.init_from:
        raise InputError(None, "--predict", True, "needs --init-from GAIT_DIR (the solved gait)")
    z0, warm = (None, None)
    if args.init_from:
        z0, warm = _start_from(args.init_from, spec, args.predict)
    print(
        f"solving {spec.name} ({spec.formulation}) with {args.solver}; the first solve in a "
        "process compiles (minutes without the compilation cache) ...",
        file=sys.stderr,
        flush=True,
    )
    if warm is not None and args.solver != "qdz":
        warm = None  # IPOPT takes the learned z alone
    sol = solve_spec(spec, solver=args.solver, z0=z0, warm=warm)
    write_solution(sol, out, force=args.force)
    if args.json:
        meta = json.loads((out / JSON).read_text())
        print(
            json.dumps(
                {"out": str(out), "solver": meta["solver"], "timings": meta["timings"]}, indent=2
            )
        )
    else:
        print(sol.summary())
        print(f"wrote      {out}/")
    return 0 if sol.converged else 1


def _start_from(source, spec, predict: bool = False):
    """(z0, warm start or None) of ``qdz solve --init-from SOURCE``: a solved gait directory's
    trajectory, or a learned model directory's prediction for ``spec`` (``qdz learn``), with its
    multipliers and penalty when the model predicts them (as ``warm_start: learned`` gives a
    sweep's points).  With ``--predict``: the gait's tangent prediction for ``spec``, with its
    multipliers and penalty (as ``warm_start: tangent`` starts a sweep's point from its seed,
    :func:`qdz.workflows.tangent_starts.start_from_gait`)."""
    import jax

    from qdz.learn import is_model_dir, learned_warm_starts
    from qdz.workflows.pipeline import nlp_for

    nlp = nlp_for(spec)
    if predict:
        from qdz.workflows.tangent_starts import start_from_gait

        return start_from_gait(source, spec, nlp)
    if is_model_dir(source):
        z, warm = learned_warm_starts(source, [spec], nlp)
        return z[0], None if warm is None else jax.tree.map(lambda a: a[0], warm)
    from qdz.gait.files import load_gait
    from qdz.workflows.pipeline import full_start

    return full_start(nlp, load_gait(source), source), None


def cmd_validate(args) -> int:
    """Check a gait in the full quadruped's equations (1) and (2) with MuJoCo's C engine."""
    from qdz.gait.files import load_gait
    from qdz.sim.validation import validate
    from qdz.workflows.pipeline import robot_of_gait

    gait = load_gait(args.gait)
    robot = robot_of_gait(gait, args.gait)
    val = validate(gait, robot)
    if args.json:
        print(json.dumps(val.to_dict(), indent=2))
    else:
        print(f"validating {args.gait} against the full quadruped (MuJoCo C)")
        width = max(len(c.name) for c in val.checks)
        for c in val.checks:
            bound = f"; {c.bound}" if c.bound else ""
            at = f"  at {c.where}" if c.where and not c.passed else ""
            print(
                f"  {'ok  ' if c.passed else 'FAIL'}  {c.name:<{width}}  {c.value:10.3e}  "
                f"(<= {c.tol:.3g} {c.unit}{bound}){at}"
            )
        tm = val.torque_mean
        print(
            f"  planned mean |u|: hip roll {tm[0]:.2f}, hip pitch {tm[1]:.2f}, knee {tm[2]:.2f} N m"
        )
        im = val.impact
        off = (
            ""
            if math.isnan(im.off_ansatz)
            else f"; the rear legs leave the ansatz by {im.off_ansatz:.2e} rad/s"
        )
        print(
            f"  the quadruped's impact map (2) from the plan's pre-impact state: q'+ within "
            f"{im.dq_plus_error:.2e} of the plan's (at {im.coordinate}), impulses within "
            f"{im.impulse_error:.2e} N s{off}"
        )
        print("all checks passed" if val.passed else "SOME CHECKS FAILED")
    return 0 if val.passed else 1


def cmd_replay(args) -> int:
    """Simulate a gait in MuJoCo under a controller (default the paper's PD law (22)) and report,
    plot, or film it."""
    from qdz.gait.files import load_gait
    from qdz.sim.controllers import check_controller, describe
    from qdz.sim.plots import plot_all
    from qdz.sim.replay import JOINT_TYPES, parse_gains, parse_placement, replay
    from qdz.workflows.pipeline import robot_of_gait

    if not args.seconds > 0:
        raise InputError(None, "--seconds", args.seconds, "must be positive")
    controller = check_controller(args.controller or "pd", "--controller")
    if args.feedforward:  # the deprecated alias of --controller pd-feedforward
        if args.controller not in (None, "pd-feedforward"):
            raise InputError(None, "--feedforward", None, f"contradicts --controller {controller}")
        print("qdz: --feedforward is deprecated: use --controller pd-feedforward", file=sys.stderr)
        controller = "pd-feedforward"
    kp = None if args.kp is None else parse_gains("--kp", args.kp, positive=True)
    kd = None if args.kd is None else parse_gains("--kd", args.kd, positive=False)
    placement = None if args.placement is None else parse_placement("--placement", args.placement)
    gait = load_gait(args.gait)
    robot = robot_of_gait(gait, args.gait)
    rep = replay(
        gait,
        robot,
        args.seconds,
        kp=kp,
        kd=kd,
        placement=placement,
        controller=controller,
        contact_timeconst=args.contact_timeconst,
        video=args.video,
    )
    figures = (
        {} if args.no_plots else plot_all(gait, rep, Path(args.plots or Path(args.gait) / "replay"))
    )
    if args.json:
        print(json.dumps({**rep.to_dict(), "figures": figures, "video": args.video}, indent=2))
    else:
        law = describe(rep.controller)
        if rep.controller == "hzd":
            law += f" (phase {rep.phase}, {rep.resets} touchdowns, {rep.timeouts} timeouts)"
        gains = "k_p " + "/".join(f"{g:g}" for g in rep.kp)
        gains += ", k_d " + "/".join(f"{g:g}" for g in rep.kd)
        print(
            f"replay     {args.gait}: {args.seconds:g} s, {law}, {gains} (hip roll/hip "
            f"pitch/knee); contact time constant {rep.contact_timeconst:g} s"
        )
        print(f"scene      {rep.scene}")
        print(
            f"survived   {rep.survived:.2f} s"
            + (f"  FELL: {rep.reason}" if rep.fell else "  (no fall)")
        )
        print(
            f"base       height {rep.height_band[0]:.3f}..{rep.height_band[1]:.3f} m (planned mean "
            f"{rep.nominal_height:.3f}), roll {rep.roll_band[0]:+.3f}..{rep.roll_band[1]:+.3f}, "
            f"pitch {rep.pitch_band[0]:+.3f}..{rep.pitch_band[1]:+.3f} rad"
        )
        print(f"speed      {rep.speed:+.3f} m/s (planned {gait.speed:+.3f})")
        print(
            "mean |u|   "
            + ", ".join(f"{n} {v:.2f}" for n, v in zip(JOINT_TYPES, rep.torque_mean))
            + " N m"
        )
        print(f"tracking   RMS {np.min(rep.tracking_rms):.4f}..{np.max(rep.tracking_rms):.4f} rad")
        td = rep.touchdown_summary()
        if td["mean_ms"] is not None:
            print(
                f"touchdown  {td['mean_ms']:+.1f} ms from the planned strike on average "
                f"({td['earliest_ms']:+.1f}..{td['latest_ms']:+.1f}; - is early), "
                f"{td['strikes']} strikes, {td['missed']} missed"
            )
        for name, path in figures.items():
            print(f"figure     {path}")
        if args.video:
            print(f"video      {args.video}")
    return 1 if rep.fell else 0


def cmd_reproduce(args) -> int:
    """Solve, validate and replay every gait spec in a directory; write a report (Tables I, II)."""
    from qdz.workflows.reproduce import reproduce

    ok = reproduce(
        args.configs,
        args.out,
        force=args.force,
        seconds=args.seconds,
        solver=args.solver,
        formulations=args.formulations,
        overlap=not args.serial,
    )
    return 0 if ok else 1


def cmd_bench(args) -> int:
    """Measure gait generation speed (qdz against IPOPT, formulations, cold start, nodes, batch)."""
    from qdz.workflows.bench import run

    run(args, "qdz bench " + " ".join(sys.argv[2:]))
    return 0


def cmd_sweep(args) -> int:
    """Solve a grid of gaits (a sweep config) in compiled, sharded batches into a resumable gait
    library (one writer at a time; --shard I/N solves a part of the grid into its own library)."""
    from qdz.workflows.sweep import load_sweep, parse_shard, run_sweep, summary_text

    cfg = load_sweep(args.config)
    if args.batch_size is not None and args.batch_size < 1:
        raise InputError(None, "--batch-size", args.batch_size, "must be at least 1")
    if args.pool_lanes is not None and args.pool_lanes < 1:
        raise InputError(None, "--pool-lanes", args.pool_lanes, "must be at least 1")
    shard = parse_shard(args.shard, cfg.size)
    import jax

    part = "" if shard is None else f", shard {shard[0]}/{shard[1]}"
    print(
        f"sweep {cfg.name}: {cfg.size} points"
        f" ({' x '.join(f'{len(v)} {a}' for a, v in cfg.axes)}{part}) on"
        f" {args.devices or jax.device_count()} {jax.default_backend()} device(s); the first batch"
        " compiles (minutes without the compilation cache) ...",
        file=sys.stderr,
        flush=True,
    )
    rep = run_sweep(
        cfg,
        args.out,
        batch_size=args.batch_size,
        progress=not args.no_progress,
        lanes=args.lanes,
        devices=args.devices,
        pool_lanes=args.pool_lanes,
        shard=shard,
    )
    print(
        f"solved     {rep.solved} now ({rep.skipped} finished before) in {rep.batches} batches of"
        f" {rep.lanes} lanes ({rep.lane_mode}) on {rep.devices} device(s): solve"
        f" {rep.solve_s:.1f} s, compile {rep.compile_s:.1f} s, wall {rep.wall_s:.1f} s"
    )
    print(summary_text(args.out))
    return 0


def cmd_library(args) -> int:
    """Summarise a gait library (each failed point with its status, iterations and worst
    constraint block) and draw its heat maps; or, as ``qdz library merge SHARD... --out LIB``,
    merge libraries of one sweep config (e.g. the shards of qdz sweep --shard) into one."""
    from qdz.workflows.sweep import heatmaps, summary, summary_text

    if args.lib == "merge" and (args.sources or args.out):
        return cmd_library_merge(args)
    if args.sources or args.out:
        raise InputError(
            None, "lib", " ".join([args.lib, *args.sources]), "give one library (or: merge ...)"
        )
    if args.json:
        print(json.dumps(summary(args.lib), indent=2))
    else:
        print(summary_text(args.lib))
    if not args.no_plots:
        for name, path in heatmaps(args.lib).items():
            if not args.json:
                print(f"figure     {path}")
    return 0


def cmd_library_merge(args) -> int:
    """``qdz library merge SHARD... --out LIB``: the finished points of every SHARD into LIB."""
    from qdz.workflows.sweep import merge_libraries, summary_text

    if args.out is None:
        raise InputError(None, "--out", None, "qdz library merge needs --out LIB")
    if not args.sources:
        raise InputError(None, "sources", None, "give one or more libraries to merge")
    taken = merge_libraries(args.out, args.sources)
    for src, n in taken.items():
        print(f"merged     {n} points from {src}")
    print(summary_text(args.out))
    return 0


def cmd_replay_library(args) -> int:
    """Replay every converged gait of a library in MuJoCo (parallel processes); record survival."""
    from qdz.workflows.sweep import replay_library, summary_text

    if args.workers is not None and args.workers < 1:
        raise InputError(None, "--workers", args.workers, "must be at least 1")
    replay_library(
        args.lib,
        seconds=args.seconds,
        workers=args.workers,
        force=args.force,
        progress=not args.no_progress,
    )
    print(summary_text(args.lib))
    return 0


def cmd_robustness(args) -> int:
    """Replay gaits under every controller and perturbation of a study config (pushes, model
    error, friction, terrain, sensor noise and delay; seeded) in parallel processes, and write
    the rollouts, the survival table, plots and report.md into a directory."""
    from qdz.workflows.robustness import largest_push, run_study

    if args.workers is not None and args.workers < 1:
        raise InputError(None, "--workers", args.workers, "must be at least 1")
    out = Path(args.out)
    summary = run_study(
        args.gaits,
        args.config,
        out,
        workers=args.workers,
        force=args.force,
        progress=not args.no_progress,
    )
    pairs = sorted({(r["gait"], r["controller"]) for r in summary["table"]})
    for g, c in pairs:
        push = largest_push(summary["table"], g, c)
        shown = "-" if push is None else f"{push:g} N s"
        print(f"{Path(g).name:<14} {c:<15} largest push survived 95 %: {shown}")
    print(
        f"wrote      {out}/ (report.md, rollouts.json, survival.json, plots/) in "
        f"{summary['wall_s']:.0f} s"
    )
    return 0


def cmd_sensitivity(args) -> int:
    """Print (and plot) how a solved gait's cost, torques, base height, step impulse and Bezier
    coefficients change per unit change of each spec parameter (and, with --robot, of the robot's
    named parameters: trunk mass and centre of mass, lower-leg length): the implicit derivatives
    of the spec's solution (its spec, from gait.json, solved again as ``qdz solve`` solves it)."""
    from qdz.workflows.sensitivity import bar_chart, gait_sensitivities, write_json

    sens, diff = gait_sensitivities(args.gait, robot_parameters=args.robot)
    print(sens.table())
    print(f"re-solved gait against the file: max |q difference| {diff:.2e}")
    if args.json:
        print(f"json       {write_json(sens, args.json)}")
    if args.plot:
        print(f"figure     {bar_chart(sens, args.plot)}")
    return 0 if sens.unique else 1


def cmd_learn(args) -> int:
    """Train a learned start (a flax MLP from spec to solution) on a gait library's converged
    points and write its model directory (weights.msgpack, model.json, loss.png)."""
    from qdz.learn.data import read_library
    from qdz.learn.store import save_model
    from qdz.learn.train import load_train_config, train

    out = Path(args.out)
    if out.exists() and not args.force:
        raise InputError(out, None, None, "already exists; pass --force to replace it")
    config = load_train_config(args.config, seed=args.seed)
    data = read_library(args.lib)
    print(
        f"learning from {args.lib}: {len(data.z)} converged points, z of {data.z.shape[1]} "
        f"entries ({data.info['nlp']['formulation']}, K = {data.info['nlp']['nodes']})"
        + (
            ""
            if data.multipliers is None
            else f" and their {data.multipliers.shape[1]} multipliers (a warm start)"
        ),
        file=sys.stderr,
        flush=True,
    )
    trained = train(data, config, progress=not args.no_progress)
    save_model(trained, out, force=args.force)
    m = trained.metrics
    print(
        f"trained    {trained.history['step'][-1]} steps in {trained.train_s:.1f} s (best at "
        f"{trained.best_step}), {trained.basis.sigma.size} PCA coordinates, hidden "
        f"{list(config.hidden)}, seed {config.seed}"
    )
    if m:
        print(
            f"validation {m['points']} held-out points: relative RMS error of z "
            f"{m['relative_rms']:.2e}, worst entry {m['max_scaled']:.2e} of its spread"
            + (
                f"; of the multipliers {m['multipliers_relative_rms']:.2e}"
                if "multipliers_relative_rms" in m
                else ""
            )
        )
    print(f"wrote      {out}/")
    return 0


def cmd_predict(args) -> int:
    """Write the gait a learned model predicts for a spec, without solving, with its constraint
    violations (the gait is the network's: check it with qdz validate)."""
    import dataclasses
    import warnings

    from qdz.gait.spec import load_spec
    from qdz.learn.store import load_model
    from qdz.workflows.pipeline import nlp_for, robot_for, solution_of, write_solution

    spec = load_spec(args.config)
    out = Path(args.out)
    if out.exists() and not args.force:
        raise InputError(out, None, None, "already exists; pass --force to replace it")
    model = load_model(args.model)
    robot = robot_for(spec)
    nlp = nlp_for(spec, robot)
    model.check(robot, nlp)
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        z = model.start(spec, robot)
    predict_s = time.perf_counter() - t0
    for w in caught:
        print(f"qdz: warning: {w.message}", file=sys.stderr)
    stats = dict(
        status="PREDICTED",
        converged=False,
        iterations=0,
        max_violation=float("nan"),
        objective=float(nlp.cost(z, spec.params())),
        stationarity=float("nan"),
    )
    timings = {
        "compile_s": 0.0,
        "solve_s": predict_s,
        "total_s": predict_s,
        "program": f"learned {args.model}",
    }
    sol = solution_of(spec, robot, nlp, z, "learned", stats, spec.options(), timings)
    worst = max((float(np.max(v)) for v in sol.violations.values() if np.size(v)), default=0.0)
    sol.gait.metadata["solver"]["max_violation"] = worst
    sol = dataclasses.replace(sol, max_violation=worst)
    write_solution(sol, out, force=args.force)
    print(sol.summary())
    print(f"wrote      {out}/")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="qdz",
        description="Rapid quadruped gait generation by decomposition into two bipeds "
        "(Ma & Ames, ICRA 2020).",
    )
    parser.add_argument("--version", action="version", version=f"qdz {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser(
        "check-model",
        help="load a robot config and check its dynamics against MuJoCo C",
        description=cmd_check_model.__doc__,
    )
    p.add_argument("config", help="robot config YAML (e.g. configs/robots/vision60.yaml)")
    p.add_argument(
        "--states", type=int, default=5, help="number of random states to check (default 5)"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the random states (default 0)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    _cache_args(p)
    p.set_defaults(func=cmd_check_model)

    p = sub.add_parser(
        "solve",
        help="solve one gait spec and write its gait directory",
        description=cmd_solve.__doc__,
    )
    p.add_argument("config", help="gait spec YAML (e.g. configs/paper/gait4.yaml)")
    p.add_argument(
        "--out",
        required=True,
        help="gait directory to write (refused if it exists, unless --force)",
    )
    p.add_argument(
        "--solver",
        choices=("qdz", "ipopt"),
        default="qdz",
        help="qdz's AL/LM solver (default) or IPOPT",
    )
    p.add_argument(
        "--formulation",
        choices=("decomposed", "full"),
        default=None,
        help="override the spec's formulation",
    )
    p.add_argument(
        "--init-from",
        default=None,
        metavar="DIR",
        help="start from this gait directory (e.g. the decomposed solution for a full-body "
        "solve) or from a learned model directory (qdz learn) instead of qdz's guess",
    )
    p.add_argument(
        "--predict",
        action="store_true",
        help="with --init-from GAIT_DIR (a library's gait): start from its tangent prediction "
        "for this spec, with its multipliers and penalty (as warm_start: tangent does)",
    )
    p.add_argument("--force", action="store_true", help="replace an existing gait directory")
    p.add_argument("--json", action="store_true", help="print the solver statistics as JSON")
    _cache_args(p)
    p.set_defaults(func=cmd_solve)

    p = sub.add_parser(
        "validate",
        help="check a gait against the full quadruped with MuJoCo C",
        description=cmd_validate.__doc__,
    )
    p.add_argument("gait", help="gait directory (written by qdz solve)")
    p.add_argument("--json", action="store_true", help="print the checks as JSON")
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser(
        "replay",
        help="simulate a gait in MuJoCo under a controller (default the PD law (22))",
        description=cmd_replay.__doc__,
    )
    p.add_argument("gait", help="gait directory (written by qdz solve)")
    p.add_argument("--seconds", type=float, default=20.0, help="simulated time (default 20 s)")
    p.add_argument(
        "--contact-timeconst",
        type=float,
        default=None,
        metavar="S",
        help="contact time constant, MuJoCo's solref[0] (default: the scene's, 0.02 s); a "
        "diagnostic of how the replay depends on the contact's softness",
    )
    p.add_argument(
        "--controller",
        default=None,
        metavar="NAME",
        help="pd (default: the paper's PD law (22)), pd-feedforward (plus the planned torques), or "
        "hzd (HZD tracking: phase from the state, reset at each touchdown, with feedforward)",
    )
    p.add_argument(
        "--feedforward",
        action="store_true",
        help="deprecated: --controller pd-feedforward",
    )
    p.add_argument(
        "--kp",
        default=None,
        metavar="A,B,C",
        help="PD law (22)'s k_p for hip roll, hip pitch, knee, N m/rad (default: the robot "
        "config's replay.kp, else the paper's 230,230,300)",
    )
    p.add_argument(
        "--kd",
        default=None,
        metavar="A,B,C",
        help="PD law (22)'s k_d for hip roll, hip pitch, knee, N m s/rad (default: the robot "
        "config's replay.kd, else the paper's 5,5,5)",
    )
    p.add_argument(
        "--placement",
        default=None,
        metavar="KX,KY",
        help="the hzd controller's foot-placement gains, s, as --placement=-0.2,0.1 (default: "
        "the robot config's replay.placement, else the Vision 60's -0.45,0.3)",
    )
    p.add_argument(
        "--video", default=None, help="write an MP4 (MUJOCO_GL=osmesa or egl when headless)"
    )
    p.add_argument(
        "--plots", default=None, help="directory for the PNG figures (default GAIT/replay)"
    )
    p.add_argument("--no-plots", action="store_true", help="do not write figures")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser(
        "reproduce",
        help="the paper's Tables I and II: solve, validate and replay every spec",
        description=cmd_reproduce.__doc__,
    )
    p.add_argument("configs", help="directory of gait specs (e.g. configs/paper)")
    p.add_argument(
        "--out", required=True, help="output directory (one gait directory per spec, report.md)"
    )
    p.add_argument("--seconds", type=float, default=20.0, help="replay duration (default 20 s)")
    p.add_argument("--solver", choices=("qdz", "ipopt"), default="qdz")
    p.add_argument(
        "--formulations",
        default=None,
        help="comma-separated formulations to solve every spec with (default: each spec's own; "
        "'decomposed,full' adds the full-body baseline for every gait)",
    )
    p.add_argument("--force", action="store_true", help="replace existing results in --out")
    p.add_argument(
        "--serial",
        action="store_true",
        help="one stage at a time: do not validate and replay a gait while the next one is solved "
        "(solve times then measured with nothing else running)",
    )
    _cache_args(p)
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser(
        "sweep",
        help="solve a grid of gaits in compiled, sharded batches into a resumable library",
        description=cmd_sweep.__doc__,
    )
    p.add_argument("config", help="sweep config YAML (e.g. configs/sweeps/smoke.yaml)")
    p.add_argument(
        "--out",
        required=True,
        help="library directory (created, or resumed if made by this config)",
    )
    p.add_argument(
        "--batch-size",
        type=int,
        default=None,
        help="lanes per batch, one compiled call (default: the config's, else 2 per device on the "
        "CPU and 256 per GPU, at most the grid; rounded up to a multiple of the devices)",
    )
    p.add_argument(
        "--devices",
        type=int,
        default=None,
        help="shard each batch over the first N visible devices (default: all of them)",
    )
    p.add_argument(
        "--lanes",
        choices=("auto", "vmap", "map", "pool"),
        default="auto",
        help="how each device solves its lanes: vmapped in lockstep, one by one in the program, or "
        "pool: the batch's points on --pool-lanes vmapped lanes, each refilled with the next "
        "point when its own is done (default auto: map on the CPU, vmap on GPUs)",
    )
    p.add_argument(
        "--pool-lanes",
        type=int,
        default=None,
        help="with --lanes pool: vmapped lanes in all (default: a quarter of the batch size)",
    )
    p.add_argument(
        "--shard",
        default=None,
        metavar="I/N",
        help="solve only shard I (0 to N-1) of N of the grid into --out (e.g. one job of a job "
        "array: --shard $SLURM_ARRAY_TASK_ID/N); join the shards with qdz library merge",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _cache_args(p)
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser(
        "library",
        help="summarise a gait library and draw heat maps; merge libraries (library merge)",
        description=cmd_library.__doc__,
    )
    p.add_argument("lib", help="library directory (written by qdz sweep), or: merge")
    p.add_argument(
        "sources", nargs="*", help="with merge: the libraries to merge (e.g. a sweep's shards)"
    )
    p.add_argument("--out", default=None, help="with merge: the merged library (new or resumed)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--no-plots", action="store_true", help="do not write LIB/heatmaps/*.png")
    p.set_defaults(func=cmd_library)

    p = sub.add_parser(
        "replay-library",
        help="replay every converged gait of a library in MuJoCo",
        description=cmd_replay_library.__doc__,
    )
    p.add_argument("lib", help="library directory (written by qdz sweep)")
    p.add_argument(
        "--seconds", type=float, default=20.0, help="simulated time per gait (default 20 s)"
    )
    p.add_argument(
        "--workers", type=int, default=None, help="parallel processes (default: the CPU count)"
    )
    p.add_argument("--force", action="store_true", help="replay gaits already replayed")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_replay_library)

    p = sub.add_parser(
        "robustness",
        help="survival of gaits x controllers under seeded perturbations",
        description=cmd_robustness.__doc__,
    )
    p.add_argument("gaits", nargs="+", metavar="GAIT_DIR", help="gait directories")
    p.add_argument(
        "--config",
        default="configs/experiments/robustness.yaml",
        help="study config (default configs/experiments/robustness.yaml)",
    )
    p.add_argument("--out", required=True, help="output directory (refused if it exists)")
    p.add_argument("--force", action="store_true", help="replace an existing output directory")
    p.add_argument(
        "--workers", type=int, default=None, help="parallel processes (default: the CPU count)"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_robustness)

    p = sub.add_parser(
        "sensitivity",
        help="derivatives of a solved gait with respect to its spec's parameters",
        description=cmd_sensitivity.__doc__,
    )
    p.add_argument("gait", help="gait directory (written by qdz solve)")
    p.add_argument("--json", metavar="FILE", help="write every derivative as JSON to FILE")
    p.add_argument("--plot", metavar="FILE", help="write a bar chart (PNG) to FILE")
    p.add_argument(
        "--robot",
        action="store_true",
        help="also by the robot's parameters (trunk_mass, trunk_com_x, trunk_com_z, "
        "lower_leg_length; the robot traced: one more compile)",
    )
    _cache_args(p)
    p.set_defaults(func=cmd_sensitivity)

    p = sub.add_parser(
        "learn",
        help="train a learned start (spec -> solution) on a gait library",
        description=cmd_learn.__doc__,
    )
    p.add_argument("lib", help="library directory (written by qdz sweep)")
    p.add_argument("--out", required=True, help="model directory to write")
    p.add_argument(
        "--config", default=None, help="training config (configs/experiments/learn_*.yaml)"
    )
    p.add_argument("--seed", type=int, default=None, help="seed (default: the config's, else 0)")
    p.add_argument("--force", action="store_true", help="replace an existing model directory")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_learn)

    p = sub.add_parser(
        "predict",
        help="write the gait a learned model predicts for a spec (no solve)",
        description=cmd_predict.__doc__,
    )
    p.add_argument("model", help="model directory (written by qdz learn)")
    p.add_argument("config", help="gait spec YAML")
    p.add_argument("--out", required=True, help="gait directory to write")
    p.add_argument("--force", action="store_true", help="replace an existing gait directory")
    _cache_args(p)
    p.set_defaults(func=cmd_predict)

    from qdz.workflows.bench import add_arguments

    p = sub.add_parser(
        "bench",
        help="measure gait generation speed (optionally appended to BENCHMARKS.md)",
        description=cmd_bench.__doc__,
    )
    add_arguments(p)
    _cache_args(p)
    p.set_defaults(func=cmd_bench)
    return parser


def _cache_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--cache-dir",
        default=None,
        help="JAX compilation cache directory (default $QDZ_CACHE_DIR or ~/.cache/qdz/jax)",
    )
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
