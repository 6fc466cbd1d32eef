"""The Python API under the CLI: solve a gait spec, write and read gait directories, validate and
replay them.  Each ``qdz`` subcommand is a thin layer over one function here::

    import qdz
    qdz.enable_float64()
    spec = qdz.load_spec("configs/paper/gait4.yaml")
    sol = qdz.solve_spec(spec)                 # the NLP (21) with qdz's solver (or solver="ipopt")
    qdz.write_solution(sol, "out/gait4")       # gait.npz + gait.json (+ diagnostics.json)
    gait = qdz.load_gait("out/gait4")
    print(qdz.validate(gait, qdz.load_robot(spec.robot)).passed)
    rep = qdz.replay(gait, qdz.load_robot(spec.robot), seconds=20.0)

The solve returns a :class:`GaitSolution`: the composed gait with its metadata and diagnostics,
made from the solver's raw :class:`qdz.solver.Result` (arrays, batchable).  The programs behind
it are compiled once per process and kept across processes by :mod:`qdz.workflows.programs`;
batches, lanes and sharding are :mod:`qdz.workflows.batching`'s.  Their names stay importable
from here.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import os
import platform
import time
import warnings
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from qdz.errors import InputError
from qdz.gait.files import JSON, Gait, compose, save_gait
from qdz.gait.guess import initial_guess
from qdz.gait.nlp import STANCE, SWING, GaitNLP, Variables
from qdz.gait.spec import GaitSpec
from qdz.robot.model import Robot, load_robot
from qdz.solver import Options, WarmStart, status_name
from qdz.solver.ipopt import solve_ipopt
from qdz.workflows.batching import (  # noqa: F401  (re-exported: the names of this module)
    LANE_MODES,
    batch_shardings,
    lane_mode,
    pool_lane_count,
)
from qdz.workflows.programs import (  # noqa: F401  (re-exported: the names of this module)
    _COMPILED,
    QDZ_VERSION,
    _compile_through_cache,
    _Program,
    _program,
    _program_file,
    _qdz_program,
    _source_hash,
    batch_program,
    block_values,
    gait_problem,
)
from qdz.workflows.runtime import blas_thread_count, blas_threads

SOLVERS = ("qdz", "ipopt")
DIAGNOSTICS = "diagnostics.json"


@dataclasses.dataclass(frozen=True, eq=False)
class GaitSolution:
    """The outcome of :func:`solve_spec`: a solved gait spec, composed, with its metadata (the
    solver's raw arrays are a :class:`qdz.solver.Result`; this was ``Solution``, still
    importable under that name with a DeprecationWarning).

    Attributes:
      spec: the :class:`GaitSpec` solved.  gait: the composed :class:`Gait` (also when the solve
        failed: it is the last iterate, for diagnosis).  z: (size,) the NLP's solution vector.
      solver: 'qdz' or 'ipopt'.  status: the solver's status name ('SUCCESS' when converged).
      converged: bool.  iterations: int.  max_violation, objective, stationarity: floats
        (stationarity is NaN for IPOPT, which reports its own).
      violations: block name -> (entries,) worst violation per node/interval
        (:meth:`GaitNLP.violations`).
      timings: compile_s, solve_s, total_s.
    """

    spec: GaitSpec
    gait: Gait
    z: np.ndarray
    solver: str
    status: str
    converged: bool
    iterations: int
    max_violation: float
    objective: float
    stationarity: float
    violations: dict
    timings: dict

    def summary(self) -> str:
        """A one-screen text summary."""
        s, gait, t = self.spec, self.gait, self.timings
        f_lo, f_hi = s.frequency
        # the tolerances the solve was held to (its recorded options; the spec's when none are)
        used, spec_options = gait.solver_options, s.options()
        tol_v = used.get("tol_violation", spec_options.tol_violation)
        tol_s = used.get("tol_stationarity", spec_options.tol_stationarity)
        lines = [
            f"gait       {s.name} ({s.formulation}, K = {s.nodes}, "
            f"Bezier degree {s.bezier_degree})",
            f"spec       frequency {_span(f_lo, f_hi)} Hz (T = {gait.period:.4f} s), clearance "
            f"{_span(s.clearance_min, s.clearance_max)} m, speed {s.speed:g} m/s, "
            f"|u| <= {s.torque_limit:g} N m",
            f"solver     {self.solver}: {self.status} after {self.iterations} iterations",
            f"           max violation {self.max_violation:.2e} (tolerance {tol_v:g}), "
            f"stationarity {self.stationarity:.2e} (tolerance {tol_s:g}), "
            f"cost {self.objective:.4e}",
            f"time       compile {t['compile_s']:.1f} s ({t.get('program', '-')}), "
            f"solve {t['solve_s']:.2f} s, "
            f"total {t['total_s']:.1f} s",
            f"gait       max |u| {np.max(np.abs(gait.u)):.1f} N m, "
            f"base height {np.mean(gait.q[:, 2]):.3f} m, "
            f"speed {gait.speed:+.3f} m/s",
        ]
        if not self.converged:
            lines += self._violated(tol_v)
        return "\n".join(lines)

    def _violated(self, tol_v: float) -> list[str]:
        """The summary's lines on the blocks violated above ``tol_v``."""
        bad = worst_blocks(self.violations, tol_v)
        if not bad:
            return [
                f"no block violated above tol_violation {tol_v:g}: not converged in stationarity"
            ]
        lines = [f"violated blocks (worst entry, above tol_violation {tol_v:g}):"]
        for name, v in bad[:12]:
            lines.append(f"  {name:26s} {v['max']:.2e} at {v['where']}")
        if bad[0][0] == "impact" and self.spec.formulation == "decomposed":
            strike = float(np.sum(self.gait.impulse[~self.gait.stance, 2]))
            lines.append(
                f"  (touchdown impulse {strike:.3g} N s: under the ansatz eq. (20) closes exactly "
                "only for a soft"
            )
            lines.append(
                "   landing or at a pose where G(q) Lambda = 0, qdz.sim.validation; "
                "`qdz validate` shows the impact map)"
            )
        return lines


def _span(lo, hi) -> str:
    return f"{lo:g}" if lo == hi else f"{lo:g}..{hi:g}"


def worst_blocks(violations: dict, tol: float = 0.0) -> list[tuple[str, dict]]:
    """Blocks whose worst violation exceeds ``tol``, worst first: (name, {max, where, entries})."""
    out = []
    for name, v in violations.items():
        v = np.asarray(v)
        if v.size and float(np.max(v)) > tol:
            out.append(
                (
                    name,
                    {
                        "max": float(np.max(v)),
                        "where": f"entry {int(np.argmax(v))} of {v.size}",
                        "entries": v.tolist(),
                    },
                )
            )
    return sorted(out, key=lambda kv: -kv[1]["max"])


_NLPS: dict[Any, GaitNLP] = {}
_ROBOTS: dict[Any, Robot] = {}


def robot_for(spec: GaitSpec) -> Robot:
    """The spec's robot, loaded once per process (keyed by config path and modification time)."""
    path = Path(spec.robot)
    key = (os.fspath(path), path.stat().st_mtime_ns if path.exists() else None)
    if key not in _ROBOTS:
        _ROBOTS[key] = load_robot(path)
    return _ROBOTS[key]


def nlp_for(spec: GaitSpec, robot: Robot | None = None) -> GaitNLP:
    robot = robot or robot_for(spec)
    key = (id(robot), spec.formulation, spec.nodes, spec.bezier_degree)
    if key not in _NLPS:
        _NLPS[key] = GaitNLP.from_spec(robot, spec)
    return _NLPS[key]


def full_start(nlp: GaitNLP, gait: Gait, source: Any = None) -> np.ndarray:
    """The full-body NLP's variables z at the quadruped trajectory of ``gait`` (a gait of either
    formulation, e.g. a decomposed solution): the start of a full-body solve refined from it.

    A decomposed solution composed this way satisfies the full-body NLP's constraints to its own
    tolerance (the decomposition is exact; tests/test_reproduce.py checks it), so the full-body
    solve starts feasible, near the symmetric gait, instead of from qdz's guess.  ``source``
    (the gait's directory) names the gait in errors."""
    if nlp.formulation.name != "full":
        raise InputError(
            None, "--init-from", source, "starts a full-body solve only (formulation: full)"
        )
    K = nlp.n_nodes
    if gait.q.shape != (K, 18) or gait.bezier.shape != (12, nlp.degree + 1):
        raise InputError(
            None,
            "--init-from",
            source,
            f"gait has {gait.q.shape[0]} nodes and Bezier degree {gait.bezier.shape[1] - 1}, "
            f"the spec {K} and {nlp.degree}",
        )
    v = Variables(
        q=gait.q,
        dq=gait.dq,
        ddq=gait.ddq,
        u=gait.u,
        lam=gait.grf[:, list(STANCE)],
        lam_c=np.zeros((K, 0)),
        alpha=gait.bezier,
        T=np.asarray(gait.period),
        dq_plus=gait.dq_post,
        Lambda=gait.impulse[list(SWING)],
        Lambda_c=np.zeros(0),
    )
    return np.asarray(nlp.layout.ravel(v), float)


def solve_spec(
    spec: GaitSpec,
    *,
    solver: str = "qdz",
    options: Options | None = None,
    robot: Robot | None = None,
    z0=None,
    warm: WarmStart | None = None,
) -> GaitSolution:
    """Solve the gait NLP of ``spec`` from qdz's initial guess (or ``z0``) and compose the gait.

    ``options`` defaults to ``spec.options()`` (the spec's ``solver:`` section over the defaults);
    IPOPT gets the same tolerances (``tol`` = tol_stationarity, ``constr_viol_tol`` =
    tol_violation) and the same exact derivatives.  ``warm``: the multipliers and penalty to start
    qdz's solver from besides ``z0`` (:class:`qdz.solver.WarmStart`; a learned model's, for
    example); IPOPT takes none."""
    if solver not in SOLVERS:
        raise InputError(None, "solver", solver, f"must be one of {', '.join(SOLVERS)}")
    if warm is not None and solver != "qdz":
        raise InputError(None, "solver", solver, "only qdz's solver takes a warm start")
    t_start = time.perf_counter()
    robot = robot or robot_for(spec)
    nlp = nlp_for(spec, robot)
    p = spec.params()
    options = options or spec.options()
    if z0 is None:
        z0 = nlp.layout.ravel(initial_guess(nlp, p, spec.standing_height))
    z0 = jnp.asarray(z0, float)
    if solver == "qdz":
        z, stats, values, timings = _solve_qdz(nlp, z0, p, options, warm)
    else:
        z, stats, values, timings = _solve_ipopt(nlp, z0, p, options)
    timings["total_s"] = time.perf_counter() - t_start
    timings["program"] = timings.pop("program")  # gait.json's order: compile, solve, total, program
    return solution_of(spec, robot, nlp, z, solver, stats, options, timings, values)


def _solve_qdz(nlp: GaitNLP, z0, p, options: Options, warm: WarmStart | None = None):
    """(z, stats, (c, g) at z, timings) of qdz's solver (:func:`solve_spec`)."""
    program, compile_s = _qdz_program(nlp, z0, p, options, warm)
    with blas_threads():
        t0 = time.perf_counter()
        res = jax.block_until_ready(program(z0, p, options, warm=warm))
        solve_s = time.perf_counter() - t0
    stats = dict(
        status=status_name(res.status),
        converged=bool(res.converged),
        iterations=int(res.iterations),
        max_violation=float(res.max_violation),
        objective=float(res.objective),
        stationarity=float(res.stationarity),
    )
    values = (np.asarray(res.eq_values), np.asarray(res.ineq_values))
    timings = {"compile_s": compile_s, "solve_s": solve_s, "program": program.source}
    return np.asarray(res.z), stats, values, timings


def ipopt_gait(nlp: GaitNLP, z0, p, options: Options, **ipopt_options) -> dict:
    """IPOPT's raw result (:func:`qdz.solver.ipopt.solve_ipopt`) on this NLP at ``p`` from ``z0``,
    with qdz's own node-wise derivatives and tolerances: the one place the gait NLP is handed to
    IPOPT (``solve_spec``, ``qdz bench``, scripts/ipopt_gait.py).  ``ipopt_options`` (max_iter,
    print_level, ...) pass through; max_iter defaults to the options'."""
    lo, hi = nlp.bounds(p)
    ipopt_options.setdefault("max_iter", options.max_iter)
    return solve_ipopt(
        None,
        z0,
        residual=nlp.residual,
        eq=nlp.eq,
        ineq=nlp.ineq,
        lower=lo,
        upper=hi,
        params=p,
        options=options,
        jac=nlp.jacobians(),
        **ipopt_options,
    )


def _solve_ipopt(nlp: GaitNLP, z0, p, options: Options):
    """(z, stats, None, timings) of IPOPT with the same derivatives (:func:`solve_spec`)."""
    out = ipopt_gait(nlp, z0, p, options)
    stats = dict(
        status=out["status"],
        converged=bool(out["converged"]),
        iterations=int(out["iterations"]),
        max_violation=float(out["max_violation"]),
        objective=float(out["objective"]),
        stationarity=float("nan"),
    )
    timings = {
        "compile_s": out["compile_time"],
        "solve_s": out["wall_time"],
        "program": "ipopt callbacks",
    }
    return np.asarray(out["z"]), stats, None, timings


def solution_of(
    spec: GaitSpec,
    robot: Robot,
    nlp: GaitNLP,
    z,
    solver: str,
    stats: dict,
    options: Options,
    timings: dict,
    values=None,
) -> GaitSolution:
    """The :class:`GaitSolution` of ``spec`` at the solver's point ``z``: the composed gait, its
    metadata and the per-block violations.  ``stats``: status, converged, iterations,
    max_violation, objective, stationarity.  ``values``: (c, g), the equalities and inequalities
    at z as the solver evaluated them (qdz's :class:`~qdz.solver.Result` has them), else they
    are evaluated here (:func:`block_values`: one more program to compile, ~8 s on 2 cores)."""
    z = np.asarray(z)
    p = spec.params()
    blocks = block_values(nlp, z, p) if values is None else nlp.split_blocks(*values)
    violations = nlp.violations(z, p, blocks)
    rows = tuple(sum(int(np.prod(np.shape(b))) for b in part.values()) for part in blocks)
    meta = gait_metadata(spec, robot, nlp, solver, stats, options, timings, rows)
    gait = compose(nlp, z, p, meta)
    return GaitSolution(
        spec=spec, gait=gait, z=z, solver=solver, violations=violations, timings=timings, **stats
    )


def gait_metadata(
    spec: GaitSpec,
    robot: Robot,
    nlp: GaitNLP,
    solver: str,
    stats: dict,
    options: Options,
    timings: dict,
    rows: tuple[int, int],
) -> dict:
    """The contents of gait.json: versions, names, the robot, the spec, the NLP's sizes, the
    solver's statistics and options, timings and the machine.  ``rows``: the NLP's (equality,
    inequality) row counts."""
    c_shape, g_shape = rows
    cfg = robot.config
    return {
        "qdz_version": QDZ_VERSION,
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "joint_names": list(robot.joint_names),
        "actuator_names": list(robot.actuator_names),
        "robot": {
            "name": robot.name,
            "config": os.fspath(cfg.file),
            "asset": os.fspath(cfg.asset),
            "asset_sha256": robot.asset_hash,
            "scene": None if cfg.scene is None else os.fspath(cfg.scene),
            "mass": robot.mass,
        },
        "spec": {**spec.to_dict(), "period": [spec.period_min, spec.period_max]},
        "nlp": {
            "formulation": nlp.formulation.name,
            "nodes": nlp.n_nodes,
            "bezier_degree": nlp.degree,
            "variables": nlp.layout.size,
            "equalities": c_shape,
            "inequalities": g_shape,
        },
        "solver": {
            "name": solver,
            **stats,
            "options": {f.name: getattr(options, f.name) for f in dataclasses.fields(options)},
        },
        "timings": timings,
        "machine": machine_info(),
    }


def machine_info() -> dict:
    """Where a result was computed: platform, processor, CPU count, Python, jax and its back end,
    and the BLAS thread count of the solves (:func:`qdz.workflows.runtime.blas_thread_count`;
    None: the library's default), on which the CPU kernels' rounding, and so the iterations,
    depend."""
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "blas_threads": blas_thread_count(),
    }


def write_solution(
    solution: GaitSolution,
    directory: str | os.PathLike,
    *,
    force: bool = False,
    extra_files: dict[str, bytes] | None = None,
) -> Path:
    """Write the gait directory (atomically; refuses an existing one unless ``force``), with
    ``diagnostics.json``: the worst violation of every constraint block at every node, and any
    ``extra_files`` (name -> bytes)."""
    diag = {
        "status": solution.status,
        "converged": solution.converged,
        "max_violation": solution.max_violation,
        "violated_blocks": [
            name
            for name, _ in worst_blocks(solution.violations, solution.spec.options().tol_violation)
        ],
        "blocks": {k: np.asarray(v).tolist() for k, v in solution.violations.items()},
    }
    return save_gait(
        directory,
        solution.gait,
        force=force,
        extra_files={
            DIAGNOSTICS: (json.dumps(diag, indent=2) + "\n").encode(),
            **(extra_files or {}),
        },
    )


def robot_of_gait(gait: Gait, gait_dir: str | os.PathLike | None = None) -> Robot:
    """The robot a gait was made for, from gait.json's ``robot.config``; its asset must still have
    the recorded hash (else the gait's dynamics would not be the model's)."""
    file = Path(gait_dir) / JSON if gait_dir is not None else None
    info = gait.metadata["robot"]
    config = Path(info["config"])
    if not config.is_file():
        raise InputError(file, "robot.config", info["config"], "robot config not found")
    robot = load_robot(config)
    if robot.asset_hash != info["asset_sha256"]:
        raise InputError(
            file,
            "robot.asset_sha256",
            info["asset_sha256"][:16],
            f"the asset {robot.config.asset} has changed since the gait was made "
            f"(now {robot.asset_hash[:16]})",
        )
    return robot


def __getattr__(name: str):
    if name == "Solution":
        warnings.warn(
            "qdz.workflows.pipeline.Solution is renamed GaitSolution (qdz.solver.Result is the "
            "solver's raw result); Solution is deprecated",
            DeprecationWarning,
            stacklevel=2,
        )
        return GaitSolution
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
