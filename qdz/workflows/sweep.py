"""Gait sweeps: grids of gait specs solved in compiled, sharded batches into a resumable library.

A sweep config (``configs/sweeps/*.yaml``) is a base gait spec and grid axes::

    name: smoke                        # optional, defaults to the file's stem
    description: "2 x 2 around gait 4" # optional
    base: ../paper/gait4.yaml          # gait spec, relative to this file
    grid:                              # one or more axes; the grid is their Cartesian product
      frequency: [2.5, 2.7]            # a list of values ...
      clearance: {start: 0.12, stop: 0.14, num: 2}   # ... or evenly spaced, ends included
    batch_size: 4                      # lanes per batch (one compiled call); optional, see below
    warm_start: none                   # 'none' (default), 'neighbour', 'continuation', 'learned'
                                       # or 'tangent'
    seed_stride: 8                     # grid steps between seeds: 'continuation' (default 8),
                                       # 'tangent' (default 4)
    warm_max_iter: 200                 # 'tangent', pool lanes: a warm start's iteration cap
    model: ../models/fc                # 'learned': a model directory (qdz learn), from this file
    solver: {retry: next-step}         # optional: qdz.solver.Options over the base spec's own

Axes (:data:`AXES`): ``frequency`` (gait-cycle frequency, Hz: the step duration T = 1 / (2 f) is
fixed), ``clearance`` (swing-toe height at mid-step, m, fixed), ``speed`` (m/s), ``torque_limit``
(N m), ``friction`` and ``stance_width`` (m, :mod:`qdz.gait.spec`).  Each value must lie in its
physical range (:func:`axis_range`), which is checked before any compute; so are empty axes,
repeated values and unknown names.

**Batches.**  Every batch is one call of one compiled program
(:func:`qdz.workflows.pipeline.batch_program`): its batch axis sharded with :mod:`jax.sharding`
(``shard_map``) over all visible devices (the GPUs, or ``--xla_force_host_platform_device_count``
host devices on the CPU), and on each device the solve of :mod:`qdz.solver` vmapped over the
device's lanes (GPUs: the lanes run in lockstep until the slowest is done; a finished lane is
frozen) or, on the CPU, mapped over them one by one (``lax.map``: each lane stops at its own
iteration count and is bit for bit its single solve; :func:`qdz.workflows.pipeline.lane_mode` says
why).  The batch size is rounded up to a multiple of the device count, and the last, short batch
is padded with copies of its last point (discarded; a pool never starts them), so one program
serves all batches.

**Batch size.**  ``--batch-size`` if given, else the config's ``batch_size``, else
:func:`default_batch_size`: 2 lanes per device on the CPU (a CPU maps its lanes one by one, so
small batches cost nothing and the progress bar and the manifest advance every 2 gaits), 256 per
device on a GPU (the 32 x 32 map in 4 commits), never more than the grid.  Progress and commits
advance by batches: a point is finished when its batch is committed.

**Warm starts** (``warm_start: neighbour``): a point starts from the solution of the nearest
converged point already in the library (distance in grid steps), else from qdz's initial guess
(:func:`qdz.gait.guess.initial_guess`).  Batches then go in grid order, so each batch's neighbours
are mostly in the batch before.  This changes which solution a point converges to (the gait NLP's
cost is flat, so its optima are not isolated) and makes the result depend on the order of the
batches; with ``none`` every point is solved exactly as ``qdz solve`` would solve its spec.

**Continuation** (``warm_start: continuation``, pool lanes only): every ``seed_stride``-th point
of each axis (the middle of each block of that many) is a *seed*, solved from qdz's guess; every
other point starts from the solution of a grid neighbour one step nearer the seeds (8-connected
steps: a diagonal neighbour counts), inside the same compiled pool as its parents
(:func:`qdz.solver.solve_pool`, :func:`continuation_parents`): a point waits until its parents
are done and starts from the first of them (axis neighbours before diagonal ones) that converged,
else from the guess.  Points go in order of their distance from the seeds, so a parent is in the
same batch or an earlier one (then read from the library).  What it buys: at the spacing of the
32 x 32 grid a point started from a solved neighbour needs 30 to 90 iterations against 65 to 350
from the guess (measured on that grid): half the work, which is what the CPU pays for.  A GPU
pays for the pool's critical path instead (one H200: 307.6 s against 90.2 s from the guess, a few
warm starts of 580-990 iterations chaining ~1,480 pool iterations).  The start of each point, and so
its result, depends on the seeds and on which parents share its batch, but not on the pool's lane
count or on timing; with several devices a parent counts only when it is in the same device's
part of the batch.  With warm starts the batch size and the shard count are part of the
library's identity (they decide the results).

**Tangent starts** (``warm_start: tangent``, any lanes): the grid is cut into blocks of
``seed_stride`` points along each axis (default 4); each block's middle point is a *seed*,
solved from qdz's guess in the first batches, and every other point starts from its seed's
solution moved along the seed's tangent dz*/dp to the point's parameters, with the seed's
multipliers and final penalty (:mod:`qdz.workflows.tangent_starts`).  A point's start depends on
its seed alone, so the library's results depend on ``seed_stride``, not on the batch size or the
shard count (a shard holds whole blocks); batches are prepared and solved side by side except
where the seeds end.  With pool lanes (``--lanes pool``) each point's lane starts from its own
start and warm start (:func:`qdz.solver.solve_pool`), so a batch costs about its points' summed
iterations / the lanes, not the lanes x its slowest point's.  What it buys: see
docs/decisions.md#tangent-sweep.  ``warm_max_iter: N`` (pool lanes only; other lane modes are
refused) caps each warm-started point at N iterations: a warm start still running at N ends
MAX_ITERATIONS there (:func:`qdz.solver.solve_pool`) instead of holding the whole pool until
its own ``max_iter``; the seeds, and points whose seed failed (cold starts), keep ``max_iter``.
The cap changes results, so it is part of the library's identity.

**Learned starts** (``warm_start: learned``, with ``model:``): every point starts from the
prediction of a learned model (``qdz learn``, :mod:`qdz.learn`), one network call a batch
(:func:`qdz.learn.learned_starts`).  A point's start depends on its spec and the model alone, not
on the other points, so the library is solved as with ``none`` (shards interleave, batches are
prepared and solved side by side) and the model's weights (their sha256) join the identity in
place of the batch size.  The model is loaded and checked against the base spec's robot (asset
sha256) and NLP when the config is read: a missing, damaged or mismatched model is refused then.

**The library** (:mod:`qdz.workflows.library`): ``LIB/manifest.json`` lists every grid point
with its status, gait directory ``LIB/gaits/pNNNN/`` and solver statistics (iterations, worst
constraint block).  Each finished batch is committed by rewriting the manifest atomically: a
point is finished exactly when the manifest says so.  A rerun of the same command resumes:
finished points are neither recomputed nor rewritten; a gait directory left by a killed batch
(written, not yet in the manifest) is replaced.  A changed config against an existing library is
refused, naming the keys that changed.  One writer at a time: a second ``qdz sweep`` (or
``qdz replay-library``, ``qdz library merge``) on a library being written is refused, naming the
holder's pid and host; a killed writer's stale lock is taken over and reported.

**Beyond one machine.**  ``--shard I/N`` (``shard=(I, N)``) solves shard I of N
(:func:`shard_points`: every N-th point, or with warm starts a contiguous part of the grid) into
a library of its own, e.g. one job of a scheduler's job array each (``scripts/slurm_sweep.sh``);
``qdz library merge SHARD... --out LIB`` (:func:`qdz.workflows.library.merge_libraries`) merges
them, refusing libraries of another config and points solved twice with different results.
A sweep itself runs in one process over that host's devices: one started under
``jax.distributed`` (several processes) is refused, since every process would write the library.
"""

from __future__ import annotations

import dataclasses
import functools
import io
import itertools
import json
import math
import os
import sys
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from qdz.config import check_keys, expect, load_yaml
from qdz.errors import InputError
from qdz.gait.spec import STEPS_PER_CYCLE, GaitSpec, load_spec, solver_options
from qdz.workflows.library import (
    FORMAT,
    FORMAT_VERSION,
    GAITS,
    LOCK,
    MANIFEST,
    MULTIPLIERS_FILE,
    PENDING,
    Z_FILE,
    _digest,
    _now,
    check_identity,
    clean_leftovers,
    is_empty_dir,
    lock_library,
    merge_libraries,
    point_dir,
    read_lock,
    read_manifest,
    stale_lock_text,
    write_json_atomic,
)
from qdz.workflows.tangent_starts import DEFAULT_TANGENT_STRIDE, block_of, seed_of

__all__ = [
    "AXES",
    "GAITS",
    "LOCK",
    "MANIFEST",
    "PENDING",
    "Z_FILE",
    "SweepConfig",
    "SweepReport",
    "continuation_parents",
    "default_batch_size",
    "heatmaps",
    "load_sweep",
    "lock_library",
    "merge_libraries",
    "open_library",
    "parse_shard",
    "read_manifest",
    "replay_library",
    "run_sweep",
    "shard_points",
    "summary",
    "summary_text",
    "write_json_atomic",
]
WARM_STARTS = ("none", "neighbour", "continuation", "learned", "tangent")
#: Warm starts whose every point starts independently of the others (qdz's guess, a learned
#: model's prediction): their results do not depend on the batches or the shards.
INDEPENDENT_STARTS = ("none", "learned")
#: Warm starts whose results depend on the batches and the shards (which neighbours are solved
#: first); a tangent start depends on its block's seed alone.
BATCH_DEPENDENT_STARTS = ("neighbour", "continuation")
#: Warm starts with seeds (``seed_stride``).
SEEDED_STARTS = ("continuation", "tangent")
#: Solver options that change what a solve costs, not its algorithm (:class:`qdz.solver.Options`;
#: the same iterates bit for bit on the CPU, on a GPU the two programs round differently): left
#: out of a library's identity, so a library may be resumed with another value.
SAME_RESULTS = ("retry",)
#: Grid steps between continuation seeds (``seed_stride``) unless the config says otherwise.
DEFAULT_SEED_STRIDE = 8
#: Grid axes and the spec fields each one sets.
AXES = {
    "frequency": ("period_min", "period_max"),
    "clearance": ("clearance_min", "clearance_max"),
    "speed": ("speed",),
    "torque_limit": ("torque_limit",),
    "friction": ("friction",),
    "stance_width": ("stance_width",),
}
#: Largest gait-cycle frequency (Hz): T = 1 / (2 f) = 50 ms at 10 Hz, a few times the fastest
#: stepping of any legged robot (the paper's gaits are 2.2 to 2.83 Hz).
FREQUENCY_MAX = 10.0
#: Largest friction coefficient: 2 already exceeds rubber on dry concrete (about 1).
FRICTION_MAX = 2.0
GRAVITY = 9.81


def axis_range(
    axis: str, reach: float, lateral: float = math.inf
) -> tuple[float, float, bool, bool]:
    """(low, high, low included, high included): the physical range of a grid axis for a robot
    whose leg reaches ``reach`` m from hip-pitch joint to toe and whose toes stand at most
    ``lateral`` m from the centreline (:func:`qdz.gait.nlp.lateral_reach`).

    * frequency: (0, FREQUENCY_MAX] Hz.
    * clearance: [0, reach) m: a swing toe cannot rise to its own hip.
    * speed: |v| < sqrt(g reach), the Froude-number-1 limit of walking (above it gravity cannot
      hold an inverted-pendulum stance leg on the ground).
    * torque_limit: (0, inf) N m.  friction: (0, FRICTION_MAX].
    * stance_width: [0, lateral) m: no toe stands further out than its leg reaches.
    """
    if axis == "frequency":
        return 0.0, FREQUENCY_MAX, False, True
    if axis == "clearance":
        return 0.0, reach, True, False
    if axis == "speed":
        v = math.sqrt(GRAVITY * reach)
        return -v, v, False, False
    if axis == "torque_limit":
        return 0.0, math.inf, False, False
    if axis == "friction":
        return 0.0, FRICTION_MAX, False, True
    if axis == "stance_width":
        return 0.0, lateral, True, False
    raise KeyError(axis)


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """A validated sweep config (see the module docstring).

    Attributes:
      file: the config file (or None).  name, description: strings.
      base: the base :class:`~qdz.gait.spec.GaitSpec`.  axes: ((axis name, (values...)), ...) in the
      file's order; the grid is their Cartesian product, the last axis fastest.
      batch_size: lanes per batch (None: :func:`default_batch_size`).  warm_start: one of
      :data:`WARM_STARTS`.  seed_stride: grid steps between the seeds of a continuation or of
      tangent starts.  shards: how many shards the grid is solved in (``--shard I/N``).
      model: the model directory of 'learned' (else None).
      warm_max_iter: with 'tangent' and pool lanes, the warm-started points' iteration cap
      (:func:`qdz.solver.solve_pool`), or None (no cap).
    """

    file: Path | None
    name: str
    base: GaitSpec
    axes: tuple[tuple[str, tuple[float, ...]], ...]
    batch_size: int | None = None
    warm_start: str = "none"
    description: str = ""
    seed_stride: int = DEFAULT_SEED_STRIDE
    shards: int = 1
    model: Path | None = None
    warm_max_iter: int | None = None

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(v) for _, v in self.axes)

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    def points(self) -> list[dict]:
        """Every grid point: {index, grid_index, params: {axis: value}}, in row-major order."""
        names = [a for a, _ in self.axes]
        out = []
        for i, idx in enumerate(itertools.product(*(range(len(v)) for _, v in self.axes))):
            out.append(
                {
                    "index": i,
                    "grid_index": list(idx),
                    "params": {a: self.axes[k][1][j] for k, (a, j) in enumerate(zip(names, idx))},
                }
            )
        return out

    def spec_at(self, params: dict) -> GaitSpec:
        """The base spec with the grid point's values, named after the point."""
        changes: dict[str, Any] = {}
        for axis, value in params.items():
            if axis == "frequency":
                T = 1.0 / (STEPS_PER_CYCLE * value)
                changes.update(period_min=T, period_max=T)
            else:
                changes.update({f: value for f in AXES[axis]})
        label = ", ".join(f"{a} {v:g}" for a, v in params.items())
        return self.base.replace(name=f"{self.name}: {label}", **changes)

    def identity(self) -> dict:
        """Every input that decides the library's results (JSON-ready): the base spec's numbers,
        the robot's asset hash, the grid, the solver options, a learned start's weights (sha256).
        The batch size and the shard count are left out (lanes are independent) unless warm starts
        make results depend on them (:data:`INDEPENDENT_STARTS` do not)."""
        spec = self.base.to_dict()
        for key in ("file", "name", "description", "robot"):
            spec.pop(key, None)
        from qdz.workflows.pipeline import robot_for

        robot = robot_for(self.base)
        ident = {
            "base": spec,
            "robot": {"name": robot.name, "asset_sha256": robot.asset_hash},
            "grid": {a: list(v) for a, v in self.axes},
            "warm_start": self.warm_start,
            "solver": {
                f.name: getattr(self.base.options(), f.name)
                for f in dataclasses.fields(self.base.options())
                if f.name not in SAME_RESULTS
            },
        }
        if self.warm_start == "learned":
            from qdz.learn import load_model

            ident["model"] = {"weights_sha256": load_model(self.model).meta["weights"]["sha256"]}
        if self.warm_start in BATCH_DEPENDENT_STARTS:
            ident["batch_size"] = self.batch_size
            if self.shards > 1:
                ident["shards"] = self.shards
        if self.warm_start in SEEDED_STARTS:
            ident["seed_stride"] = self.seed_stride
        if self.warm_max_iter is not None:  # absent without a cap: older libraries stay valid
            ident["warm_max_iter"] = self.warm_max_iter
        return ident


def _values(file, key: str, value) -> tuple[float, ...]:
    """A list of numbers or {start, stop, num} (num evenly spaced values, both ends included)."""
    if isinstance(value, dict):
        check_keys(file, value, key, {"start", "stop", "num"}, set())
        start = _finite(file, f"{key}.start", value["start"])
        stop = _finite(file, f"{key}.stop", value["stop"])
        num = expect(file, f"{key}.num", value["num"], int, "an integer")
        if num < 1:
            raise InputError(file, f"{key}.num", num, "the axis is empty: num must be at least 1")
        if num == 1 and start != stop:
            raise InputError(file, f"{key}.num", num, "one value needs start = stop")
        vals = tuple(float(v) for v in np.linspace(start, stop, num))
    elif isinstance(value, (list, tuple)):
        if not value:
            raise InputError(file, key, value, "the axis is empty: give at least one value")
        vals = tuple(_finite(file, f"{key}[{i}]", v) for i, v in enumerate(value))
    else:
        vals = (_finite(file, key, value),)
    if len(set(vals)) != len(vals):
        raise InputError(file, key, value, "repeats a value")
    return vals


def _finite(file, key, value) -> float:
    expect(file, key, value, (int, float), "a number")
    if not math.isfinite(value):
        raise InputError(file, key, value, "must be finite")
    return float(value)


def load_sweep(path: str | os.PathLike) -> SweepConfig:
    """Parse and validate a sweep config (see the module docstring); the base spec and every grid
    value are checked before any compute."""
    path = Path(path)
    data = load_yaml(path)
    check_keys(
        path,
        data,
        "",
        {"base", "grid"},
        {
            "name",
            "description",
            "batch_size",
            "warm_start",
            "seed_stride",
            "warm_max_iter",
            "solver",
            "model",
        },
    )
    name = expect(path, "name", data.get("name", path.stem), str, "a string")
    description = expect(path, "description", data.get("description", ""), str, "a string")
    base_value = expect(path, "base", data["base"], str, "a path to a gait spec")
    base_file = (path.parent / base_value) if not os.path.isabs(base_value) else Path(base_value)
    if not base_file.is_file():
        raise InputError(path, "base", base_value, f"gait spec not found ({base_file})")
    base = load_spec(base_file)
    if "solver" in data:  # over the base spec's own solver section (checked as a spec's is)
        merged = {**dict(base.solver), **dict(solver_options(path, data["solver"]))}
        base = base.replace(solver=tuple(sorted(merged.items())))
    batch = data.get("batch_size")  # None: default_batch_size, from the devices at run time
    if batch is not None:
        batch = expect(path, "batch_size", batch, int, "an integer")
        if batch < 1:
            raise InputError(path, "batch_size", batch, "must be at least 1")
    warm = data.get("warm_start", "none")
    if warm not in WARM_STARTS:
        raise InputError(path, "warm_start", warm, f"must be one of {', '.join(WARM_STARTS)}")
    default_stride = DEFAULT_TANGENT_STRIDE if warm == "tangent" else DEFAULT_SEED_STRIDE
    stride = data.get("seed_stride", default_stride)
    if "seed_stride" in data and warm not in SEEDED_STARTS:
        raise InputError(
            path, "seed_stride", stride, "applies only with warm_start: continuation or tangent"
        )
    stride = expect(path, "seed_stride", stride, int, "an integer")
    if stride < 1:
        raise InputError(path, "seed_stride", stride, "must be at least 1")
    warm_max_iter = data.get("warm_max_iter")
    if "warm_max_iter" in data:
        if warm != "tangent":
            raise InputError(
                path, "warm_max_iter", warm_max_iter, "applies only with warm_start: tangent"
            )
        expect(path, "warm_max_iter", warm_max_iter, int, "an integer")
        if warm_max_iter < 1:
            raise InputError(path, "warm_max_iter", warm_max_iter, "must be at least 1")
    model = _model(path, base, warm, data.get("model"), "model" in data)
    axes = _grid_axes(path, base, data["grid"])
    cfg = SweepConfig(
        file=path,
        name=name,
        base=base,
        axes=tuple(axes),
        batch_size=batch,
        warm_start=warm,
        description=description,
        seed_stride=stride,
        model=model,
        warm_max_iter=warm_max_iter,
    )
    points = cfg.points()
    for p in (
        points[0],
        points[-1],
    ):  # the spec's own consistency checks (e.g. speed with clearance)
        try:
            cfg.spec_at(p["params"])
        except InputError as exc:
            raise InputError(
                path, "grid", p["params"], f"gives an invalid spec: {exc.problem}"
            ) from None
    return cfg


def _model(path: Path, base: GaitSpec, warm: str, value, given: bool) -> Path | None:
    """The model directory of ``warm_start: learned`` (``model:``, relative to the config),
    loaded and checked against the base spec's robot and NLP (:mod:`qdz.learn.store`); any
    failure is one :class:`InputError` on the config's ``model`` key naming what is wrong."""
    if warm != "learned":
        if given:
            raise InputError(path, "model", value, "applies only with warm_start: learned")
        return None
    if not given:
        raise InputError(
            path, "model", None, "warm_start: learned needs a model directory (qdz learn)"
        )
    expect(path, "model", value, str, "a path to a model directory (qdz learn)")
    model_dir = Path(value) if os.path.isabs(value) else path.parent / value
    from qdz.learn import load_model
    from qdz.workflows.pipeline import nlp_for, robot_for

    try:
        robot = robot_for(base)
        load_model(model_dir).check(robot, nlp_for(base, robot))
    except InputError as exc:
        raise InputError(path, "model", value, f"{exc}") from None
    return model_dir


def _grid_axes(path: Path, base: GaitSpec, grid) -> list[tuple[str, tuple[float, ...]]]:
    """The grid axes, each value checked against its physical range (:func:`axis_range`)."""
    if not isinstance(grid, dict) or not grid:
        raise InputError(
            path, "grid", grid, f"must be a mapping of one or more axes ({', '.join(AXES)})"
        )
    reaches = None
    axes = []
    for axis, value in grid.items():
        if axis not in AXES:
            raise InputError(
                path, f"grid.{axis}", value, f"unknown axis (known axes: {', '.join(AXES)})"
            )
        vals = _values(path, f"grid.{axis}", value)
        if reaches is None:
            reaches = _reach(base)
        lo, hi, lo_in, hi_in = axis_range(axis, *reaches)
        for i, v in enumerate(vals):
            if (v < lo or (v == lo and not lo_in)) or (v > hi or (v == hi and not hi_in)):
                rng = f"{'[' if lo_in else '('}{lo:g}, {hi:g}{']' if hi_in else ')'}"
                raise InputError(
                    path,
                    f"grid.{axis}",
                    v,
                    f"outside the physical range {rng} of {axis}"
                    " (see qdz.workflows.sweep.axis_range)",
                )
        axes.append((axis, vals))
    return axes


def _reach(spec: GaitSpec) -> tuple[float, float]:
    """(:func:`qdz.gait.nlp.leg_reach`, :func:`qdz.gait.nlp.lateral_reach`) of the spec's robot."""
    from qdz.gait.nlp import lateral_reach, leg_reach
    from qdz.workflows.pipeline import robot_for

    robot = robot_for(spec)
    return leg_reach(robot), lateral_reach(robot)


# --------------------------------------------------------------------------------------------
# The library
# --------------------------------------------------------------------------------------------
def _new_manifest(cfg: SweepConfig, shard: tuple[int, int] | None = None) -> dict:
    ident = cfg.identity()
    points = [{**p, "status": PENDING, "path": None} for p in cfg.points()]
    man = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "name": cfg.name,
        "description": cfg.description,
        "config": None if cfg.file is None else os.fspath(cfg.file),
        "identity": ident,
        "identity_sha256": _digest(ident),
        "axes": {a: list(v) for a, v in cfg.axes},
        "shape": list(cfg.shape),
        "created": _now(),
        "batches": [],
        "points": points,
    }
    if shard is not None:
        man["shard"] = {"index": shard[0], "count": shard[1]}
    return man


def open_library(
    lib: str | os.PathLike, cfg: SweepConfig, shard: tuple[int, int] | None = None
) -> dict:
    """The manifest of ``lib`` for ``cfg`` (and ``shard``, (I, N) or None: the whole grid): a new
    one for a new (or empty) directory, the existing one when it was made by the same config and
    shard; a library made by another config or for another shard is refused."""
    lib = Path(lib)
    if lib.exists() and not lib.is_dir():
        raise InputError(lib, None, None, "exists and is not a directory")
    want = None if shard is None else {"index": shard[0], "count": shard[1]}
    if (lib / MANIFEST).exists():
        man = read_manifest(lib)
        ident = json.loads(json.dumps(cfg.identity()))  # as JSON would give it back
        check_identity(
            lib / MANIFEST,
            man,
            ident,
            "this library was made by a different sweep config",
            "use a new --out directory",
        )
        if man.get("shard") != want:
            have = man.get("shard")
            name = "the whole grid" if have is None else f"shard {have['index']}/{have['count']}"
            raise InputError(
                lib / MANIFEST,
                "shard",
                have,
                f"this library holds {name}: resume it with the same --shard, or use a new --out",
            )
        return man
    if lib.exists() and not is_empty_dir(lib):
        raise InputError(
            lib, None, None, "exists, is not empty and has no manifest.json: not a gait library"
        )
    lib.mkdir(parents=True, exist_ok=True)
    man = _new_manifest(cfg, shard)
    write_json_atomic(lib / MANIFEST, man)
    return man


def shard_points(cfg: SweepConfig, shard: tuple[int, int] | None) -> set[int]:
    """The grid indices of shard (I, N): every N-th point from the I-th without warm starts (the
    costly points cluster in the grid, so interleaving balances the shards), a contiguous run of
    the grid's row-major order with them (so that a point's neighbours are mostly in its shard)."""
    if shard is None:
        return set(range(cfg.size))
    return _shard(cfg.warm_start, cfg.shape, cfg.seed_stride, *shard)


def _shard(warm: str, shape: tuple[int, ...], stride: int, i: int, n: int) -> set[int]:
    """The grid indices of shard (I, N) of a grid of this shape (see :func:`shard_points`);
    with tangent starts, every N-th block of ``stride`` points along each axis from the I-th
    (a block's points start from its seed, :mod:`qdz.workflows.tangent_starts`)."""
    size = int(np.prod(shape))
    if warm in INDEPENDENT_STARTS:
        return set(range(i, size, n))
    if warm == "tangent":
        return set(np.flatnonzero(block_of(shape, stride) % n == i).tolist())
    return set(range(i * size // n, (i + 1) * size // n))


def parse_shard(text: str | None, size: int | None = None) -> tuple[int, int] | None:
    """``--shard I/N`` as (I, N): shard I (0 to N - 1) of N; None for None."""
    if text is None:
        return None
    usage = "must be I/N with 0 <= I < N, e.g. 0/4 to 3/4 (SLURM: $SLURM_ARRAY_TASK_ID/N)"
    try:
        i, n = (int(x) for x in str(text).split("/"))
    except ValueError:
        raise InputError(None, "--shard", text, usage) from None
    if not 0 <= i < n:
        raise InputError(None, "--shard", text, usage)
    if size is not None and n > size:
        raise InputError(None, "--shard", text, f"more shards than the grid's {size} points")
    return i, n


def _failure(sol) -> dict:
    """The worst constraint block of a solution: {block, violation} (None without constraints)."""
    from qdz.workflows.pipeline import worst_blocks

    worst = worst_blocks(sol.violations)
    if not worst:
        return {"block": None, "violation": 0.0}
    name, info = worst[0]
    return {"block": name, "violation": info["max"]}


# --------------------------------------------------------------------------------------------
# Solving
# --------------------------------------------------------------------------------------------
@dataclasses.dataclass
class SweepReport:
    """What :func:`sweep` did: points solved now, already finished before, converged and failed
    counts over the whole library, the batches run, compile and solve seconds (the sum of the
    batches' own times, which overlap when two batches are solved side by side on the CPU), devices,
    lanes per batch, how they were solved ('vmap', 'map' or 'pool'), the wall time of the whole
    run (guesses, compile, solves and writing), and the stale lock taken over (its holder)."""

    solved: int
    skipped: int
    converged: int
    failed: int
    batches: int
    compile_s: float
    solve_s: float
    devices: int
    lanes: int
    lane_mode: str
    wall_s: float = float("nan")
    stale_lock: dict | None = None


#: Lanes a device gets in a batch when neither the config nor ``--batch-size`` sets the batch
#: size (:func:`default_batch_size`).  On the CPU a device maps its lanes one by one (lane_mode),
#: so a batch costs the sum of its lanes' solves whatever its size: 2 lanes a device commit every
#: 2 gaits (and, side by side, keep 2 batches in flight) at no cost in throughput.
CPU_LANES_PER_DEVICE = 2
#: Off the CPU the lanes run in lockstep and a larger batch costs less a gait: gait 4's first 40
#: iterations on one H200 cost 9.7 ms a lane at 64 lanes, 4.0 at 256 and 2.6 at 1,024.  256 keeps
#: 65 % of 1,024's throughput and commits the 32 x 32 map in 4 batches instead of 1.
GPU_LANES_PER_DEVICE = 256


def default_batch_size(platform: str, devices: int, size: int) -> int:
    """The batch size of a sweep whose config and command line set none: CPU_LANES_PER_DEVICE
    (``platform`` 'cpu') or GPU_LANES_PER_DEVICE lanes per device, at most the grid's ``size``."""
    per = CPU_LANES_PER_DEVICE if platform == "cpu" else GPU_LANES_PER_DEVICE
    return max(1, min(per * devices, size))


def _mesh(devices: int | None = None):
    """A one-axis mesh ('batch') over the first ``devices`` visible devices (default: all)."""
    import jax
    from jax.sharding import Mesh

    visible = jax.devices()
    if devices is not None and not 1 <= devices <= len(visible):
        raise InputError(
            None,
            "--devices",
            devices,
            f"must be between 1 and the {len(visible)} visible device(s)",
        )
    return Mesh(np.array(visible[:devices]), ("batch",))


def _neighbour_z(man: dict, lib: Path, point: dict) -> np.ndarray | None:
    """The z of the nearest converged point of the library (grid steps), or None."""
    best, best_d = None, None
    g = np.asarray(point["grid_index"])
    for q in man["points"]:
        if q["status"] != "SUCCESS" or q["path"] is None:
            continue
        d = float(np.sum((np.asarray(q["grid_index"]) - g) ** 2))
        if best_d is None or d < best_d or (d == best_d and q["index"] < best["index"]):
            best, best_d = q, d
    if best is None:
        return None
    return np.load(lib / best["path"] / Z_FILE, allow_pickle=False)


def _continuation_start(
    man: dict, lib: Path, position: dict[int, int], i: int, parents: np.ndarray, per_device: int
) -> tuple[np.ndarray | None, np.ndarray]:
    """Where the point at position ``i`` of a continuation's batch starts (``position``: each of
    the batch's point indices to its position): (z from the library, or None) and its parents in
    the pool (-1 padded).  With every grid parent solved in an earlier batch (or on another
    device), the first of them that converged (else None: the guess); otherwise its grid parents
    in this batch on the same device (positions within ``i``'s block of ``per_device``)."""
    by_index = man["points"]
    grid = [int(j) for j in parents if j >= 0]
    local = [
        position[j] % per_device
        for j in grid
        if j in position and position[j] // per_device == i // per_device
    ]
    if local:
        return None, np.array(local + [-1] * (len(parents) - len(local)))
    for j in grid:  # the parents are solved (or on another device): the first converged one
        if by_index[j]["status"] == "SUCCESS":
            return np.load(lib / by_index[j]["path"] / Z_FILE, allow_pickle=False), np.full(
                len(parents), -1
            )
    return None, np.full(len(parents), -1)


def continuation_parents(shape: tuple[int, ...], stride: int) -> tuple[np.ndarray, np.ndarray]:
    """The continuation schedule of a grid of this shape (row-major point indices): (depth (N,),
    parents (N, P)).  Seeds (depth 0) are the middles of each axis's blocks of ``stride`` points;
    a point's depth is its distance from the nearest seed in 8-connected grid steps (the
    Chebyshev distance), and its parents are its neighbours one step nearer (depth - 1), axis
    neighbours first, -1 padded.  Every parent has a smaller depth, so the graph is acyclic."""
    shape = tuple(int(n) for n in shape)
    centres = [
        np.array(sorted({(b + min(b + stride, n) - 1) // 2 for b in range(0, n, stride)}))
        for n in shape
    ]
    grid = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), axis=-1).reshape(
        -1, len(shape)
    )
    depth = np.zeros(len(grid), int)
    for k, c in enumerate(centres):  # the Chebyshev distance to the seed lattice is a max over axes
        depth = np.maximum(depth, np.min(np.abs(grid[:, k : k + 1] - c[None, :]), axis=1))
    steps = [o for o in itertools.product((-1, 0, 1), repeat=len(shape)) if any(o)]
    steps.sort(key=lambda o: (sum(abs(x) for x in o), o))  # axis neighbours first
    parents = [[] for _ in grid]
    for i, g in enumerate(grid):
        for o in steps:
            q = g + np.asarray(o)
            if np.all(q >= 0) and np.all(q < shape):
                j = int(np.ravel_multi_index(tuple(q), shape))
                if depth[j] == depth[i] - 1:
                    parents[i].append(j)
    width = max(1, max(len(ps) for ps in parents))
    out = np.full((len(grid), width), -1, np.int32)
    for i, ps in enumerate(parents):
        out[i, : len(ps)] = ps
    return depth, out


def _host_device():
    """The CPU device for the host-side work of a sweep (the default device where JAX_PLATFORMS
    leaves no CPU back end)."""
    import jax

    try:
        return jax.devices("cpu")[0]
    except RuntimeError:
        return jax.local_devices()[0]


def run_sweep(
    cfg: SweepConfig,
    lib: str | os.PathLike,
    *,
    batch_size: int | None = None,
    progress: bool = True,
    max_batches: int | None = None,
    on_batch: Callable[[int], None] | None = None,
    lanes: str = "auto",
    devices: int | None = None,
    pool_lanes: int | None = None,
    shard: tuple[int, int] | None = None,
) -> SweepReport:
    """Solve every pending point of ``cfg``'s grid into the library ``lib`` (see the module
    docstring), batch by batch; resumable.  ``max_batches`` stops after that many batches (the
    rest stays PENDING); ``on_batch(k)`` is called after batch k is committed.  ``lanes``: how a
    device solves its lanes (:func:`qdz.workflows.pipeline.lane_mode`: vmapped on GPUs, mapped one
    by one on the CPU; or 'pool': ``pool_lanes`` vmapped lanes refilled from the batch's points,
    default a quarter of the batch).  ``devices``: shard over the first that many visible devices
    (default all).  ``shard``: (I, N) solves only shard I of N (:func:`shard_points`) into a
    library of its own.  The batch size is ``batch_size``, else the config's, else
    :func:`default_batch_size`'s.  The library is locked for the run (:func:`lock_library`).  The
    solves run with :func:`qdz.workflows.runtime.blas_threads`' BLAS thread count."""
    from qdz.workflows.runtime import blas_threads

    with blas_threads():
        return _run_sweep(
            cfg,
            lib,
            batch_size=batch_size,
            progress=progress,
            max_batches=max_batches,
            on_batch=on_batch,
            lanes=lanes,
            devices=devices,
            pool_lanes=pool_lanes,
            shard=shard,
        )


#: On a one-device CPU, solve the next batch beside the current one on a second thread (without
#: warm starts; see _Sweep.side_by_side).  False: one batch at a time (for timing the difference).
SIDE_BY_SIDE = True


@dataclasses.dataclass
class _Sweep:
    """One run of a sweep: what every step needs (set by :func:`_plan` and :meth:`open`)."""

    cfg: SweepConfig
    lib: Path
    mesh: Any
    mode: str
    B: int
    pool_lanes: int | None
    shard: tuple[int, int] | None
    progress: bool
    man: dict = dataclasses.field(default_factory=dict)
    chunks: list = dataclasses.field(default_factory=list)
    skipped: int = 0
    total: int = 0
    first_batch: int = 0
    grid_parents: np.ndarray | None = None
    seed_chunks: int = 0  # tangent starts: the first seed_chunks chunks hold the seeds
    seeds: np.ndarray | None = None  # tangent starts: each grid point's seed (seed_of)
    tangent_starts: Any = None  # tangent starts: a TangentStarts of the run's NLP
    tangent_compile: Any = None  # tangent starts: the Future of its programs' compilation
    runner: ThreadPoolExecutor | None = None
    bar: Any = None
    compile_s: float = 0.0
    solve_s: float = 0.0
    batches: int = 0
    solved: int = 0

    @property
    def n_dev(self) -> int:
        return self.mesh.devices.size

    @property
    def platform(self) -> str:
        return self.mesh.devices.flat[0].platform

    @property
    def continuation(self) -> bool:
        return self.cfg.warm_start == "continuation"

    @property
    def tangent(self) -> bool:
        return self.cfg.warm_start == "tangent"

    @functools.cached_property
    def warm(self) -> bool:
        """Whether each point starts with a :class:`qdz.solver.WarmStart` besides its z: tangent
        starts, and learned starts of a model that predicts the multipliers (the model is read
        once a run, not at every batch)."""
        if self.cfg.warm_start == "learned":
            from qdz.learn import load_model

            return load_model(self.cfg.model).multiplier_sizes is not None
        return self.tangent

    def may_prepare_early(self, k: int) -> bool:
        """Whether chunk k's starts can be prepared before chunk k - 1 is committed: always with
        independent starts; with tangent starts except for the first chunk after the seeds."""
        if self.cfg.warm_start in INDEPENDENT_STARTS:
            return True
        return self.tangent and k != self.seed_chunks

    def say(self, msg: str) -> None:
        if self.progress:
            self.bar.write(msg)

    def counts(self) -> tuple[int, int]:
        st = [p["status"] for p in self.man["points"]]
        return sum(s == "SUCCESS" for s in st), sum(s not in ("SUCCESS", PENDING) for s in st)


def _plan(cfg, lib, batch_size, lanes, devices, pool_lanes, shard, progress) -> _Sweep:
    """Check the run's options and settle its devices, lane mode, batch size and pool lanes
    (nothing is written)."""
    import jax

    from qdz.workflows.pipeline import lane_mode, pool_lane_count

    if jax.process_count() > 1:  # every process would write the library, each its own batches
        raise InputError(
            None,
            "jax.process_count()",
            jax.process_count(),
            "a sweep runs in one process (its devices: all GPUs of one host); across hosts run"
            " one --shard I/N per host and join them with qdz library merge",
        )
    mesh = _mesh(devices)
    n_dev = mesh.devices.size
    platform = mesh.devices.flat[0].platform
    if cfg.warm_start == "continuation":  # parents are solved in the same pool as their children
        if lanes not in ("auto", "pool"):
            raise InputError(
                cfg.file,
                "warm_start",
                cfg.warm_start,
                f"needs pool lanes (--lanes pool), not {lanes!r}",
            )
        lanes = "pool"
    mode = lane_mode(lanes, platform)
    if cfg.warm_max_iter is not None and mode != "pool":  # a lockstep batch waits for its slowest
        raise InputError(
            cfg.file,
            "warm_max_iter",
            cfg.warm_max_iter,
            f"applies only to pool lanes (--lanes pool), not {mode!r}",
        )
    if batch_size is not None and batch_size < 1:
        raise InputError(None, "--batch-size", batch_size, "must be at least 1")
    asked = batch_size or cfg.batch_size or default_batch_size(platform, n_dev, cfg.size)
    shards = 1 if shard is None else shard[1]
    # The batches decide the results with warm starts: the identity holds what was asked for.
    cfg = dataclasses.replace(cfg, batch_size=asked, shards=shards)
    B = n_dev * math.ceil(asked / n_dev)
    if mode == "pool":
        if cfg.warm_start == "continuation" and pool_lanes is None and platform == "cpu":
            pool_lanes = n_dev  # a CPU gains nothing from vmapped lanes (lane_mode): one per device
        pool_lanes = pool_lane_count(pool_lanes, B, n_dev, "--pool-lanes")
    return _Sweep(
        cfg=cfg,
        lib=Path(lib),
        mesh=mesh,
        mode=mode,
        B=B,
        pool_lanes=pool_lanes,
        shard=shard,
        progress=progress,
    )


def _open(run: _Sweep, max_batches: int | None) -> None:
    """Open (or create) the library, clear a killed run's leftovers and cut the pending points of
    the run's shard into batches (nearest the seeds first with a continuation: a point's parents
    are then in its batch or an earlier one)."""
    cfg = run.cfg
    run.man = open_library(run.lib, cfg, run.shard)
    clean_leftovers(run.lib)
    mine = shard_points(cfg, run.shard)
    pending = [p for p in run.man["points"] if p["status"] == PENDING and p["index"] in mine]
    if run.continuation:
        depth, run.grid_parents = continuation_parents(cfg.shape, cfg.seed_stride)
        pending.sort(key=lambda p: (depth[p["index"]], p["index"]))
    run.total = len(mine)
    run.skipped = len(mine) - len(pending)
    run.chunks = [pending[s : s + run.B] for s in range(0, len(pending), run.B)]
    if run.tangent:  # the seeds' chunks first, then the other points by seed (one analysis each)
        run.seeds = seeds = seed_of(cfg.shape, cfg.seed_stride)
        first = [p for p in pending if seeds[p["index"]] == p["index"]]
        rest = sorted(
            (p for p in pending if seeds[p["index"]] != p["index"]),
            key=lambda p: (seeds[p["index"]], p["index"]),
        )
        run.chunks = [first[s : s + run.B] for s in range(0, len(first), run.B)]
        run.seed_chunks = len(run.chunks)
        run.chunks += [rest[s : s + run.B] for s in range(0, len(rest), run.B)]
    if max_batches is not None:
        run.chunks = run.chunks[:max_batches]
    run.first_batch = len(run.man["batches"])  # the library's index of chunks[0]


def _run_sweep(
    cfg: SweepConfig,
    lib: str | os.PathLike,
    *,
    batch_size: int | None = None,
    progress: bool = True,
    max_batches: int | None = None,
    on_batch: Callable[[int], None] | None = None,
    lanes: str = "auto",
    devices: int | None = None,
    pool_lanes: int | None = None,
    shard: tuple[int, int] | None = None,
) -> SweepReport:
    from tqdm.auto import tqdm

    from qdz.workflows.pipeline import batch_shardings, nlp_for, robot_for

    t_start = time.perf_counter()
    run = _plan(cfg, lib, batch_size, lanes, devices, pool_lanes, shard, progress)
    with lock_library(run.lib) as stale:
        if stale is not None:
            print(stale_lock_text(run.lib, stale), file=sys.stderr, flush=True)
        _open(run, max_batches)
        robot = robot_for(run.cfg.base)
        ctx = dict(robot=robot, nlp=nlp_for(run.cfg.base, robot), options=run.cfg.base.options())
        ctx["shardings"] = batch_shardings(run.mesh)
        ctx["host"] = _host_device()
        run.bar = tqdm(
            total=run.total,
            initial=run.skipped,
            desc=f"sweep {run.cfg.name}",
            unit="gait",
            dynamic_ncols=True,
            disable=not progress,
        )
        ok, bad = run.counts()
        run.bar.set_postfix(converged=ok, failed=bad)
        _solve_batches(run, ctx, on_batch)
        if run.tangent_starts is not None:
            ts = run.tangent_starts
            run.say(
                f"tangent starts: {ts.predictions} points predicted from the KKT analyses of"
                f" {ts.analyses} seeds in {ts.seconds:.1f} s (compilation included)"
            )
        run.bar.close()
    ok, bad = run.counts()
    return SweepReport(
        solved=run.solved,
        skipped=run.skipped,
        converged=ok,
        failed=bad,
        batches=run.batches,
        compile_s=run.compile_s,
        solve_s=run.solve_s,
        devices=run.n_dev,
        lanes=run.B,
        lane_mode=run.mode,
        wall_s=time.perf_counter() - t_start,
        stale_lock=stale,
    )


def _starts(run: _Sweep, ctx: dict, chunk: list[dict], specs: list) -> tuple[list, np.ndarray]:
    """Each point's start (warm, or qdz's guess) and its pool parents (-1 padded; continuation).
    Tangent starts, and learned starts with multipliers (``run.warm``): each start is (z0, its
    :class:`qdz.solver.WarmStart`)."""
    import jax

    from qdz.gait.guess import initial_guess

    nlp = ctx["nlp"]
    width = run.grid_parents.shape[1] if run.continuation else 1
    parents = np.full((run.B, width), -1, np.int32)
    z0s = []
    with jax.default_device(ctx["host"]):
        if run.cfg.warm_start == "learned":  # one network call for the chunk
            from qdz.learn import learned_warm_starts

            z, warm = learned_warm_starts(run.cfg.model, specs, nlp)
            if warm is None:
                return list(z), parents
            return [(z[i], jax.tree.map(lambda a: a[i], warm)) for i in range(len(z))], parents
        if run.tangent:
            return [_tangent_start(run, ctx, p, s) for p, s in zip(chunk, specs)], parents
        position = {p["index"]: b for b, p in enumerate(chunk)}
        for i, (p, s) in enumerate(zip(chunk, specs)):
            z = _neighbour_z(run.man, run.lib, p) if run.cfg.warm_start == "neighbour" else None
            if run.continuation:
                z, parents[i] = _continuation_start(
                    run.man,
                    run.lib,
                    position,
                    i,
                    run.grid_parents[p["index"]],
                    run.B // run.n_dev,
                )
            if z is None:
                z = nlp.layout.ravel(initial_guess(nlp, s.params(), s.standing_height))
            z0s.append(np.asarray(z, float))
    return z0s, parents


def _tangent_start(run: _Sweep, ctx: dict, p: dict, spec) -> tuple[np.ndarray, Any]:
    """A point's tangent start (:mod:`qdz.workflows.tangent_starts`): (z0, warm start); qdz's
    guess and a cold start (NaN penalty) for a seed, and for a point whose seed failed."""
    from qdz.gait.guess import initial_guess
    from qdz.workflows.tangent_starts import TangentStarts

    nlp = ctx["nlp"]
    j = int(run.seeds[p["index"]])
    seed = run.man["points"][j]
    if j == p["index"] or seed["status"] != "SUCCESS":
        z = np.asarray(nlp.layout.ravel(initial_guess(nlp, spec.params(), spec.standing_height)))
        return z, nlp.cold_warm_start()
    if run.tangent_starts is None:
        run.tangent_starts = TangentStarts(nlp)
    if run.tangent_compile is not None:  # compiled beside the seeds (_compile_tangent_starts)
        run.tangent_compile.result()
        run.tangent_compile = None
    z_seed = np.load(run.lib / seed["path"] / Z_FILE, allow_pickle=False)
    p_seed = run.cfg.spec_at(seed["params"]).params()
    return run.tangent_starts.start(j, z_seed, p_seed, seed["penalty"], spec.params())


def _prepare(run: _Sweep, ctx: dict, k: int) -> dict:
    """Batch k's specs, starts, stacked arguments and compiled program (host work).  The last,
    short batch is padded with copies of its last point, so one program serves every batch (a
    pool program never starts them: each is its own parent, :func:`qdz.solver.solve_pool`)."""
    import jax
    import jax.numpy as jnp

    from qdz.workflows.pipeline import batch_program

    chunk = run.chunks[k]
    specs = [run.cfg.spec_at(p["params"]) for p in chunk]
    z0s, parents = _starts(run, ctx, chunk, specs)
    pad = run.B - len(chunk)
    if run.mode == "pool" and pad:  # the padding, each its own parent: never started in the pool
        per_device = run.B // run.n_dev  # a pool's parents index its own device's lanes
        parents[len(chunk) :] = -1
        parents[len(chunk) :, 0] = np.arange(len(chunk), run.B) % per_device
    warm = None
    if run.warm:
        z0s, warms = [z for z, _ in z0s], [w for _, w in z0s]
        warm = jax.tree.map(lambda *a: jnp.stack(list(a) + [a[-1]] * pad), *warms)
    z0 = jnp.asarray(np.stack(z0s + [z0s[-1]] * pad))
    pool_parents = jnp.asarray(parents)
    params = jax.tree.map(
        lambda *a: jnp.stack(list(a) + [a[-1]] * pad), *[s.params() for s in specs]
    )
    opts = options = ctx["options"]
    if run.n_dev > 1:  # one device: a plain program (which the program cache can keep)
        lanes_sh, repl_sh = ctx["shardings"]
        z0, params = jax.device_put(z0, lanes_sh), jax.device_put(params, lanes_sh)
        opts = jax.device_put(options, repl_sh)
        pool_parents = jax.device_put(pool_parents, lanes_sh)
        warm = None if warm is None else jax.device_put(warm, lanes_sh)
    k_batch = run.first_batch + k
    run.say(f"batch {k_batch}: {len(chunk)} points, {run.B} lanes: guesses ready, compiling ...")
    program, compile_s = batch_program(
        ctx["nlp"],
        z0,
        params,
        opts,
        mesh=run.mesh if run.n_dev > 1 else None,
        lanes=run.mode,
        pool_lanes=run.pool_lanes,
        parent_slots=parents.shape[1],
        warm=warm,
        warm_max_iter=run.cfg.warm_max_iter,
    )
    args = (z0, params, opts) + ((pool_parents,) if run.mode == "pool" else ())
    kwargs = {} if warm is None else {"warm": warm}
    return dict(
        chunk=chunk,
        specs=specs,
        args=args,
        kwargs=kwargs,
        program=program,
        compile_s=compile_s,
        k_batch=k_batch,
    )


def _launch(run: _Sweep, b: dict) -> dict:
    """Dispatch batch b (asynchronously: the call returns before the device is done; on a thread
    of its own when batches run side by side)."""
    import jax

    run.say(
        f"batch {b['k_batch']}: program {b['program'].source} in {b['compile_s']:.1f} s;"
        " solving ..."
    )
    b["t0"] = time.perf_counter()
    if run.runner is None:
        b["out"] = b["program"](*b["args"], **b["kwargs"])
    else:

        def solve():
            out = jax.block_until_ready(b["program"](*b["args"], **b["kwargs"]))
            b["t1"] = time.perf_counter()
            return out

        b["out"] = run.runner.submit(solve)
    return b


def _side_by_side(run: _Sweep) -> bool:
    """Whether batch k+1 is solved beside batch k.  XLA's CPU operations are small and mostly run
    on the calling thread, so on a one-device CPU two calls on two threads use two cores: 1.3 to
    1.6 times the throughput of one batch after the other on the 2-core CPU, every lane's
    arithmetic the same (two dispatches from one thread would run in turn).  Their solve times
    then overlap.  Not with the starts that depend on the batches
    (:data:`BATCH_DEPENDENT_STARTS`: batch k+1 starts from batch k's solutions); tangent starts
    wait only where the seeds end (:meth:`_Sweep.may_prepare_early`)."""
    return (
        SIDE_BY_SIDE
        and run.cfg.warm_start not in BATCH_DEPENDENT_STARTS
        and run.n_dev == 1
        and run.platform == "cpu"
        and len(run.chunks) > 1
    )


def _solve_batches(run: _Sweep, ctx: dict, on_batch: Callable[[int], None] | None) -> None:
    """Solve and commit the run's batches in order.  While the device solves batch k, the host
    prepares batch k+1 (guesses) and then, once k+1 is dispatched, writes batch k's gaits: on a
    GPU that host work is 20 % of the wall time when done in turn.  Warm starts need batch k's
    solutions first, so there it stays serial (tangent starts: only where the seeds end,
    :meth:`_Sweep.may_prepare_early`).  The host work runs on the CPU device (on a GPU it
    would queue behind the solve)."""
    import jax

    if _side_by_side(run):
        run.runner = ThreadPoolExecutor(max_workers=2, thread_name_prefix="qdz-batch")
    n = len(run.chunks)
    compiler = _compile_tangent_starts(run, ctx)
    try:
        current = _launch(run, _prepare(run, ctx, 0)) if n else None
        for k in range(n):
            early = k + 1 < n and run.may_prepare_early(k + 1)
            nxt = _prepare(run, ctx, k + 1) if early else None
            if nxt is not None and run.runner is not None:
                nxt = _launch(run, nxt)  # solved beside batch k
            if run.runner is not None:
                res = current["out"].result()
                solve_s = current["t1"] - current["t0"]
            else:
                res = jax.block_until_ready(current["out"])
                solve_s = time.perf_counter() - current["t0"]
                if nxt is not None:
                    nxt = _launch(run, nxt)
            _commit(run, ctx, current, jax.tree.map(np.asarray, res), solve_s)
            if on_batch is not None:
                on_batch(run.batches)
            if nxt is None and k + 1 < n:
                nxt = _launch(run, _prepare(run, ctx, k + 1))
            current = nxt
    finally:
        if run.runner is not None:
            run.runner.shutdown(wait=True, cancel_futures=True)
            run.runner = None
        if compiler is not None:
            compiler.shutdown(wait=True)
            run.tangent_compile = None


def _compile_tangent_starts(run: _Sweep, ctx: dict) -> ThreadPoolExecutor | None:
    """With tangent starts whose run solves seeds and then other points: a thread that compiles
    the tangent programs (:meth:`TangentStarts.compile`, at the first other point's guess) while
    the seeds solve, its Future in ``run.tangent_compile`` (the first start waits for it).  It
    starts before the sweep's own program compiles, so on a 2-core CPU it runs mostly beside that
    compilation (on the 32 x 32 map the seeds' span stayed 74-77 s and the other points' fell
    from 234 s to 211 s, docs/decisions.md#tangent-sweep).  None when there is nothing to
    compile."""
    if not run.tangent or not 0 < run.seed_chunks < len(run.chunks):
        return None
    import jax

    from qdz.gait.guess import initial_guess
    from qdz.workflows.tangent_starts import TangentStarts

    nlp = ctx["nlp"]
    run.tangent_starts = run.tangent_starts or TangentStarts(nlp)
    spec = run.cfg.spec_at(run.chunks[run.seed_chunks][0]["params"])

    def compile_programs():
        with jax.default_device(ctx["host"]):
            z = nlp.layout.ravel(initial_guess(nlp, spec.params(), spec.standing_height))
            return run.tangent_starts.compile(np.asarray(z, float), spec.params())

    compiler = ThreadPoolExecutor(max_workers=1, thread_name_prefix="qdz-tangent")
    run.tangent_compile = compiler.submit(compile_programs)
    return compiler


def _write_point(run: _Sweep, ctx: dict, p: dict, spec, res, i: int, timings: dict) -> None:
    """Write lane i's gait directory (and z.npy) and record its results in the point ``p``."""
    import jax

    from qdz.solver import status_name
    from qdz.workflows.pipeline import solution_of, write_solution

    stats = dict(
        status=status_name(res.status[i]),
        converged=bool(res.converged[i]),
        iterations=int(res.iterations[i]),
        max_violation=float(res.max_violation[i]),
        objective=float(res.objective[i]),
        stationarity=float(res.stationarity[i]),
    )
    penalty = float(res.penalty[i])  # the augmented Lagrangian's last: a tangent start's mu
    with jax.default_device(ctx["host"]):
        sol = solution_of(
            spec,
            ctx["robot"],
            ctx["nlp"],
            res.z[i],
            "qdz",
            stats,
            ctx["options"],
            timings,
            values=(res.eq_values[i], res.ineq_values[i]),
        )
    rel = point_dir(p["index"], len(run.man["points"]))
    buf, mult = io.BytesIO(), io.BytesIO()
    np.save(buf, np.asarray(res.z[i]), allow_pickle=False)
    np.savez(mult, eq=np.asarray(res.multipliers_eq[i]), ineq=np.asarray(res.multipliers_ineq[i]))
    files = {Z_FILE: buf.getvalue(), MULTIPLIERS_FILE: mult.getvalue()}
    # A directory here is a killed batch's (the manifest does not list it): replaced.
    write_solution(sol, run.lib / rel, force=True, extra_files=files)
    p.update(
        status=stats["status"],
        path=rel,
        iterations=stats["iterations"],
        max_violation=stats["max_violation"],
        objective=stats["objective"],
        stationarity=stats["stationarity"],
        penalty=penalty,
        worst=_failure(sol),
        peak_torque=float(np.max(np.abs(sol.gait.u))),
        period=float(sol.gait.period),
        batch=len(run.man["batches"]),
    )


def _commit(run: _Sweep, ctx: dict, b: dict, res, solve_s: float) -> None:
    """Write batch b's gaits, then commit the batch: one atomic rewrite of the manifest."""
    chunk, compile_s = b["chunk"], b["compile_s"]
    n = len(chunk)  # the rest is padding (in a pool, never solved)
    run.say(
        f"batch {b['k_batch']}: solved in {solve_s:.1f} s (slowest point"
        f" {int(np.max(res.iterations[:n]))} iterations, {int(np.sum(res.converged[:n]))}/{n}"
        f" points converged, {run.B} lanes); writing gaits ..."
    )
    run.compile_s += compile_s
    run.solve_s += solve_s
    timings = {
        "compile_s": compile_s,
        "solve_s": solve_s,
        "total_s": compile_s + solve_s,
        "batch_lanes": run.B,
        "devices": run.n_dev,
    }
    for i, (p, s) in enumerate(zip(chunk, b["specs"])):
        _write_point(run, ctx, p, s, res, i, timings)
    run.man["batches"].append(
        {
            "index": len(run.man["batches"]),
            "points": [p["index"] for p in chunk],
            "lanes": run.B,
            "devices": run.n_dev,
            "backend": run.platform,
            "lane_mode": run.mode,
            "pool_lanes": run.pool_lanes if run.mode == "pool" else None,
            "compile_s": compile_s,
            "solve_s": solve_s,
            "finished": _now(),
        }
    )
    write_json_atomic(run.lib / MANIFEST, run.man)  # the commit point of this batch
    run.batches += 1
    run.solved += len(chunk)
    ok, bad = run.counts()
    run.bar.update(len(chunk))
    run.bar.set_postfix(converged=ok, failed=bad)


# --------------------------------------------------------------------------------------------
# Summary, heat maps, replay
# --------------------------------------------------------------------------------------------
def summary(lib: str | os.PathLike) -> dict:
    """Counts by status, solve statistics and replay outcomes of a library."""
    man = read_manifest(lib)
    pts = man["points"]
    by: dict[str, int] = {}
    for p in pts:
        by[p["status"]] = by.get(p["status"], 0) + 1
    ok = [p for p in pts if p["status"] == "SUCCESS"]
    replayed = [p for p in pts if p.get("replay")]
    out = {
        "name": man.get("name"),
        "shape": man.get("shape"),
        "axes": man["axes"],
        "points": len(pts),
        "status": by,
        "converged": len(ok),
        "solve_s": sum(b["solve_s"] for b in man.get("batches", [])),
        "compile_s": sum(b["compile_s"] for b in man.get("batches", [])),
        "batches": len(man.get("batches", [])),
        "replayed": len(replayed),
        "survived": sum(1 for p in replayed if not p["replay"]["fell"]),
        "failed_points": [_why(p) for p in pts if p["status"] not in ("SUCCESS", PENDING)],
    }
    if man.get("shard"):
        out["shard"] = {**man["shard"], "points": len(shard_points_of(man))}
    lock = read_lock(lib)
    if lock is not None:
        out["lock"] = {"state": lock[0], **lock[1]}
    if ok:
        out["iterations"] = {
            "median": float(np.median([p["iterations"] for p in ok])),
            "max": int(max(p["iterations"] for p in ok)),
        }
        best = min(ok, key=lambda p: p["objective"])
        out["lowest_cost"] = {
            "index": best["index"],
            "params": best["params"],
            "objective": best["objective"],
        }
        out["peak_torque"] = {
            "min": min(p["peak_torque"] for p in ok),
            "max": max(p["peak_torque"] for p in ok),
        }
    return out


def _why(p: dict) -> dict:
    """Why a point failed: its status, iterations, worst violation and worst constraint block
    (None in a library written before the manifest recorded it)."""
    worst = p.get("worst") or {}
    return {
        "index": p["index"],
        "params": p["params"],
        "status": p["status"],
        "iterations": p.get("iterations"),
        "max_violation": p.get("max_violation"),
        "worst_block": worst.get("block"),
        "worst_violation": worst.get("violation"),
    }


def shard_points_of(man: dict) -> set[int]:
    """The grid indices of a shard library's shard (every point for a whole library)."""
    shard = man.get("shard")
    size = len(man["points"])
    if not shard:
        return set(range(size))
    ident = man["identity"]
    shape = tuple(len(v) for v in ident["grid"].values())
    stride = ident.get("seed_stride", DEFAULT_SEED_STRIDE)
    return _shard(ident.get("warm_start", "none"), shape, stride, shard["index"], shard["count"])


#: Failed points listed by ``qdz library`` (all of them are in ``--json``'s failed_points).
FAILED_SHOWN = 20


def _failed_lines(failed: list[dict]) -> list[str]:
    lines = []
    for f in failed[:FAILED_SHOWN]:
        where = ", ".join(f"{a} {v:g}" for a, v in f["params"].items())
        block = f["worst_block"] or "?"
        viol = "?" if f["worst_violation"] is None else f"{f['worst_violation']:.1e}"
        lines.append(
            f"  p{f['index']:04d} ({where}): {f['status']}, {f['iterations']} iterations,"
            f" worst block {block} ({viol})"
        )
    if len(failed) > FAILED_SHOWN:
        lines.append(f"  ... {len(failed) - FAILED_SHOWN} more (qdz library --json)")
    return lines


def summary_text(lib: str | os.PathLike) -> str:
    s = summary(lib)
    man = read_manifest(lib)
    lines = [
        f"library    {lib}: {s['name']}, {s['points']} points "
        f"({' x '.join(f'{len(v)} {a}' for a, v in s['axes'].items())})"
    ]
    if "shard" in s:
        sh = s["shard"]
        lines.append(
            f"shard      {sh['index']}/{sh['count']}: {sh['points']} of the grid's points"
            " (the others pending here; qdz library merge joins the shards)"
        )
    if "lock" in s:
        lk = s["lock"]
        state = "being written by" if lk["state"] == "held" else "stale lock of (killed)"
        lines.append(
            f"writer     {state} pid {lk.get('pid')} on {lk.get('host')} since {lk.get('started')}"
        )
    for a, v in s["axes"].items():
        lines.append(f"  {a:12s} {v[0]:g} .. {v[-1]:g} ({len(v)} values)")
    lines.append(
        "status     "
        + ", ".join(f"{k} {v}" for k, v in sorted(s["status"].items(), key=lambda kv: -kv[1]))
    )
    lines.append(
        f"solve      {s['batches']} batches, solve {s['solve_s']:.1f} s,"
        f" compile {s['compile_s']:.1f} s"
    )
    if "iterations" in s:
        lines.append(
            f"converged  {s['converged']}: iterations median {s['iterations']['median']:.0f}, max "
            f"{s['iterations']['max']}; peak |u| {s['peak_torque']['min']:.1f}.."
            f"{s['peak_torque']['max']:.1f} N m"
        )
        lc = s["lowest_cost"]
        lines.append(
            f"lowest     cost {lc['objective']:.3e} at "
            + ", ".join(f"{a} {v:g}" for a, v in lc["params"].items())
        )
    if s["failed_points"]:
        lines.append(f"failed     {len(s['failed_points'])}: status, iterations, worst block")
        lines += _failed_lines(s["failed_points"])
    if s["replayed"]:
        lines.append(f"replay     {s['replayed']} replayed, {s['survived']} survived")
    axes = list(s["axes"])
    if len(axes) == 2:  # a status map: rows the first axis, columns the second
        sym = {"SUCCESS": "o", PENDING: "."}
        a0, a1 = axes
        lines.append(
            f"map        rows {a0}, columns {a1}; o converged, . pending, x failed"
            + (", * converged and survived the replay" if s["replayed"] else "")
        )
        n1 = len(s["axes"][a1])
        for i, v in enumerate(s["axes"][a0]):
            row = man["points"][i * n1 : (i + 1) * n1]
            cells = "".join(
                "*" if p.get("replay") and not p["replay"]["fell"] else sym.get(p["status"], "x")
                for p in row
            )
            lines.append(f"  {v:8.4g}  {cells}")
    return "\n".join(lines)


METRICS = ("converged", "objective", "peak_torque", "iterations", "survival")


def heatmaps(lib: str | os.PathLike, out: str | os.PathLike | None = None) -> dict[str, str]:
    """PNG heat maps over the grid (the first two axes; one panel per value of further axes):
    converged or not, cost (log10), peak |u|, iterations, replay survival (s, once replayed)."""
    from qdz.sim.plots import _plt, _save

    lib = Path(lib)
    man = read_manifest(lib)
    out = Path(out) if out is not None else lib / "heatmaps"
    out.mkdir(parents=True, exist_ok=True)
    axes = list(man["axes"].items())
    shape = [len(v) for _, v in axes]
    grid2 = shape + [1] * (2 - len(shape)) if len(shape) < 2 else shape
    rest = int(np.prod(grid2[2:])) if len(grid2) > 2 else 1
    plt = _plt()
    files = {}
    for metric in METRICS:
        vals = np.full(len(man["points"]), np.nan)
        for p in man["points"]:
            ok = p["status"] == "SUCCESS"
            if metric == "converged":
                vals[p["index"]] = np.nan if p["status"] == PENDING else float(ok)
            elif metric == "objective" and ok:
                vals[p["index"]] = np.log10(max(p["objective"], 1e-300))
            elif metric in ("peak_torque", "iterations") and p["status"] != PENDING:
                vals[p["index"]] = p.get(metric, np.nan)
            elif metric == "survival" and p.get("replay"):
                vals[p["index"]] = p["replay"]["survived"]
        if metric == "survival" and np.all(np.isnan(vals)):
            continue
        v = vals.reshape(grid2[0], grid2[1], rest)
        fig, axs = plt.subplots(1, rest, figsize=(4.2 * rest + 1, 3.6), squeeze=False)
        for k in range(rest):
            ax = axs[0, k]
            im = ax.imshow(
                v[:, :, k],
                origin="lower",
                aspect="auto",
                cmap="viridis",
                vmin=np.nanmin(vals) if np.any(np.isfinite(vals)) else None,
                vmax=np.nanmax(vals) if np.any(np.isfinite(vals)) else None,
            )
            ax.set_ylabel(axes[0][0])
            ax.set_yticks(range(grid2[0]), [f"{x:.3g}" for x in axes[0][1]], fontsize=7)
            if len(axes) > 1:
                ax.set_xlabel(axes[1][0])
                ax.set_xticks(
                    range(grid2[1]), [f"{x:.3g}" for x in axes[1][1]], fontsize=7, rotation=90
                )
            if rest > 1:
                idx = np.unravel_index(k, grid2[2:])
                ax.set_title(
                    ", ".join(f"{axes[2 + j][0]} {axes[2 + j][1][i]:g}" for j, i in enumerate(idx)),
                    fontsize=8,
                )
        label = {
            "converged": "converged (1) or not (0)",
            "objective": "log10 cost (21)",
            "peak_torque": "peak |u| (N m)",
            "iterations": "iterations",
            "survival": "replay survival (s)",
        }[metric]
        fig.colorbar(im, ax=axs[0, -1], label=label)
        fig.suptitle(f"{man.get('name')}: {label}")
        files[metric] = os.fspath(_save(fig, out / f"{metric}.png"))
    return files


def _replay_one(gait_dir: str, seconds: float) -> dict:
    """One replay in a worker process (MuJoCo C only)."""
    from qdz.gait.files import load_gait
    from qdz.sim.replay import replay
    from qdz.workflows.pipeline import robot_of_gait

    gait = load_gait(gait_dir)
    rep = replay(gait, robot_of_gait(gait, gait_dir), seconds)
    return {
        "seconds": seconds,
        "survived": rep.survived,
        "fell": rep.fell,
        "reason": rep.reason,
        "speed": rep.speed,
        "planned_speed": gait.speed,
        "touchdown_ms": rep.touchdown_summary()["mean_ms"],
    }


def replay_library(
    lib: str | os.PathLike,
    *,
    seconds: float = 20.0,
    workers: int | None = None,
    force: bool = False,
    progress: bool = True,
) -> dict:
    """Replay every converged gait of the library under the PD law (22) in parallel processes and
    record survival and speed in the manifest (committed after each gait; resumable: gaits already
    replayed for as long are skipped unless ``force``).  The library is locked while it runs
    (:func:`qdz.workflows.library.lock_library`).  Returns the library's summary."""
    if not seconds > 0:
        raise InputError(None, "--seconds", seconds, "must be positive")
    lib = Path(lib)
    read_manifest(lib)  # a library, before the lock creates anything
    with lock_library(lib) as stale:
        if stale is not None:
            print(stale_lock_text(lib, stale), file=sys.stderr, flush=True)
        _replay_points(lib, read_manifest(lib), seconds, workers, force, progress)
    return summary(lib)


def _replay_points(
    lib: Path, man: dict, seconds: float, workers: int | None, force: bool, progress: bool
) -> None:
    """Replay the library's converged points (not yet replayed for ``seconds``, or all with
    ``force``), committing the manifest after each one."""
    import concurrent.futures as cf
    import multiprocessing as mp

    from tqdm.auto import tqdm

    todo = [
        p
        for p in man["points"]
        if p["status"] == "SUCCESS"
        and (force or not p.get("replay") or p["replay"].get("seconds") != seconds)
    ]
    workers = workers or max(1, min(len(todo), os.cpu_count() or 1))
    bar = tqdm(
        total=len(todo),
        desc="replay-library",
        unit="gait",
        dynamic_ncols=True,
        disable=not progress,
    )
    if todo:
        # spawn: a fresh interpreter per worker (forking a process holding XLA's threads is unsafe).
        with cf.ProcessPoolExecutor(
            max_workers=workers, mp_context=mp.get_context("spawn")
        ) as pool:
            futures = {
                pool.submit(_replay_one, os.fspath(lib / p["path"]), seconds): p for p in todo
            }
            for fut in cf.as_completed(futures):
                p = futures[fut]
                p["replay"] = fut.result()
                write_json_atomic(lib / MANIFEST, man)
                bar.update()
                bar.set_postfix(
                    survived=sum(
                        1 for q in man["points"] if q.get("replay") and not q["replay"]["fell"]
                    )
                )
    bar.close()
