"""Batching, lanes and sharding of the solver programs: how the lanes of a batch are solved
(:func:`lane_mode`), how many a pool runs (:func:`pool_lane_count`), and the batch's placement on
a mesh of devices (:func:`batch_shardings`, :func:`batched_solve`).  The programs themselves are
compiled and kept by :mod:`qdz.workflows.programs`."""

from __future__ import annotations

from collections.abc import Callable

import jax
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from qdz.errors import InputError
from qdz.solver import Options, solve_pool, solve_problem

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
    iterate path (a lane of the smoke sweep takes 382 iterations where its single solve takes
    316).  Mapped lanes are single solves, bit for bit.  GPUs need the batch: vmap there."""
    if mode == "auto":
        return "map" if (platform or jax.default_backend()) == "cpu" else "vmap"
    if mode not in LANE_MODES:
        raise InputError(None, "lanes", mode, f"must be one of auto, {', '.join(LANE_MODES)}")
    return mode


def pool_lane_count(requested: int | None, batch: int, n_dev: int, key: str = "pool_lanes") -> int:
    """The pool's vmapped lanes in all: ``requested``, or a quarter of ``batch`` (at least one per
    device); a positive multiple of the ``n_dev`` devices, else :class:`InputError` under
    ``key``."""
    lanes = int(requested or n_dev * max(1, batch // (4 * n_dev)))
    if lanes < 1 or lanes % n_dev:
        raise InputError(None, key, lanes, f"must be a positive multiple of the {n_dev} device(s)")
    return lanes


def batch_shardings(mesh):
    """(batch-axis sharding, replicated sharding) on a one-axis mesh named ``'batch'``."""
    return NamedSharding(mesh, P("batch")), NamedSharding(mesh, P())


def batched_solve(
    build: Callable,
    batched: bool,
    mode: str | None,
    pool_lanes: int | None = None,
    n_dev: int = 1,
    warm: bool = False,
    warm_max_iter: int | None = None,
) -> Callable:
    """The solve as a function of (z0, params, options[, parents][, warm]) -> Result: one problem
    (``batched`` false), or a batch with a leading axis solved by lane mode ``mode``
    (:data:`LANE_MODES`; a pool of ``pool_lanes // n_dev`` lanes per device, which takes the
    problems' ``parents``).  ``build``: ``(z0, params) -> problem`` (:func:`qdz.solver.problem`).
    ``warm``: the function takes a :class:`qdz.solver.WarmStart` per problem too, last (a NaN
    penalty: that problem starts cold; in a pool, see :func:`qdz.solver.solve_pool`).
    ``warm_max_iter``: a pool's iteration cap for its warm-started lanes
    (:func:`qdz.solver.solve_pool`); pool lanes only (a ValueError in any other mode: a vmapped
    batch runs until its slowest lane is done whatever one lane's cap, and a capped single solve
    is a smaller ``max_iter``)."""
    if warm_max_iter is not None and not (batched and mode == "pool"):
        raise ValueError(f"warm_max_iter applies only to pool lanes, not {mode or 'one problem'!r}")

    def one(z0, p, options: Options, w=None):
        return solve_problem(build(z0, p), z0, options, w)

    if not batched:
        return one
    if mode == "pool":

        def pool(z0, p, options, parents, w=None):
            return solve_pool(build, z0, p, options, pool_lanes // n_dev, parents, w, warm_max_iter)

        return pool
    if mode == "vmap":
        return jax.vmap(one, in_axes=(0, 0, None) + ((0,) if warm else ()))

    def mapped(z0, p, options, *w):  # w: the warm starts, if any
        return jax.lax.map(lambda a: one(a[0], a[1], options, *a[2:]), (z0, p, *w))

    return mapped


def sharded(fn: Callable, mesh, args):
    """(fn under ``shard_map`` over ``mesh``, the input shardings of ``args``' leaves, the output
    sharding): the batch axis of the inputs (z0, params and every argument after the options: a
    pool's parents, warm starts) and of the result split over the mesh's devices, the options
    (``args[2]``) replicated."""
    lanes_sh, replicated = batch_shardings(mesh)
    extra = args[3:]
    in_specs = (P("batch"), P("batch"), P()) + tuple(P("batch") for _ in extra)
    fn = jax.shard_map(fn, mesh=mesh, in_specs=in_specs, out_specs=P("batch"), check_vma=False)
    z0, p, options = args[:3]
    in_sh = tuple(
        jax.tree.leaves(
            (
                jax.tree.map(lambda _: lanes_sh, z0),
                jax.tree.map(lambda _: lanes_sh, p),
                jax.tree.map(lambda _: replicated, options),
            )
            + tuple(jax.tree.map(lambda _: lanes_sh, a) for a in extra)
        )
    )
    return fn, in_sh, lanes_sh
