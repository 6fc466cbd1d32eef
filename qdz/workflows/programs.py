"""Compiled and exported solver programs.

Compiled solvers are cached per process, keyed by the static choices (robot, formulation, nodes,
Bezier degree, iteration caps, batch shape, lane mode, mesh), so a second spec with the same
choices does not recompile.  Without a mesh a program is also exported (:mod:`jax.export`) into
the program cache (``runtime.PROGRAM_DIR``, next to JAX's compilation cache), so that a second
process reads it back and compiles it without tracing or lowering qdz's Python
(:func:`_compile_through_cache`).  How a batch is laid out on lanes and devices is
:mod:`qdz.workflows.batching`'s.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib.metadata
import json
import os
import time
import warnings
from pathlib import Path
from typing import Any

import jax
import jaxlib
import numpy as np
from jax import export

from qdz.gait.nlp import EQ_BLOCKS, INEQ_BLOCKS, GaitNLP
from qdz.solver import Options, Result, WarmStart, problem
from qdz.workflows import runtime
from qdz.workflows.batching import batched_solve, lane_mode, pool_lane_count, sharded


def _qdz_version() -> str:
    """The installed distribution's version ('unknown' when qdz runs from a source tree that is
    not installed)."""
    try:
        return importlib.metadata.version("qdz")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


#: qdz's version, as gait.json and the program cache's keys record it.
QDZ_VERSION = _qdz_version()

_COMPILED: dict[Any, Any] = {}


def gait_problem(nlp: GaitNLP, z0, p):
    """The solver's problem (:func:`qdz.solver.problem`) for this NLP at ``p``, started at ``z0``:
    bounds, node-wise Jacobians and the typical scale from the NLP."""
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


def _qdz_program(nlp: GaitNLP, z0, p, options: Options, warm: WarmStart | None = None):
    """The compiled solve for this NLP and these static options (taking a warm start as its
    fourth argument when ``warm`` is given: only its shapes are read), and the compile time it
    took."""
    return _program(nlp, z0, p, options, batched=False, warm=warm)


def batch_program(
    nlp: GaitNLP,
    z0,
    params,
    options: Options,
    mesh=None,
    lanes: str = "auto",
    pool_lanes: int | None = None,
    parent_slots: int = 1,
    warm: WarmStart | None = None,
    warm_max_iter: int | None = None,
):
    """The compiled solve of a batch of problems of this NLP, (z0 (B, size), params with a leading
    batch axis B) -> a Result with a leading axis B, and the compile time it took.  ``lanes``:
    see :func:`qdz.workflows.batching.lane_mode` (the lanes vmapped, mapped one by one, or a
    pool).

    With ``mesh`` (a one-axis :class:`jax.sharding.Mesh`, axis name ``'batch'``), the batch axis
    of the inputs and of the result is sharded over the mesh's devices (``shard_map``: each device
    solves its own B / devices lanes; B must be a multiple of the device count) and the options
    are replicated; call it with inputs placed by :func:`qdz.workflows.batching.batch_shardings`.
    Cached per process by the NLP's static choices, the static options, the batch shape, the mesh
    and the lane mode.  ``pool_lanes``: with ``lanes='pool'``, the vmapped lanes in all (split
    over the mesh's devices; default a quarter of the batch); ``parent_slots``: the width of a
    pool program's ``parents`` argument (continuation, :func:`qdz.solver.solve_pool`; with a
    mesh, each device's parents index its own lanes).  ``warm``: a batch of
    :class:`qdz.solver.WarmStart` (only its shapes are read): the program then takes each
    problem's warm start as its last argument (after a pool's parents).  ``warm_max_iter``: with
    ``lanes='pool'`` and ``warm``, the iteration cap of the warm-started lanes
    (:func:`qdz.solver.solve_pool`; static, part of the cache key); any other lane mode refuses
    it (ValueError)."""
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
        warm=warm,
        warm_max_iter=warm_max_iter,
    )


class _Program:
    """A compiled solver program taking and returning pytrees (z0, params, options) -> Result.

    Built from a flat function of the leaves, so that it can be exported (:mod:`jax.export`) and
    read back in another process without tracing: see :func:`_program`."""

    def __init__(
        self, compiled, in_tree, source: str, parents_shape: tuple | None = None, warm=False
    ):
        #: 'read back' (from the program cache), 'stored' (compiled and kept there) or 'compiled'.
        self.compiled, self.in_tree, self.source = compiled, in_tree, source
        #: (B, slots) of a pool program's parents argument (:func:`qdz.solver.solve_pool`), or None.
        self.parents_shape = parents_shape
        #: Whether the program takes a warm start per problem (:class:`qdz.solver.WarmStart`).
        self.warm = warm
        self.out_tree = jax.tree.structure(
            Result(**{f.name: 0 for f in dataclasses.fields(Result)})
        )

    def __call__(self, z0, p, options, parents=None, warm=None):
        """The solve from z0 at p; a pool program also takes its problems' ``parents`` ((B, slots)
        ints, -1 padded; default none: every problem starts from its own z0), a warm program
        its problems' warm starts (the program's arguments in that order, as
        :func:`qdz.workflows.batching.batched_solve` takes them)."""
        args = (z0, p, options)
        if self.parents_shape is not None:
            args += (np.full(self.parents_shape, -1, np.int32) if parents is None else parents,)
        elif parents is not None:
            raise ValueError("only a pool program (lanes='pool') takes parents")
        if self.warm:
            if warm is None:
                raise ValueError("this program takes a warm start per problem")
            args += (warm,)
        elif warm is not None:
            raise ValueError("this program was compiled without warm starts")
        leaves, tree = jax.tree.flatten(args)
        if tree != self.in_tree:
            raise ValueError("arguments do not match the compiled program's structure")
        return jax.tree.unflatten(self.out_tree, self.compiled(*leaves))


_SOURCE_HASH: str | None = None


def _source_hash() -> str:
    """sha256 of qdz's own source files: an exported program is valid only for the code that made
    it."""
    global _SOURCE_HASH
    if _SOURCE_HASH is None:
        h = hashlib.sha256()
        for f in sorted(Path(__file__).resolve().parents[1].rglob("*.py")):
            h.update(f.name.encode() + b"\0" + f.read_bytes())
        _SOURCE_HASH = h.hexdigest()
    return _SOURCE_HASH


def _program_file(
    nlp: GaitNLP, leaves, in_tree, batched, mode, pool_lanes=None, warm_max_iter=None
) -> Path | None:
    """Where the exported program of this NLP and these arguments is kept, or None (no cache)."""
    if runtime.PROGRAM_DIR is None:
        return None
    cfg = nlp.robot.config
    ident = json.dumps(
        {
            "qdz": QDZ_VERSION,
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
            "warm_max_iter": warm_max_iter,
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
    warm: WarmStart | None = None,
    warm_max_iter: int | None = None,
):
    """The compiled solve (single or batched) and the seconds it took to get it.

    Without a mesh, the program is a function of the arguments' leaves, exported with
    :mod:`jax.export` into the program cache (``runtime.PROGRAM_DIR``, next to JAX's compilation
    cache) keyed by everything it depends on (qdz's source, jax, the back end, the robot, the NLP's
    static choices, the argument shapes and the static options).  A later process reads it back
    and compiles it without tracing or lowering qdz's Python: with JAX's compilation cache warm, 5 s
    instead of 30 s or more."""
    platform = mesh.devices.flat[0].platform if mesh is not None else None
    mode = lane_mode(lanes, platform) if batched else None
    n_dev = 1 if mesh is None else mesh.devices.size
    pool_lanes = pool_lane_count(pool_lanes, z0.shape[0], n_dev) if mode == "pool" else None
    parents_shape = (z0.shape[0], int(parent_slots)) if mode == "pool" else None
    if warm_max_iter is not None and mode != "pool":
        raise ValueError(f"warm_max_iter applies only to pool lanes, not {mode or 'one problem'!r}")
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
        None if warm is None else jax.tree.map(np.shape, warm),
        warm_max_iter,
        None if mesh is None else tuple(d.id for d in mesh.devices.flat),
    )
    if key in _COMPILED:
        return _COMPILED[key], 0.0
    t0 = time.perf_counter()
    args = (z0, p, options) + ((np.full(parents_shape, -1, np.int32),) if parents_shape else ())
    args += () if warm is None else (warm,)
    leaves, in_tree = jax.tree.flatten(args)
    file = (
        _program_file(nlp, leaves, in_tree, batched, mode, pool_lanes, warm_max_iter)
        if mesh is None
        else None
    )

    def make():
        build = functools.partial(gait_problem, nlp)
        fn = batched_solve(build, batched, mode, pool_lanes, n_dev, warm is not None, warm_max_iter)
        in_sh = out_sh = None
        if mesh is not None:
            fn, in_sh, out_sh = sharded(fn, mesh, args)

        def flat(*leaves):
            return jax.tree.leaves(fn(*jax.tree.unflatten(in_tree, leaves)))

        return jax.jit(flat, in_shardings=in_sh, out_shardings=out_sh)

    compiled, source = _compile_through_cache(file, make, leaves, "the solver program")
    _COMPILED[key] = _Program(compiled, in_tree, source, parents_shape, warm is not None)
    return _COMPILED[key], time.perf_counter() - t0


def _compile_through_cache(file: Path | None, make, leaves, what: str):
    """(compiled program, source) of the jitted function ``make()`` on ``leaves`` (a flat
    function of flat arguments), through the program cache entry ``file``: read back from it
    without tracing when it is there ('read back'), else traced, exported into it ('stored'), or
    only compiled when there is no cache ('compiled').  A damaged entry is rebuilt."""
    xla_options = runtime.compiler_options(jax.default_backend())  # XLA passes for the platform

    def compiled(fn):
        return fn.lower(*leaves).compile(xla_options)

    if file is not None and file.is_file():
        try:
            exp = export.deserialize(bytearray(file.read_bytes()))
            return compiled(jax.jit(exp.call)), "read back"
        except Exception:  # noqa: BLE001  (a stale or damaged entry: rebuilt below)
            file.unlink(missing_ok=True)
    jitted = make()
    if file is None:
        return compiled(jitted), "compiled"
    exp = export.export(jitted)(*leaves)
    file.parent.mkdir(parents=True, exist_ok=True)
    tmp = file.with_name(f".{file.name}.{os.getpid()}")
    try:
        tmp.write_bytes(exp.serialize())
        os.replace(tmp, file)
    except (ImportError, OSError) as exc:  # no flatbuffers, or an unwritable cache: just compile
        tmp.unlink(missing_ok=True)
        warnings.warn(f"qdz: {what} is not kept for the next process ({exc})", stacklevel=4)
        return compiled(jitted), "compiled"
    return compiled(jax.jit(exp.call)), "stored"


def block_values(nlp: GaitNLP, z, p) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """:meth:`GaitNLP.blocks` at (z, p) as numpy arrays, from a program compiled once per process
    and kept in the program cache like the solver's: with the cache warm, no tracing of the
    constraints (which takes ~5 s on the 2-core CPU)."""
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

        what = "the constraint-block program"
        _COMPILED[key] = _compile_through_cache(file, make, leaves, what)[0]
    out_tree = jax.tree.structure(({k: 0 for k in EQ_BLOCKS}, {k: 0 for k in INEQ_BLOCKS}))
    return jax.tree.unflatten(
        out_tree, [np.asarray(x) for x in jax.device_get(_COMPILED[key](*leaves))]
    )
