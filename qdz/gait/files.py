"""Gaits as files: composition of an NLP solution into a quadruped gait, and the gait directory
(docs/design.md section 6).

A gait directory holds ``gait.npz`` (numeric arrays, read with ``allow_pickle=False``) and
``gait.json`` (metadata).  The arrays are the quadruped-level trajectory of one step, so a gait can
be replayed without qdz's optimisation code:

==================  ==========  ====================================================================
key                 shape       meaning
==================  ==========  ====================================================================
``t``               (K,)        node times, t[0] = 0, t[-1] = T
``q, dq, ddq``      (K, 18)     quadruped coordinates (docs/design.md section 1), time derivatives
``u``               (K, 12)     joint torques (N m), paper order
``grf``             (K, 4, 3)   world-frame ground reaction force on each toe (N); zero for swing
``stance``          (4,)        True for the toes in stance during the step
``dq_post``         (18,)       post-impact velocity
``impulse``         (4, 3)      impact impulses (N s) on each toe; zero for the lifting toes
``bezier``          (12, M+1)   Bezier coefficients of the 12 joint references, phase s = t / T
``joint_relabel``   (12, 12)    joint block of R: the next step's references: joint_relabel @ B(s)
==================  ==========  ====================================================================

Composition (the end of the paper's Sec. III): the decomposed solution's front-biped trajectory is
mapped to the quadruped by q = C q_f (C stacks E_f^T and the rear biped's ansatz q_r = A q_f of eqs.
12-13), and the quadruped's Bezier coefficients are (C alpha) for the 12 joints; the full-body
formulation's solution is already quadruped-level.

Writes are atomic: a gait is written into a temporary sibling directory that is renamed into place,
so a directory named ``DIR`` is either a whole gait or absent.  An existing gait is never replaced
unless ``force`` is given.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from qdz.errors import InputError

NPZ = "gait.npz"
JSON = "gait.json"
#: Keys of gait.npz and their shapes; strings name sizes that must agree across keys.
ARRAYS = {
    "t": ("K",),
    "q": ("K", 18),
    "dq": ("K", 18),
    "ddq": ("K", 18),
    "u": ("K", 12),
    "grf": ("K", 4, 3),
    "stance": (4,),
    "dq_post": (18,),
    "impulse": (4, 3),
    "bezier": (12, "M1"),
    "joint_relabel": (12, 12),
}
#: Keys gait.json must have (what replay and validate read).
METADATA = ("qdz_version", "joint_names", "actuator_names", "robot", "spec")
#: Keys of gait.json's ``robot`` entry.
ROBOT_KEYS = ("name", "config", "asset", "asset_sha256")


@dataclasses.dataclass(frozen=True, eq=False)
class Gait:
    """One step of a quadruped gait (arrays as in the module docstring) and its metadata.

    Attributes:
      t: (K,) node times.  q, dq, ddq: (K, 18).  u: (K, 12).  grf: (K, 4, 3).  stance: (4,) bool.
      dq_post: (18,).  impulse: (4, 3).  bezier: (12, M + 1).  joint_relabel: (12, 12).
      metadata: the contents of gait.json (a dict).
    """

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    u: np.ndarray
    grf: np.ndarray
    stance: np.ndarray
    dq_post: np.ndarray
    impulse: np.ndarray
    bezier: np.ndarray
    joint_relabel: np.ndarray
    metadata: dict = dataclasses.field(default_factory=dict)

    @property
    def period(self) -> float:
        """T, the step duration (s)."""
        return float(self.t[-1])

    @property
    def frequency(self) -> float:
        """Gait-cycle frequency 1 / (2 T) in Hz (a cycle is two steps; :mod:`qdz.gait.spec`)."""
        from qdz.gait.spec import STEPS_PER_CYCLE

        return 1.0 / (STEPS_PER_CYCLE * self.period)

    @property
    def speed(self) -> float:
        """Average forward speed over the step, (x(T) - x(0)) / T (m/s)."""
        return float((self.q[-1, 0] - self.q[0, 0]) / self.period)

    @property
    def solver_options(self) -> dict:
        """The solver options the gait was solved with (gait.json's ``solver.options``: the
        tolerances it was held to among them); empty when none are recorded."""
        return dict((self.metadata.get("solver") or {}).get("options") or {})

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: getattr(self, k) for k in ARRAYS}

    def _steps(self, time):
        """(time within its step (...), odd-step mask (..., 1)) for times of the periodic gait."""
        time = np.asarray(time, float)
        k = np.floor(time / self.period + 1e-12)
        return np.clip(time - k * self.period, 0.0, self.period), (k.astype(int) % 2 == 1)[
            ..., None
        ]

    def reference(self, time) -> tuple[np.ndarray, np.ndarray]:
        """Joint references (theta_d, theta_d') at times ``time`` (scalar or (n,)) of the periodic
        gait: step k = floor(t / T) uses ``joint_relabel^k @ B(s)``, s = t / T - k (the switch at
        t = T of the paper's Sec. IV).  Returns two arrays (..., 12)."""
        tau, odd = self._steps(time)
        b, db = bezier_values(self.bezier, tau / self.period)
        db = db / self.period
        Rj = self.joint_relabel
        return np.where(odd, b @ Rj.T, b), np.where(odd, db @ Rj.T, db)

    def planned_torque(self, time) -> np.ndarray:
        """Planned torques (..., 12) at times ``time`` of the periodic gait, linear between the
        nodes, relabeled on odd steps like :meth:`reference` (torques are conjugate to the joints).
        """
        tau, odd = self._steps(time)
        u = np.stack([np.interp(tau, self.t, self.u[:, j]) for j in range(12)], axis=-1)
        return np.where(odd, u @ self.joint_relabel.T, u)

    def replace(self, **changes) -> Gait:
        return dataclasses.replace(self, **changes)


def bezier_values(coeffs: np.ndarray, s) -> tuple[np.ndarray, np.ndarray]:
    """B(s) and dB/ds, each (..., n_out), of Bezier coefficients (n_out, M + 1) at phases s (...).

    NumPy twin of :func:`qdz.gait.bezier.evaluate_with_derivatives` for the replay loop (one call
    per simulation step, where dispatching to JAX would dominate); tested against it."""
    coeffs = np.asarray(coeffs, float)
    M = coeffs.shape[-1] - 1
    s = np.asarray(s, float)[..., None]
    k = np.arange(M + 1)
    b = np.array([math.comb(M, i) for i in k]) * s**k * (1.0 - s) ** (M - k)
    k1 = np.arange(M)
    b1 = np.array([math.comb(M - 1, i) for i in k1]) * s**k1 * (1.0 - s) ** (M - 1 - k1)
    return b @ coeffs.T, b1 @ (M * np.diff(coeffs, axis=-1)).T


# --------------------------------------------------------------------------------------------
# Composition
# --------------------------------------------------------------------------------------------
def compose(nlp, z, params, metadata: dict | None = None) -> Gait:
    """The quadruped gait of an NLP solution z (either formulation); see the module docstring."""
    from qdz.gait.nlp import STANCE, SWING

    v = nlp.layout.unravel(z)
    fv = nlp.to_full(v)
    T = float(v.T)
    K = nlp.n_nodes
    grf = np.zeros((K, 4, 3))
    impulse = np.zeros((4, 3))
    for k, toe in enumerate(STANCE):
        grf[:, toe] = np.asarray(v.lam[:, k])
    for k, toe in enumerate(SWING):
        impulse[toe] = np.asarray(v.Lambda[k])
    stance = np.zeros(4, bool)
    stance[list(STANCE)] = True
    return Gait(
        t=np.asarray(nlp.phases) * T,
        q=np.asarray(fv.q, float),
        dq=np.asarray(fv.dq, float),
        ddq=np.asarray(fv.ddq, float),
        u=np.asarray(fv.u, float),
        grf=grf,
        stance=stance,
        dq_post=np.asarray(fv.dq_plus, float),
        impulse=impulse,
        bezier=np.asarray(fv.alpha, float),
        joint_relabel=np.asarray(nlp.robot.joint_relabel, float),
        metadata=dict(metadata or {}),
    )


# --------------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------------
def save_gait(
    directory: str | os.PathLike,
    gait: Gait,
    *,
    force: bool = False,
    extra_files: dict[str, bytes] | None = None,
) -> Path:
    """Write ``gait`` to ``directory`` atomically (see the module docstring).

    ``extra_files`` maps further file names (e.g. ``diagnostics.json``) to their bytes.  An
    existing ``directory`` is an :class:`InputError` unless ``force``; with ``force`` it is replaced
    only once the new gait is complete."""
    directory = Path(directory)
    if directory.exists() and not force:
        raise InputError(
            directory, None, None, "already exists; pass --force (force=True) to replace it"
        )
    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{directory.name}.", dir=directory.parent))
    try:
        _check_arrays(directory / NPZ, gait.arrays())
        with open(tmp / NPZ, "wb") as fh:
            np.savez(fh, **gait.arrays())
            fh.flush()
            os.fsync(fh.fileno())
        files = {
            JSON: (json.dumps(_jsonable(gait.metadata), indent=2, allow_nan=True) + "\n").encode()
        }
        files.update(extra_files or {})
        for name, data in files.items():
            with open(tmp / name, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
        if directory.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{directory.name}.old.", dir=directory.parent))
            os.rename(directory, old / "gait")
            os.rename(tmp, directory)
            shutil.rmtree(old)
        else:
            os.rename(tmp, directory)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return directory


def load_gait(directory: str | os.PathLike) -> Gait:
    """Read a gait directory, checking every array's presence, shape, dtype and finiteness and the
    metadata's required keys; any problem is one :class:`InputError` naming the file and key."""
    directory = Path(directory)
    if not directory.is_dir():
        raise InputError(
            directory, None, None, "not a gait directory" if directory.exists() else "not found"
        )
    npz, js = directory / NPZ, directory / JSON
    for f in (npz, js):
        if not f.is_file():
            raise InputError(
                f, None, None, "missing: a gait directory holds gait.npz and gait.json"
            )
    try:
        with np.load(npz, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except ValueError as exc:  # object arrays (pickles) are refused here
        raise InputError(npz, None, None, f"cannot be read without pickle: {exc}") from None
    except Exception as exc:  # noqa: BLE001  (zip and format errors have many types)
        raise InputError(
            npz, None, None, f"not a readable .npz file ({type(exc).__name__}: {exc})"
        ) from None
    _check_arrays(npz, arrays)
    try:
        meta = json.loads(js.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(js, None, None, f"not valid JSON: {exc}") from None
    if not isinstance(meta, dict):
        raise InputError(js, None, type(meta).__name__, "the top level must be an object")
    for key in METADATA:
        if key not in meta:
            raise InputError(js, key, None, "missing")
    for key in ("joint_names", "actuator_names"):
        names = meta[key]
        if not (
            isinstance(names, list) and len(names) == 12 and all(isinstance(n, str) for n in names)
        ):
            raise InputError(js, key, names, "must be a list of 12 names (paper order)")
    robot = meta["robot"]
    if not isinstance(robot, dict):
        raise InputError(js, "robot", robot, "must be an object")
    for key in ROBOT_KEYS:
        if key not in robot:
            raise InputError(js, f"robot.{key}", None, "missing")
    if not isinstance(meta["spec"], dict):
        raise InputError(js, "spec", meta["spec"], "must be an object")
    return Gait(**{k: arrays[k] for k in ARRAYS}, metadata=meta)


def _check_arrays(file: Path, arrays: dict[str, np.ndarray]) -> None:
    sizes: dict[str, int] = {}
    for key, shape in ARRAYS.items():
        if key not in arrays:
            raise InputError(file, key, None, "missing array")
        a = np.asarray(arrays[key])
        if len(a.shape) != len(shape):
            raise InputError(
                file, key, list(a.shape), f"wrong shape: expected {_shape_text(shape)}"
            )
        for dim, want in zip(a.shape, shape):
            if isinstance(want, str):
                want = sizes.setdefault(want, dim)
            if dim != want:
                raise InputError(
                    file, key, list(a.shape), f"wrong shape: expected {_shape_text(shape, sizes)}"
                )
        if key == "stance":
            if a.dtype != bool:
                raise InputError(file, key, str(a.dtype), "must be a boolean array")
        elif not np.issubdtype(a.dtype, np.floating):
            raise InputError(file, key, str(a.dtype), "must be a floating-point array")
        elif not np.all(np.isfinite(a)):
            bad = np.argwhere(~np.isfinite(a))[0].tolist()
            raise InputError(file, key, bad, "non-finite value at this index")
    if sizes["K"] < 3:
        raise InputError(file, "t", sizes["K"], "a gait needs at least 3 nodes")
    t = np.asarray(arrays["t"])
    if t[0] != 0.0 or not np.all(np.diff(t) > 0):
        raise InputError(file, "t", t.tolist()[:4], "node times must start at 0 and increase")


def _shape_text(shape, sizes=None) -> str:
    sizes = sizes or {}
    return (
        "("
        + ", ".join(str(sizes.get(d, d)) for d in shape)
        + ("," if len(shape) == 1 else "")
        + ")"
    )


def _jsonable(x: Any):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, Path):
        return os.fspath(x)
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else str(v)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x
