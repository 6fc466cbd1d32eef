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

Compiled solvers are cached per process, keyed by the static choices (robot, formulation, nodes,
Bezier degree, iteration caps), so a second spec with the same choices does not recompile; with
JAX's persistent compilation cache (:func:`qdz.enable_compilation_cache`, on by default in the
CLI) a second process does not either.
"""

from __future__ import annotations

import dataclasses
import datetime
import functools
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from qdz import __version__
from qdz.errors import InputError
from qdz.gait.files import Gait, compose, save_gait
from qdz.gait.nlp import GaitNLP
from qdz.gait.spec import GaitSpec
from qdz.robot.model import Robot, load_robot
from qdz.solver import Options, status_name
from qdz.workflows.runtime import blas_threads

SOLVERS = ("qdz", "ipopt")
DIAGNOSTICS = "diagnostics.json"


@dataclasses.dataclass(frozen=True, eq=False)
class Solution:
    """The outcome of :func:`solve_spec`.

    Attributes:
      spec: the :class:`GaitSpec` solved.  gait: the composed :class:`Gait` (also when the solve
        failed: it is the last iterate, for diagnosis).  z: (size,) the NLP's solution vector.
      solver: 'qdz' or 'ipopt'.  status: the solver's status name ('SUCCESS' when converged).
      converged: bool.  iterations: int.  max_violation, objective, stationarity: floats
        (stationarity is NaN for IPOPT, which reports its own).
      violations: block name -> (entries,) worst violation per node/interval (:meth:`GaitNLP.violations`).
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
        s = self.spec
        f_lo, f_hi = s.frequency
        # the tolerances the solve was held to (its recorded options; the spec's when none are)
        used, spec_options = self.gait.solver_options, s.options()
        tol_v = used.get("tol_violation", spec_options.tol_violation)
        tol_s = used.get("tol_stationarity", spec_options.tol_stationarity)
        lines = [
            f"gait       {s.name} ({s.formulation}, K = {s.nodes}, Bezier degree {s.bezier_degree})",
            f"spec       frequency {_span(f_lo, f_hi)} Hz (T = {self.gait.period:.4f} s), clearance "
            f"{_span(s.clearance_min, s.clearance_max)} m, speed {s.speed:g} m/s, |u| <= {s.torque_limit:g} N m",
            f"solver     {self.solver}: {self.status} after {self.iterations} iterations",
            f"           max violation {self.max_violation:.2e} (tolerance {tol_v:g}), stationarity "
            f"{self.stationarity:.2e} (tolerance {tol_s:g}), cost {self.objective:.4e}",
            f"time       compile {self.timings['compile_s']:.1f} s ({self.timings.get('program', '-')}), "
            f"solve {self.timings['solve_s']:.2f} s, "
            f"total {self.timings['total_s']:.1f} s",
            f"gait       max |u| {np.max(np.abs(self.gait.u)):.1f} N m, base height {np.mean(self.gait.q[:, 2]):.3f} m, "
            f"speed {self.gait.speed:+.3f} m/s",
        ]
        if not self.converged:
            bad = worst_blocks(self.violations, tol_v)
            if bad:
                lines.append(f"violated blocks (worst entry, above tol_violation {tol_v:g}):")
                for name, v in bad[:12]:
                    lines.append(f"  {name:26s} {v['max']:.2e} at {v['where']}")
                if bad[0][0] == "impact" and s.formulation == "decomposed":
                    strike = float(np.sum(self.gait.impulse[~self.gait.stance, 2]))
                    lines.append(
                        f"  (touchdown impulse {strike:.3g} N s: under the ansatz eq. (20) closes exactly only for a soft"
                    )
                    lines.append(
                        "   landing or at a pose where G(q) Lambda = 0, qdz.sim.validation; `qdz validate` shows the impact map)"
                    )
            else:
                lines.append(
                    f"no block violated above tol_violation {tol_v:g}: not converged in stationarity"
                )
        return "\n".join(lines)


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


# --------------------------------------------------------------------------------------------
# Solving
# --------------------------------------------------------------------------------------------
_COMPILED: dict[Any, Any] = {}
_NLPS: dict[Any, GaitNLP] = {}
_ROBOTS: dict[Any, Robot] = {}


def robot_for(spec: GaitSpec) -> Robot:
    """The spec's robot, loaded once per process (keyed by config path and modification time)."""
    path = Path(spec.robot)
    key = (os.fspath(path), path.stat().st_mtime_ns if path.exists() else None)
    if key not in _ROBOTS:
        _ROBOTS[key] = load_robot(path)
    return _ROBOTS[key]


def _qdz_program(nlp: GaitNLP, z0, p, options: Options):
    """The compiled solve for this NLP and these static options, and the compile time it took."""
    return _program(nlp, z0, p, options, batched=False)


#: How the lanes of a batch are solved: 'vmap' (one batched program; lanes run in lockstep until
#: the slowest is done), 'map' (``lax.map``: one lane after another inside the program, each
#: stopping at its own iteration count, with exactly the arithmetic of a single solve) or 'pool'
#: (:func:`qdz.solver.solve_pool`: the batch's points on fewer vmapped lanes, each lane taking the
#: next point as soon as its own is done, inside the program).
LANE_MODES = ("vmap", "map", "pool")


def lane_mode(mode: str = "auto", platform: str | None = None) -> str:
    """'auto' -> 'map' on the CPU, 'vmap' elsewhere.

    Why not vmap on the CPU: a 2-core CPU gains nothing from batching the lanes (a single solve
    already keeps both cores busy), lockstep then wastes the iterations the slow lanes add (46 % on
    the smoke sweep: 2,516 iterations of work, 3,672 run), and batched arithmetic rounds
    differently from a single solve, which the gait NLP's flat cost amplifies into a different
    iterate path (a lane of the smoke sweep took 382 iterations where its single solve took 316).
    Mapped lanes are single solves, bit for bit.  GPUs need the batch: vmap there."""
    import jax

    if mode == "auto":
        return "map" if (platform or jax.default_backend()) == "cpu" else "vmap"
    if mode not in LANE_MODES:
        raise InputError(None, "lanes", mode, f"must be one of auto, {', '.join(LANE_MODES)}")
    return mode


def batch_program(
    nlp: GaitNLP,
    z0,
    params,
    options: Options,
    mesh=None,
    lanes: str = "auto",
    pool_lanes: int | None = None,
    parent_slots: int = 1,
):
    """The compiled solve of a batch of problems of this NLP, (z0 (B, size), params with a leading
    batch axis B) -> a Result with a leading axis B, and the compile time it took.  ``lanes``:
    see :func:`lane_mode` (the lanes vmapped, or mapped one by one).

    With ``mesh`` (a one-axis :class:`jax.sharding.Mesh`, axis name ``'batch'``), the batch axis
    of the inputs and of the result is sharded over the mesh's devices (``shard_map``: each device
    solves its own B / devices lanes; B must be a multiple of the device count) and the options
    are replicated; call it with inputs placed by :func:`batch_shardings`.  Cached per process by
    the NLP's static choices, the static options, the batch shape, the mesh and the lane mode.
    ``pool_lanes``: with ``lanes='pool'``, the vmapped lanes in all (split over the mesh's devices;
    default a quarter of the batch); ``parent_slots``: the width of a pool program's ``parents``
    argument (continuation, :func:`qdz.solver.solve_pool`; with a mesh, each device's parents
    index its own lanes)."""
    return _program(
        nlp,
        z0,
        params,
        options,
        batched=True,
        mesh=mesh,
        lanes=lanes,
        pool_lanes=pool_lanes,
        parent_slots=parent_slots,
    )


def pool_lane_count(requested: int | None, batch: int, n_dev: int, key: str = "pool_lanes") -> int:
    """The pool's vmapped lanes in all: ``requested``, or a quarter of ``batch`` (at least one per
    device); a positive multiple of the ``n_dev`` devices, else :class:`InputError` under ``key``."""
    lanes = int(requested or n_dev * max(1, batch // (4 * n_dev)))
    if lanes < 1 or lanes % n_dev:
        raise InputError(None, key, lanes, f"must be a positive multiple of the {n_dev} device(s)")
    return lanes


def gait_problem(nlp: GaitNLP, z0, p):
    """The solver's problem (:func:`qdz.solver.problem`) for this NLP at ``p``, started at ``z0``:
    bounds, node-wise Jacobians and the typical scale from the NLP."""
    from qdz.solver import problem

    lo, hi = nlp.bounds(p)
    return problem(
        None,
        z0,
        residual=nlp.residual,
        eq=nlp.eq,
        ineq=nlp.ineq,
        lower=lo,
        upper=hi,
        params=p,
        jac=nlp.jacobians(),
        typical=nlp.typical_scale(z0),
    )


def batch_shardings(mesh):
    """(batch-axis sharding, replicated sharding) on a one-axis mesh named ``'batch'``."""
    from jax.sharding import NamedSharding, PartitionSpec

    return NamedSharding(mesh, PartitionSpec("batch")), NamedSharding(mesh, PartitionSpec())


class _Program:
    """A compiled solver program taking and returning pytrees (z0, params, options) -> Result.

    Built from a flat function of the leaves, so that it can be exported (:mod:`jax.export`) and
    read back in another process without tracing: see :func:`_program`."""

    def __init__(self, compiled, in_tree, source: str, parents_shape: tuple | None = None):
        import dataclasses as dc

        import jax

        from qdz.solver import Result

        #: 'read back' (from the program cache), 'stored' (compiled and kept there) or 'compiled'.
        self.compiled, self.in_tree, self.source = compiled, in_tree, source
        #: (B, slots) of a pool program's parents argument (see :func:`qdz.solver.solve_pool`), else None.
        self.parents_shape = parents_shape
        self.out_tree = jax.tree.structure(Result(**{f.name: 0 for f in dc.fields(Result)}))

    def __call__(self, z0, p, options, parents=None):
        """The solve from z0 at p; a pool program also takes its problems' ``parents`` ((B, slots)
        ints, -1 padded; default none: every problem starts from its own z0)."""
        import jax

        args = (z0, p, options)
        if self.parents_shape is not None:
            args += (np.full(self.parents_shape, -1, np.int32) if parents is None else parents,)
        elif parents is not None:
            raise ValueError("only a pool program (lanes='pool') takes parents")
        leaves, tree = jax.tree.flatten(args)
        if tree != self.in_tree:
            raise ValueError("arguments do not match the compiled program's structure")
        return jax.tree.unflatten(self.out_tree, self.compiled(*leaves))


_SOURCE_HASH: str | None = None


def _source_hash() -> str:
    """sha256 of qdz's own source files: an exported program is valid only for the code that made it."""
    global _SOURCE_HASH
    if _SOURCE_HASH is None:
        import hashlib

        h = hashlib.sha256()
        for f in sorted(Path(__file__).resolve().parents[1].rglob("*.py")):
            h.update(f.name.encode() + b"\0" + f.read_bytes())
        _SOURCE_HASH = h.hexdigest()
    return _SOURCE_HASH


def _program_file(nlp: GaitNLP, leaves, in_tree, batched, mode, pool_lanes=None) -> Path | None:
    """Where the exported program of this NLP and these arguments is kept, or None (no cache)."""
    import hashlib

    import jax
    import jaxlib

    from qdz.workflows import runtime

    if runtime.PROGRAM_DIR is None:
        return None
    cfg = nlp.robot.config
    ident = json.dumps(
        {
            "qdz": __version__,
            "source": _source_hash(),
            "jax": jax.__version__,
            "jaxlib": jaxlib.__version__,
            "backend": jax.default_backend(),
            "device": jax.devices()[0].device_kind,
            "x64": bool(jax.config.jax_enable_x64),
            "robot_asset": nlp.robot.asset_hash,
            "robot_config": hashlib.sha256(Path(cfg.file).read_bytes()).hexdigest()
            if cfg.file
            else None,
            "nlp": [nlp.formulation.name, nlp.n_nodes, nlp.degree],
            "batched": batched,
            "lanes": mode,
            "pool_lanes": pool_lanes,
            "in_tree": str(in_tree),
            "args": [[list(np.shape(x)), str(np.asarray(x).dtype)] for x in leaves],
        },
        sort_keys=True,
    )
    return runtime.PROGRAM_DIR / (hashlib.sha256(ident.encode()).hexdigest()[:32] + ".jaxexport")


def _program(
    nlp: GaitNLP,
    z0,
    p,
    options: Options,
    batched: bool,
    mesh=None,
    lanes: str = "auto",
    pool_lanes: int | None = None,
    parent_slots: int = 1,
):
    """The compiled solve (single or batched) and the seconds it took to get it.

    Without a mesh, the program is a function of the arguments' leaves, exported with
    :mod:`jax.export` into the program cache (``runtime.PROGRAM_DIR``, next to JAX's compilation
    cache) keyed by everything it depends on (qdz's source, jax, the back end, the robot, the NLP's
    static choices, the argument shapes and the static options).  A later process reads it back
    and compiles it without tracing or lowering qdz's Python: with JAX's compilation cache warm, 5 s
    instead of 30 s or more."""
    import jax
    from jax.sharding import PartitionSpec as P

    from qdz.solver import solve_pool, solve_problem

    mode = (
        lane_mode(lanes, mesh.devices.flat[0].platform if mesh is not None else None)
        if batched
        else None
    )
    n_dev = 1 if mesh is None else mesh.devices.size
    pool_lanes = pool_lane_count(pool_lanes, z0.shape[0], n_dev) if mode == "pool" else None
    parents_shape = (z0.shape[0], int(parent_slots)) if mode == "pool" else None
    # The static options (iteration caps, curvature, phases) are the options' tree structure.
    key = (
        batched,
        mode,
        id(nlp.robot),
        nlp.formulation.name,
        nlp.n_nodes,
        nlp.degree,
        jax.tree.structure(options),
        tuple(z0.shape) if batched else None,
        pool_lanes,
        parents_shape,
        None if mesh is None else tuple(d.id for d in mesh.devices.flat),
    )
    if key in _COMPILED:
        return _COMPILED[key], 0.0
    t0 = time.perf_counter()
    args = (z0, p, options) + ((np.full(parents_shape, -1, np.int32),) if parents_shape else ())
    leaves, in_tree = jax.tree.flatten(args)
    file = _program_file(nlp, leaves, in_tree, batched, mode, pool_lanes) if mesh is None else None

    def make():
        build = functools.partial(gait_problem, nlp)

        def one(z0, p, options):
            return solve_problem(build(z0, p), z0, options)

        if not batched:
            fn = one
        elif mode == "pool":

            def fn(z0, p, options, parents):
                return solve_pool(build, z0, p, options, pool_lanes // n_dev, parents)
        elif mode == "vmap":
            fn = jax.vmap(one, in_axes=(0, 0, None))
        else:

            def fn(z0, p, options):
                return jax.lax.map(lambda zp: one(zp[0], zp[1], options), (z0, p))

        if mesh is not None:
            lanes_sh, replicated = batch_shardings(mesh)
            in_specs = (P("batch"), P("batch"), P()) + ((P("batch"),) if parents_shape else ())
            fn = jax.shard_map(
                fn, mesh=mesh, in_specs=in_specs, out_specs=P("batch"), check_vma=False
            )
            in_sh = tuple(
                jax.tree.leaves(
                    (
                        jax.tree.map(lambda _: lanes_sh, z0),
                        jax.tree.map(lambda _: lanes_sh, p),
                        jax.tree.map(lambda _: replicated, options),
                    )
                    + ((lanes_sh,) if parents_shape else ())
                )
            )
        else:
            in_sh = lanes_sh = None

        def flat(*leaves):
            return jax.tree.leaves(fn(*jax.tree.unflatten(in_tree, leaves)))

        return jax.jit(flat, in_shardings=in_sh, out_shardings=lanes_sh)

    compiled, source = _compile_through_cache(file, make, leaves, "the solver program")
    _COMPILED[key] = _Program(compiled, in_tree, source, parents_shape)
    return _COMPILED[key], time.perf_counter() - t0


def _compile_through_cache(file: Path | None, make, leaves, what: str):
    """(compiled program, source) of the jitted function ``make()`` on ``leaves`` (a flat
    function of flat arguments), through the program cache entry ``file``: read back from it
    without tracing when it is there ('read back'), else traced, exported into it ('stored'), or
    only compiled when there is no cache ('compiled').  A damaged entry is rebuilt."""
    import jax

    from qdz.workflows.runtime import compiler_options

    xla_options = compiler_options(jax.default_backend())  # XLA passes chosen for the platform

    def compiled(fn):
        return fn.lower(*leaves).compile(xla_options)

    if file is not None and file.is_file():
        from jax import export

        try:
            exp = export.deserialize(bytearray(file.read_bytes()))
            return compiled(jax.jit(exp.call)), "read back"
        except Exception:  # noqa: BLE001  (a stale or damaged entry: rebuilt below)
            file.unlink(missing_ok=True)
    jitted = make()
    if file is None:
        return compiled(jitted), "compiled"
    from jax import export

    exp = export.export(jitted)(*leaves)
    file.parent.mkdir(parents=True, exist_ok=True)
    tmp = file.with_name(f".{file.name}.{os.getpid()}")
    try:
        tmp.write_bytes(exp.serialize())
        os.replace(tmp, file)
    except (ImportError, OSError) as exc:  # no flatbuffers, or an unwritable cache: just compile
        import warnings

        tmp.unlink(missing_ok=True)
        warnings.warn(f"qdz: {what} is not kept for the next process ({exc})", stacklevel=4)
        return compiled(jitted), "compiled"
    return compiled(jax.jit(exp.call)), "stored"


def block_values(nlp: GaitNLP, z, p) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """:meth:`GaitNLP.blocks` at (z, p) as numpy arrays, from a program compiled once per process
    and kept in the program cache like the solver's: with the cache warm, no tracing of the
    constraints (~5 s on the 2-core CPU; BENCHMARKS.md, session 13)."""
    import jax

    from qdz.gait.nlp import EQ_BLOCKS, INEQ_BLOCKS

    z = np.asarray(z, float)
    leaves, in_tree = jax.tree.flatten((z, p))
    key = (
        "blocks",
        id(nlp.robot),
        nlp.formulation.name,
        nlp.n_nodes,
        nlp.degree,
        in_tree,
        tuple((np.shape(x), str(np.asarray(x).dtype)) for x in leaves),
    )
    if key not in _COMPILED:
        file = _program_file(nlp, leaves, in_tree, "blocks", None)

        def make():
            def flat(*leaves):
                return jax.tree.leaves(nlp.blocks(*jax.tree.unflatten(in_tree, leaves)))

            return jax.jit(flat)

        _COMPILED[key] = _compile_through_cache(file, make, leaves, "the constraint-block program")[
            0
        ]
    out_tree = jax.tree.structure(({k: 0 for k in EQ_BLOCKS}, {k: 0 for k in INEQ_BLOCKS}))
    return jax.tree.unflatten(
        out_tree, [np.asarray(x) for x in jax.device_get(_COMPILED[key](*leaves))]
    )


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
    from qdz.gait.nlp import STANCE, SWING, Variables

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
) -> Solution:
    """Solve the gait NLP of ``spec`` from qdz's initial guess (or ``z0``) and compose the gait.

    ``options`` defaults to ``spec.options()`` (the spec's ``solver:`` section over the defaults);
    IPOPT gets the same tolerances (``tol`` = tol_stationarity, ``constr_viol_tol`` =
    tol_violation) and the same exact derivatives."""
    import jax
    import jax.numpy as jnp

    from qdz.gait.guess import initial_guess

    if solver not in SOLVERS:
        raise InputError(None, "solver", solver, f"must be one of {', '.join(SOLVERS)}")
    t_start = time.perf_counter()
    robot = robot or robot_for(spec)
    nlp = nlp_for(spec, robot)
    p = spec.params()
    options = options or spec.options()
    if z0 is None:
        z0 = nlp.layout.ravel(initial_guess(nlp, p, spec.standing_height))
    z0 = jnp.asarray(z0, float)
    if solver == "qdz":
        program, compile_s = _qdz_program(nlp, z0, p, options)
        with blas_threads():
            t0 = time.perf_counter()
            res = jax.block_until_ready(program(z0, p, options))
            solve_s = time.perf_counter() - t0
        z = np.asarray(res.z)
        stats = dict(
            status=status_name(res.status),
            converged=bool(res.converged),
            iterations=int(res.iterations),
            max_violation=float(res.max_violation),
            objective=float(res.objective),
            stationarity=float(res.stationarity),
        )
        source = program.source
        values = (np.asarray(res.eq_values), np.asarray(res.ineq_values))
    else:
        from qdz.solver.ipopt import solve_ipopt

        lo, hi = nlp.bounds(p)
        out = solve_ipopt(
            None,
            z0,
            residual=nlp.residual,
            eq=nlp.eq,
            ineq=nlp.ineq,
            lower=lo,
            upper=hi,
            params=p,
            options=options,
            max_iter=options.max_iter,
            jac=nlp.jacobians(),
        )
        z = np.asarray(out["z"])
        compile_s, solve_s = out["compile_time"], out["wall_time"]
        source = "ipopt callbacks"
        values = None
        stats = dict(
            status=out["status"],
            converged=bool(out["converged"]),
            iterations=int(out["iterations"]),
            max_violation=float(out["max_violation"]),
            objective=float(out["objective"]),
            stationarity=float("nan"),
        )
    timings = {
        "compile_s": compile_s,
        "solve_s": solve_s,
        "total_s": time.perf_counter() - t_start,
        "program": source,
    }
    return solution_of(spec, robot, nlp, z, solver, stats, options, timings, values)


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
) -> Solution:
    """The :class:`Solution` of ``spec`` at the solver's point ``z``: the composed gait, its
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
    return Solution(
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
    """The contents of gait.json (DESIGN.md section 6).  ``rows``: the NLP's (equality, inequality)
    row counts."""
    c_shape, g_shape = rows
    cfg = robot.config
    return {
        "qdz_version": __version__,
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
    and the BLAS thread count of the solves (:func:`qdz.workflows.runtime.blas_thread_count`; None: the
    library's default), on which the CPU kernels' rounding, and so the iterations, depend."""
    import jax

    from qdz.workflows.runtime import blas_thread_count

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
    solution: Solution,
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
    from qdz.gait.files import JSON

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
