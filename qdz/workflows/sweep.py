"""Gait sweeps: grids of gait specs solved in compiled, sharded batches into a resumable gait library.

A sweep config (``configs/sweeps/*.yaml``) is a base gait spec and grid axes::

    name: smoke                        # optional, defaults to the file's stem
    description: "2 x 2 around gait 4" # optional
    base: ../paper/gait4.yaml          # gait spec, relative to this file
    grid:                              # one or more axes; the grid is their Cartesian product
      frequency: [2.5, 2.7]            # a list of values ...
      clearance: {start: 0.12, stop: 0.14, num: 2}   # ... or evenly spaced, ends included
    batch_size: 4                      # lanes per batch (one compiled call); default 64 (the CLI may override)
    warm_start: none                   # 'none' (default), 'neighbour' or 'continuation' (see below)
    seed_stride: 8                     # with 'continuation': grid steps between seed points (default 8)
    solver: {retry: next-step}         # optional: qdz.solver.Options over the base spec's own

Axes (:data:`AXES`): ``frequency`` (gait-cycle frequency, Hz: the step duration T = 1 / (2 f) is
fixed), ``clearance`` (swing-toe height at mid-step, m, fixed), ``speed`` (m/s), ``torque_limit``
(N m), ``friction`` and ``stance_width`` (m, :mod:`qdz.gait.spec`).  Each value must lie in its
physical range (:func:`axis_range`), which is checked before any compute; so are empty axes,
repeated values and unknown names.

**Batches.**  Every batch is one call of one compiled program (:func:`qdz.workflows.pipeline.batch_program`):
its batch axis sharded with :mod:`jax.sharding` (``shard_map``) over all visible devices (the GPUs,
or ``--xla_force_host_platform_device_count`` host devices on the CPU), and on each device the
solve of :mod:`qdz.solver` vmapped over the device's lanes (GPUs: the lanes run in lockstep until
the slowest is done; a finished lane is frozen) or, on the CPU, mapped over them one by one
(``lax.map``: each lane stops at its own iteration count and is bit for bit its single solve;
:func:`qdz.workflows.pipeline.lane_mode` says why).  The batch size is rounded up to a multiple of the device
count, and the last, short batch is padded with copies of its last point (discarded), so one
program serves all batches.

**Warm starts** (``warm_start: neighbour``): a point starts from the solution of the nearest
converged point already in the library (distance in grid steps), else from qdz's initial guess
(:func:`qdz.gait.guess.initial_guess`).  Batches then go in grid order, so each batch's neighbours are
mostly in the batch before.  This changes which solution a point converges to (the gait NLP's cost
is flat, so its optima are not isolated) and makes the result depend on the order of the batches;
with ``none`` every point is solved exactly as ``qdz solve`` would solve its spec.  BENCHMARKS.md
("Sweeps") records what warm starts bought on the paper's grid.

**Continuation** (``warm_start: continuation``, pool lanes only): every ``seed_stride``-th point
of each axis (the middle of each block of that many) is a *seed*, solved from qdz's guess; every
other point starts from the solution of a grid neighbour one step nearer the seeds (8-connected
steps: a diagonal neighbour counts), inside the same compiled pool as its parents
(:func:`qdz.solver.solve_pool`, :func:`continuation_parents`): a point waits until its parents
are done and starts from the first of them (axis neighbours before diagonal ones) that converged,
else from the guess.  Points go in order of their distance from the seeds, so a parent is in the
same batch or an earlier one (then read from the library).  What it buys: at the spacing of the
32 x 32 grid a point started from a solved neighbour needs 30 to 90 iterations against 65 to 350
from the guess (BENCHMARKS.md, session 11): half the work, which is what the CPU pays for.  A
GPU pays for the pool's critical path instead (one H200, session 30: 307.6 s against 90.2 s from
the guess, a few warm starts of 580-990 iterations chaining ~1,480 pool iterations).  The start
of each point, and so its result, depends on the seeds and on which parents share its batch, but
not on the pool's lane count or on timing; with several devices a parent counts only when it is
in the same device's part of the batch.

**The library** ``LIB``:

* ``LIB/manifest.json``: the sweep config's identity (every number that decides a result, and its
  SHA-256), the axes, and every grid point with its ``params``, ``status`` (the solver's status
  name, ``PENDING`` until solved) and ``path`` (its gait directory, relative to LIB), with the
  solver statistics and, after ``qdz replay-library``, the replay's survival and speed.
* ``LIB/gaits/pNNNN/``: one gait directory per solved point (DESIGN.md section 6), plus ``z.npy``,
  the NLP's solution vector (the warm starts read it).

Each finished batch is committed by rewriting the manifest atomically (temporary file, fsync,
rename): a point is finished exactly when the manifest says so.  A rerun of the same command
resumes: finished points are neither recomputed nor rewritten; a gait directory left by a killed
batch (written, not yet in the manifest) is replaced.  A changed config against an existing library
is refused, naming the keys that changed.
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import io
import itertools
import json
import math
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from qdz.config import check_keys, expect, load_yaml
from qdz.errors import InputError
from qdz.gait.spec import STEPS_PER_CYCLE, GaitSpec, load_spec, solver_options

MANIFEST = "manifest.json"
GAITS = "gaits"
Z_FILE = "z.npy"
FORMAT = "qdz-gait-library"
FORMAT_VERSION = 1
PENDING = "PENDING"
WARM_STARTS = ("none", "neighbour", "continuation")
#: Solver options that change what a solve costs, not its algorithm (:class:`qdz.solver.Options`;
#: the same iterates bit for bit on the CPU, on a GPU the two programs round differently): left
#: out of a library's identity, so a library may be resumed with another value.
SAME_RESULTS = ("retry",)
#: Grid steps between continuation seeds (``seed_stride``) unless the config says otherwise.
DEFAULT_SEED_STRIDE = 8
DEFAULT_BATCH = 64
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
      batch_size: lanes per batch.  warm_start: 'none', 'neighbour' or 'continuation'.
      seed_stride: grid steps between the seeds of a continuation.
    """

    file: Path | None
    name: str
    base: GaitSpec
    axes: tuple[tuple[str, tuple[float, ...]], ...]
    batch_size: int = DEFAULT_BATCH
    warm_start: str = "none"
    description: str = ""
    seed_stride: int = DEFAULT_SEED_STRIDE

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(v) for _, v in self.axes)

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    def points(self) -> list[dict]:
        """Every grid point: {index, grid_index, params: {axis: value}}, in grid (row-major) order."""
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
        the robot's asset hash, the grid, the solver options.  The batch size is left out (lanes
        are independent) unless warm starts make results depend on the batches."""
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
        if self.warm_start != "none":
            ident["batch_size"] = self.batch_size
        if self.warm_start == "continuation":
            ident["seed_stride"] = self.seed_stride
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
        {"name", "description", "batch_size", "warm_start", "seed_stride", "solver"},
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
    batch = expect(path, "batch_size", data.get("batch_size", DEFAULT_BATCH), int, "an integer")
    if batch < 1:
        raise InputError(path, "batch_size", batch, "must be at least 1")
    warm = data.get("warm_start", "none")
    if warm not in WARM_STARTS:
        raise InputError(path, "warm_start", warm, f"must be one of {', '.join(WARM_STARTS)}")
    stride = data.get("seed_stride", DEFAULT_SEED_STRIDE)
    if "seed_stride" in data and warm != "continuation":
        raise InputError(path, "seed_stride", stride, "applies only with warm_start: continuation")
    stride = expect(path, "seed_stride", stride, int, "an integer")
    if stride < 1:
        raise InputError(path, "seed_stride", stride, "must be at least 1")
    grid = data["grid"]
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
                    f"outside the physical range {rng} of {axis} (see qdz.workflows.sweep.axis_range)",
                )
        axes.append((axis, vals))
    cfg = SweepConfig(
        file=path,
        name=name,
        base=base,
        axes=tuple(axes),
        batch_size=batch,
        warm_start=warm,
        description=description,
        seed_stride=stride,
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


def _reach(spec: GaitSpec) -> tuple[float, float]:
    """(:func:`qdz.gait.nlp.leg_reach`, :func:`qdz.gait.nlp.lateral_reach`) of the spec's robot."""
    from qdz.gait.nlp import lateral_reach, leg_reach
    from qdz.workflows.pipeline import robot_for

    robot = robot_for(spec)
    return leg_reach(robot), lateral_reach(robot)


# --------------------------------------------------------------------------------------------
# The library
# --------------------------------------------------------------------------------------------
def _digest(identity: dict) -> str:
    return hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()


def write_json_atomic(path: Path, data: dict) -> None:
    """Write JSON to ``path`` atomically: a temporary file in the same directory, fsync, rename,
    then fsync of the directory (so the rename itself survives a crash)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(json.dumps(data, indent=1, allow_nan=True) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    dfd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


def read_manifest(lib: str | os.PathLike) -> dict:
    """LIB/manifest.json, checked for its format and keys (an :class:`InputError` otherwise)."""
    file = Path(lib) / MANIFEST
    if not file.is_file():
        raise InputError(file, None, None, "not found: not a gait library (qdz sweep writes one)")
    try:
        data = json.loads(file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(file, None, None, f"not valid JSON: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise InputError(
            file,
            "format",
            data.get("format") if isinstance(data, dict) else None,
            f"must be '{FORMAT}'",
        )
    for key in ("identity", "identity_sha256", "axes", "points"):
        if key not in data:
            raise InputError(file, key, None, "required key is missing")
    return data


def _new_manifest(cfg: SweepConfig) -> dict:
    ident = cfg.identity()
    points = [{**p, "status": PENDING, "path": None} for p in cfg.points()]
    return {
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


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def _changes(old: Any, new: Any, prefix: str = "") -> list[str]:
    """Dotted keys where two JSON values differ."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for k in sorted(set(old) | set(new)):
            out += _changes(old.get(k), new.get(k), f"{prefix}.{k}" if prefix else str(k))
        return out
    return [] if old == new else [prefix or "(all)"]


def open_library(lib: str | os.PathLike, cfg: SweepConfig) -> dict:
    """The manifest of ``lib`` for ``cfg``: a new one for a new (or empty) directory, the existing
    one when it was made by the same config; a library made by another config is refused."""
    lib = Path(lib)
    if lib.exists() and not lib.is_dir():
        raise InputError(lib, None, None, "exists and is not a directory")
    if (lib / MANIFEST).exists():
        man = read_manifest(lib)
        ident = json.loads(json.dumps(cfg.identity()))  # as JSON would give it back
        if man["identity_sha256"] != _digest(ident) or man["identity"] != ident:
            changed = _changes(man["identity"], ident)
            raise InputError(
                lib / MANIFEST,
                changed[0] if changed else "identity",
                None,
                f"this library was made by a different sweep config (changed: {', '.join(changed[:6])}"
                f"{', ...' if len(changed) > 6 else ''}); use a new --out directory",
            )
        return man
    if lib.exists() and any(lib.iterdir()):
        raise InputError(
            lib, None, None, "exists, is not empty and has no manifest.json: not a gait library"
        )
    lib.mkdir(parents=True, exist_ok=True)
    man = _new_manifest(cfg)
    write_json_atomic(lib / MANIFEST, man)
    return man


def _point_dir(index: int, size: int) -> str:
    return f"{GAITS}/p{index:0{max(4, len(str(size - 1)))}d}"


def _clean_leftovers(lib: Path) -> None:
    """Remove what a killed batch left: temporary directories of save_gait and manifest temp files."""
    gaits = lib / GAITS
    for d in list(gaits.iterdir()) if gaits.is_dir() else []:
        if d.name.startswith("."):
            shutil.rmtree(d, ignore_errors=True)
    for f in lib.glob(f".{MANIFEST}.*"):
        f.unlink(missing_ok=True)


# --------------------------------------------------------------------------------------------
# Solving
# --------------------------------------------------------------------------------------------
@dataclasses.dataclass
class SweepReport:
    """What :func:`sweep` did: points solved now, already finished before, converged and failed
    counts over the whole library, the batches run, compile and solve seconds (the sum of the
    batches' own times, which overlap when two batches are solved side by side on the CPU), devices,
    lanes per batch, how they were solved ('vmap', 'map' or 'pool'), and the wall time of the
    whole run (guesses, compile, solves and writing)."""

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
) -> SweepReport:
    """Solve every pending point of ``cfg``'s grid into the library ``lib`` (see the module
    docstring), batch by batch; resumable.  ``max_batches`` stops after that many batches (the
    rest stays PENDING); ``on_batch(k)`` is called after batch k is committed.  ``lanes``: how a
    device solves its lanes (:func:`qdz.workflows.pipeline.lane_mode`: vmapped on GPUs, mapped one by one
    on the CPU; or 'pool': ``pool_lanes`` vmapped lanes refilled from the batch's points, default a
    quarter of the batch).  ``devices``: shard over the first that many visible devices (default all).
    The solves run with :func:`qdz.workflows.runtime.blas_threads`' BLAS thread count."""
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
        )


#: On a one-device CPU, solve the next batch beside the current one on a second thread (without
#: warm starts; see _run_sweep).  False: one batch at a time (for timing the difference).
SIDE_BY_SIDE = True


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
) -> SweepReport:
    import jax
    import jax.numpy as jnp

    from qdz.gait.guess import initial_guess
    from qdz.solver import status_name
    from qdz.workflows.pipeline import (
        batch_program,
        batch_shardings,
        lane_mode,
        nlp_for,
        pool_lane_count,
        robot_for,
        solution_of,
        write_solution,
    )

    t_start = time.perf_counter()
    lib = Path(lib)
    mesh = _mesh(devices)
    n_dev = mesh.devices.size
    continuation = cfg.warm_start == "continuation"
    if continuation:  # the parents are solved in the same compiled pool as their children
        if lanes not in ("auto", "pool"):
            raise InputError(
                cfg.file,
                "warm_start",
                cfg.warm_start,
                f"needs pool lanes (--lanes pool), not {lanes!r}",
            )
        lanes = "pool"
    mode = lane_mode(lanes, mesh.devices.flat[0].platform)
    B = batch_size or cfg.batch_size
    if B < 1:
        raise InputError(None, "--batch-size", B, "must be at least 1")
    B = n_dev * math.ceil(B / n_dev)
    if mode == "pool":
        if continuation and pool_lanes is None and mesh.devices.flat[0].platform == "cpu":
            pool_lanes = n_dev  # a CPU gains nothing from vmapped lanes (lane_mode): one per device
        pool_lanes = pool_lane_count(pool_lanes, B, n_dev, "--pool-lanes")
    man = open_library(lib, cfg)
    _clean_leftovers(lib)
    pending = [p for p in man["points"] if p["status"] == PENDING]
    if (
        continuation
    ):  # nearest the seeds first: a point's parents are in its batch or an earlier one
        depth, grid_parents = continuation_parents(cfg.shape, cfg.seed_stride)
        pending.sort(key=lambda p: (depth[p["index"]], p["index"]))
    skipped = len(man["points"]) - len(pending)
    robot = robot_for(cfg.base)
    nlp = nlp_for(cfg.base, robot)
    options = cfg.base.options()
    lanes_sh, repl_sh = batch_shardings(mesh)

    from tqdm.auto import tqdm

    def counts():
        st = [p["status"] for p in man["points"]]
        return sum(s == "SUCCESS" for s in st), sum(s not in ("SUCCESS", PENDING) for s in st)

    bar = tqdm(
        total=len(man["points"]),
        initial=skipped,
        desc=f"sweep {cfg.name}",
        unit="gait",
        dynamic_ncols=True,
        disable=not progress,
    )
    ok, bad = counts()
    bar.set_postfix(converged=ok, failed=bad)
    compile_total = solve_total = 0.0
    done_batches = solved = 0
    say = bar.write if progress else (lambda msg: None)
    host = _host_device()
    chunks = [pending[start : start + B] for start in range(0, len(pending), B)]
    if max_batches is not None:
        chunks = chunks[:max_batches]
    first_batch = len(man["batches"])  # the library's index of chunks[0]

    def prepare(k: int) -> dict:
        """Batch k's specs, guesses, stacked arguments and compiled program (host work)."""
        chunk = chunks[k]
        specs = [cfg.spec_at(p["params"]) for p in chunk]
        z0s = []
        parents = np.full((B, grid_parents.shape[1] if continuation else 1), -1, np.int32)
        with jax.default_device(host):
            position = {p["index"]: b for b, p in enumerate(chunk)}
            for i, (p, s) in enumerate(zip(chunk, specs)):
                z = _neighbour_z(man, lib, p) if cfg.warm_start == "neighbour" else None
                if continuation:
                    z, parents[i] = _continuation_start(
                        man, lib, position, i, grid_parents[p["index"]], B // n_dev
                    )
                if z is None:
                    z = nlp.layout.ravel(initial_guess(nlp, s.params(), s.standing_height))
                z0s.append(np.asarray(z, float))
        pad = B - len(chunk)
        z0 = jnp.asarray(np.stack(z0s + [z0s[-1]] * pad))
        pool_parents = jnp.asarray(parents)
        params = jax.tree.map(
            lambda *a: jnp.stack(list(a) + [a[-1]] * pad), *[s.params() for s in specs]
        )
        opts = options
        if n_dev > 1:  # one device: a plain program (which the program cache can keep)
            z0, params, opts = (
                jax.device_put(z0, lanes_sh),
                jax.device_put(params, lanes_sh),
                jax.device_put(options, repl_sh),
            )
            pool_parents = jax.device_put(pool_parents, lanes_sh)
        k_batch = first_batch + k
        say(f"batch {k_batch}: {len(chunk)} points, {B} lanes: guesses ready, compiling ...")
        program, compile_s = batch_program(
            nlp,
            z0,
            params,
            opts,
            mesh=mesh if n_dev > 1 else None,
            lanes=mode,
            pool_lanes=pool_lanes,
            parent_slots=parents.shape[1],
        )
        args = (z0, params, opts) + ((pool_parents,) if mode == "pool" else ())
        return dict(
            chunk=chunk,
            specs=specs,
            args=args,
            program=program,
            compile_s=compile_s,
            k_batch=k_batch,
        )

    # While the device solves batch k, the host prepares batch k+1 (guesses) and then, once k+1 is
    # dispatched, writes batch k's gaits: on a GPU that host work was 20 % of the wall time
    # (BENCHMARKS.md).  Warm starts need batch k's solutions first, so there it stays serial.
    # The host work runs on the CPU device: on a GPU it would queue behind the solve on the GPU.
    # On a one-device CPU, batch k+1 is solved beside batch k, each call on a thread of its own:
    # XLA's CPU operations are small and mostly run on the calling thread, so two calls use two
    # cores (1.3-1.6x the throughput of one after the other, every lane's arithmetic the same;
    # BENCHMARKS.md, session 24), where two dispatches from one thread would run in turn.  Their
    # solve times then overlap.
    overlap = cfg.warm_start == "none"
    side_by_side = (
        SIDE_BY_SIDE
        and overlap
        and n_dev == 1
        and mesh.devices.flat[0].platform == "cpu"
        and len(chunks) > 1
    )
    runner = (
        ThreadPoolExecutor(max_workers=2, thread_name_prefix="qdz-batch") if side_by_side else None
    )

    def launch(b: dict) -> dict:
        """Dispatch batch b (asynchronously: the call returns before the device is done)."""
        say(
            f"batch {b['k_batch']}: program {b['program'].source} in {b['compile_s']:.1f} s; solving ..."
        )
        b["t0"] = time.perf_counter()
        if runner is None:
            b["out"] = b["program"](*b["args"])
        else:

            def solve():
                out = jax.block_until_ready(b["program"](*b["args"]))
                b["t1"] = time.perf_counter()
                return out

            b["out"] = runner.submit(solve)
        return b

    try:
        current = launch(prepare(0)) if chunks else None
        for k in range(len(chunks)):
            nxt = prepare(k + 1) if overlap and k + 1 < len(chunks) else None
            if nxt is not None and runner is not None:
                nxt = launch(nxt)  # solved beside batch k
            if runner is not None:
                res = current["out"].result()
                solve_s = current["t1"] - current["t0"]
            else:
                res = jax.block_until_ready(current["out"])
                solve_s = time.perf_counter() - current["t0"]
                if nxt is not None:
                    nxt = launch(nxt)
            chunk, specs, compile_s = current["chunk"], current["specs"], current["compile_s"]
            res = jax.tree.map(np.asarray, res)
            say(
                f"batch {current['k_batch']}: solved in {solve_s:.1f} s (slowest lane {int(np.max(res.iterations))} "
                f"iterations, {int(np.sum(res.converged))}/{B} lanes converged); writing gaits ..."
            )
            compile_total += compile_s
            solve_total += solve_s
            for i, (p, s) in enumerate(zip(chunk, specs)):
                stats = dict(
                    status=status_name(res.status[i]),
                    converged=bool(res.converged[i]),
                    iterations=int(res.iterations[i]),
                    max_violation=float(res.max_violation[i]),
                    objective=float(res.objective[i]),
                    stationarity=float(res.stationarity[i]),
                )
                timings = {
                    "compile_s": compile_s,
                    "solve_s": solve_s,
                    "total_s": compile_s + solve_s,
                    "batch_lanes": B,
                    "devices": n_dev,
                }
                with jax.default_device(host):
                    sol = solution_of(
                        s,
                        robot,
                        nlp,
                        res.z[i],
                        "qdz",
                        stats,
                        options,
                        timings,
                        values=(res.eq_values[i], res.ineq_values[i]),
                    )
                rel = _point_dir(p["index"], len(man["points"]))
                buf = io.BytesIO()
                np.save(buf, np.asarray(res.z[i]), allow_pickle=False)
                # A directory here is a killed batch's (the manifest does not list it): replaced.
                write_solution(sol, lib / rel, force=True, extra_files={Z_FILE: buf.getvalue()})
                p.update(
                    status=stats["status"],
                    path=rel,
                    iterations=stats["iterations"],
                    max_violation=stats["max_violation"],
                    objective=stats["objective"],
                    stationarity=stats["stationarity"],
                    peak_torque=float(np.max(np.abs(sol.gait.u))),
                    period=float(sol.gait.period),
                    batch=len(man["batches"]),
                )
            man["batches"].append(
                {
                    "index": len(man["batches"]),
                    "points": [p["index"] for p in chunk],
                    "lanes": B,
                    "devices": n_dev,
                    "backend": mesh.devices.flat[0].platform,
                    "lane_mode": mode,
                    "pool_lanes": pool_lanes if mode == "pool" else None,
                    "compile_s": compile_s,
                    "solve_s": solve_s,
                    "finished": _now(),
                }
            )
            write_json_atomic(lib / MANIFEST, man)  # the commit point of this batch
            done_batches += 1
            solved += len(chunk)
            ok, bad = counts()
            bar.update(len(chunk))
            bar.set_postfix(converged=ok, failed=bad)
            if on_batch is not None:
                on_batch(done_batches)
            current = (
                nxt
                if nxt is not None
                else (launch(prepare(k + 1)) if k + 1 < len(chunks) else None)
            )
    finally:
        if runner is not None:
            runner.shutdown(wait=True, cancel_futures=True)
    bar.close()
    ok, bad = counts()
    return SweepReport(
        solved=solved,
        skipped=skipped,
        converged=ok,
        failed=bad,
        batches=done_batches,
        compile_s=compile_total,
        solve_s=solve_total,
        devices=n_dev,
        lanes=B,
        lane_mode=mode,
        wall_s=time.perf_counter() - t_start,
    )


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
    }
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


def summary_text(lib: str | os.PathLike) -> str:
    s = summary(lib)
    man = read_manifest(lib)
    lines = [
        f"library    {lib}: {s['name']}, {s['points']} points "
        f"({' x '.join(f'{len(v)} {a}' for a, v in s['axes'].items())})"
    ]
    for a, v in s["axes"].items():
        lines.append(f"  {a:12s} {v[0]:g} .. {v[-1]:g} ({len(v)} values)")
    lines.append(
        "status     "
        + ", ".join(f"{k} {v}" for k, v in sorted(s["status"].items(), key=lambda kv: -kv[1]))
    )
    lines.append(
        f"solve      {s['batches']} batches, solve {s['solve_s']:.1f} s, compile {s['compile_s']:.1f} s"
    )
    if "iterations" in s:
        lines.append(
            f"converged  {s['converged']}: iterations median {s['iterations']['median']:.0f}, max "
            f"{s['iterations']['max']}; peak |u| {s['peak_torque']['min']:.1f}..{s['peak_torque']['max']:.1f} N m"
        )
        lc = s["lowest_cost"]
        lines.append(
            f"lowest     cost {lc['objective']:.3e} at "
            + ", ".join(f"{a} {v:g}" for a, v in lc["params"].items())
        )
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
    replayed for as long are skipped unless ``force``).  Returns the library's summary."""
    import concurrent.futures as cf
    import multiprocessing as mp

    from tqdm.auto import tqdm

    if not seconds > 0:
        raise InputError(None, "--seconds", seconds, "must be positive")
    lib = Path(lib)
    man = read_manifest(lib)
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
        # spawn: a fresh interpreter per worker (forking a process that holds XLA's threads is unsafe).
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
    return summary(lib)
