"""Tangent starts of a sweep (``warm_start: tangent``): a lattice of seed points solved from qdz's
guess, every other point started from the first-order prediction of its seed's solution.

The grid is cut into blocks of ``seed_stride`` points along each axis; a block's seed is its middle
point (:func:`seed_of`), so every point is at most ``seed_stride // 2`` grid steps from its seed
along each axis.  A point's start is the seed's z moved along the tangent dz*/dp of the seed's
solution to the point's parameters (:func:`qdz.solver.implicit.kkt_system` and
:func:`~qdz.solver.implicit.tangent`: the minimum-norm tangent along a family of equally good
gaits), with the seed's multipliers (the least-squares multipliers of its KKT analysis) and its
final penalty, at least :data:`PENALTY_FLOOR` (:class:`qdz.solver.WarmStart`), so that the
augmented Lagrangian resumes near where the seed's ended instead of from the penalty schedule's
start.  A seed's KKT analysis (one SVD and one eigendecomposition of the active system) serves
every point of its block; a tangent along another parameter change costs a linearization and a
few matrix products.

A point's start depends on its seed's solution and its own spec alone: not on the batches, the
lanes or the other points of the block, so that a library's results depend on ``seed_stride``, not
on the batch size or the shard count (a shard holds whole blocks).  Why: see
docs/decisions.md#tangent-sweep.
"""

from __future__ import annotations

import collections
import time
from pathlib import Path
from typing import Any

import numpy as np

#: Grid steps between tangent seeds unless the config says otherwise: every point then lies
#: within 2 steps of its seed along each axis, where the tangent start of the 32 x 32 frequency x
#: clearance map needs 6 to 47 iterations against 77 to 132 from the seed's z alone
#: (docs/decisions.md#tangent-sweep).
DEFAULT_TANGENT_STRIDE = 4
#: The least penalty a tangent start resumes with (the seed's own where it is larger).  A seed
#: that converged at a low penalty hands its block a weak hold on the constraints: on the 32 x 32
#: map the blocks of the 10 seeds that ended at 1e3 took median 121-229 iterations, 4 of them;
#: from the same predictions with 1e5, 5-6 (docs/decisions.md#tangent-penalty-floor).
PENALTY_FLOOR = 1e5
#: The LM iterations after which a tangent start's inner solves end (a cold start's: the
#: solver's ``max_inner``, 100; :attr:`qdz.solver.WarmStart.max_inner`).  A tangent start lies
#: so near its solution that an inner solve still short of its tolerance after a few dozen steps
#: is crawling on the penalty's ill-conditioning (a violation just above tolerance while the flat
#: cost falls), and the outer update's multipliers end it: on the 32 x 32 map's 960 points, 25
#: turns the 16 that ran to exactly 101 iterations into 26-27 and takes the 960 from 11,661 to
#: 10,230 iterations (p95 36 -> 27, max 121 -> 97), none failing.  Learned starts, further from
#: their solutions, keep ``max_inner``: capped at 25 they took 4,031 iterations on 49 held-out
#: points against 2,506 (median 52 against 36; docs/decisions.md#warm-max-inner).
TANGENT_MAX_INNER = 25
#: Seeds whose KKT analysis is kept in memory (a few MB each at the gait NLP's size): the points
#: of a run are ordered by seed, so one is enough; two let a batch straddle blocks.
KEPT_ANALYSES = 2


def _middles(n: int, stride: int) -> np.ndarray:
    """(n,) the middle index of each point's block of ``stride`` along an axis of n points."""
    start = (np.arange(n) // stride) * stride
    return (start + np.minimum(start + stride, n) - 1) // 2


def seed_of(shape: tuple[int, ...], stride: int) -> np.ndarray:
    """(N,) the row-major index of each grid point's seed, the middle of its block (a seed is its
    own seed)."""
    grids = np.meshgrid(*[_middles(int(n), stride) for n in shape], indexing="ij")
    return np.ravel_multi_index(tuple(g.ravel() for g in grids), tuple(int(n) for n in shape))


def block_of(shape: tuple[int, ...], stride: int) -> np.ndarray:
    """(N,) each grid point's block, numbered in row-major order over the blocks."""
    idx = np.meshgrid(*[np.arange(int(n)) // stride for n in shape], indexing="ij")
    blocks = tuple(-(-int(n) // stride) for n in shape)
    return np.ravel_multi_index(tuple(i.ravel() for i in idx), blocks)


#: The jitted analysis and tangent of each NLP seen in this process (by id, with the NLP kept
#: alive so that its id stays its own): a second sweep, or a test beside a sweep, of the same NLP
#: traces and compiles them once.
_PROGRAMS: dict[int, tuple] = {}


def _programs(nlp: Any) -> tuple[Any, Any]:
    """(analyse (z, p) -> KKT system, tangent (z, p, system, dp) -> (dz, inconsistency)) of this
    NLP, jitted.  (JAX is imported here, not with the module: a sweep's config is read without
    it.)"""
    if id(nlp) not in _PROGRAMS:
        import jax

        from qdz.solver.implicit import PREDICTION_CURVATURE, kkt_system, tangent
        from qdz.workflows.programs import gait_problem

        def build_at(z):
            return lambda q: gait_problem(nlp, z, q)

        analyse = jax.jit(
            lambda z, p: kkt_system(build_at(z), p, z, curvature=PREDICTION_CURVATURE)
        )
        along = jax.jit(
            lambda z, p, system, dp: tangent(build_at(z), p, z, system, dp, nan_on_flag=False)
        )
        _PROGRAMS[id(nlp)] = (nlp, analyse, along)
    return _PROGRAMS[id(nlp)][1:]


class TangentStarts:
    """The tangent starts of one NLP's points: ``start(...)`` -> (z0, :class:`WarmStart`), with
    the analyses of the last :data:`KEPT_ANALYSES` seeds kept."""

    def __init__(self, nlp: Any):
        self._analyse, self._tangent = _programs(nlp)
        self._kept: collections.OrderedDict = collections.OrderedDict()
        #: Seeds analysed, points predicted, and the seconds both took (compilation included).
        self.analyses, self.predictions, self.seconds = 0, 0, 0.0

    def compile(self, z, p) -> float:
        """Compile the analysis and the tangent for this NLP's shapes by running both once at
        (z, p) (any point of the layout: qdz's guess will do); returns the seconds taken.  A
        sweep runs it on a thread of its own while its seeds solve: on the 2-core EPYC the two
        programs take ~34 s to compile from empty caches, which the first batch after the seeds
        would otherwise wait for with the device idle.  The counts are left alone."""
        import jax
        import jax.numpy as jnp

        t0 = time.perf_counter()
        z = jnp.asarray(z)
        system = self._analyse(z, p)
        zero = jax.tree.map(jnp.zeros_like, p)
        jax.block_until_ready(self._tangent(z, p, system, zero))
        return time.perf_counter() - t0

    def _system(self, key, z, p):
        if key not in self._kept:
            self._kept[key] = self._analyse(z, p)
            self.analyses += 1
            while len(self._kept) > KEPT_ANALYSES:
                self._kept.popitem(last=False)
        return self._kept[key]

    def start(self, key, z_seed, p_seed, penalty: float, p) -> tuple[np.ndarray, Any]:
        """The start of the point at parameters ``p`` from the seed ``key`` (any hashable; its
        analysis is kept) solved at ``p_seed`` with solution ``z_seed`` and final ``penalty``.
        A prediction that is not finite falls back to the seed's z (with its multipliers)."""
        import jax
        import jax.numpy as jnp

        from qdz.solver import WarmStart
        from qdz.solver.types import WARM_OMEGA

        t0 = time.perf_counter()
        z_seed = jnp.asarray(z_seed)
        system = self._system(key, z_seed, p_seed)
        # Parameters at +-inf (an absent limit) do not move: their difference is 0, not NaN.
        dp = jax.tree.map(lambda a, b: jnp.where(jnp.isfinite(b - a), b - a, 0.0), p_seed, p)
        dz, _ = self._tangent(z_seed, p_seed, system, dp)
        z0 = np.asarray(z_seed + dz)
        if not np.all(np.isfinite(z0)):
            z0 = np.asarray(z_seed)
        info = system.info
        warm = WarmStart(
            lam=np.asarray(info.lam),
            nu=np.asarray(info.nu),
            mu=np.asarray(max(float(penalty), PENALTY_FLOOR), float),
            omega=np.asarray(WARM_OMEGA, float),
            max_inner=np.asarray(TANGENT_MAX_INNER, np.int32),
        )
        self.predictions += 1
        self.seconds += time.perf_counter() - t0
        return z0, warm


def start_from_gait(gait_dir, spec, nlp) -> tuple[np.ndarray, Any]:
    """(z0, :class:`qdz.solver.WarmStart`) of ``qdz solve SPEC --init-from GAIT_DIR --predict``:
    ``spec``'s tangent start from the solved gait in ``gait_dir``, as a tangent sweep starts a
    point from its seed (:meth:`TangentStarts.start`): the gait's z moved along its tangent to
    the spec's parameters, with the least-squares multipliers of its KKT analysis and its final
    penalty (its library's manifest's, at least :data:`PENALTY_FLOOR`; the floor for a gait
    outside a library).  The gait must carry its solver variables (``z.npy``, as a library's
    gaits do) and have been solved for the same robot and NLP (formulation, nodes, Bezier
    degree): anything else is one :class:`InputError` naming ``--init-from``."""
    from qdz.errors import InputError
    from qdz.gait.files import load_gait
    from qdz.workflows.library import Z_FILE
    from qdz.workflows.pipeline import robot_for
    from qdz.workflows.sensitivity import spec_of_gait

    gait_dir = Path(gait_dir)
    gait = load_gait(gait_dir)
    if not (gait_dir / Z_FILE).is_file():
        raise InputError(
            None,
            "--init-from",
            str(gait_dir),
            f"--predict needs the gait's solver variables ({Z_FILE}, as a qdz sweep library's"
            " gaits carry)",
        )
    source = spec_of_gait(gait, gait_dir)
    static = ("formulation", "nodes", "bezier_degree")
    asset = gait.metadata["robot"]["asset_sha256"]
    if asset != robot_for(spec).asset_hash or any(
        getattr(source, k) != getattr(spec, k) for k in static
    ):
        raise InputError(
            None,
            "--init-from",
            str(gait_dir),
            "--predict needs a gait of the spec's robot, formulation, nodes and Bezier degree",
        )
    problem = f"must hold the NLP's {nlp.layout.size} variables, finite"
    try:
        z = np.load(gait_dir / Z_FILE, allow_pickle=False)
    except (OSError, ValueError) as exc:  # not an .npy, or an object array (a pickle)
        raise InputError(gait_dir / Z_FILE, None, None, f"{problem} ({exc})") from None
    if z.shape != (nlp.layout.size,) or not np.all(np.isfinite(z)):
        raise InputError(gait_dir / Z_FILE, None, None, problem)
    starts = TangentStarts(nlp)
    return starts.start(
        str(gait_dir), z, source.params(), _library_penalty(gait_dir), spec.params()
    )


def _library_penalty(gait_dir: Path) -> float:
    """The final penalty its library's manifest records for the gait in ``gait_dir`` (LIB/gaits/
    pNNNN), or 0 (then :data:`PENALTY_FLOOR`) for a gait outside a readable library."""
    from qdz.errors import InputError
    from qdz.workflows.library import read_manifest

    lib = gait_dir.parent.parent
    try:
        points = read_manifest(lib)["points"]
    except InputError:  # no library around this gait, or not one qdz wrote
        return 0.0
    rel = gait_dir.relative_to(lib).as_posix()
    for p in points if isinstance(points, list) else ():
        if isinstance(p, dict) and p.get("path") == rel and isinstance(p.get("penalty"), float):
            return p["penalty"]
    return 0.0
