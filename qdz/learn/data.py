"""A gait library read into arrays, its normalisation and its PCA basis.

A library (``qdz sweep``) holds, for every converged point, the gait directory's ``gait.json`` (the
spec's numbers, the robot's asset hash, the NLP's static choices), ``z.npy`` (the NLP's solution
vector) and ``multipliers.npz`` (the solver's final multipliers; learned too when every point has
them, for a warm start). :func:`read_library` turns the converged points into a :class:`Dataset`:
spec features (n, F) from :data:`FEATURES`, solution vectors (n, size) and the grid indices.

The network's outputs are coordinates in a PCA basis of the library's z (:class:`Basis`): z is
centred on the library's mean and divided entry by entry by its spread, and the leading right
singular vectors keep all but :data:`PCA_DROP` of the variance.  z has 721 entries for the
11-node decomposed NLP (Bezier degree 5) and a library of n points spans at most n - 1 directions
about its mean, so the network learns a handful of smooth functions, not 721.
"""

from __future__ import annotations

import dataclasses
import json
import math
import operator
import weakref
from pathlib import Path

import numpy as np

from qdz.errors import InputError

#: Spec numbers a model may take as inputs (fields of :class:`qdz.gait.spec.GaitSpec`, stance width
#: resolved for the robot).  Those constant over the library are recorded and checked, not fed.
FEATURES = (
    "period_min",
    "period_max",
    "clearance_min",
    "clearance_max",
    "speed",
    "torque_limit",
    "friction",
    "stance_width",
    "torque_weight",
    "swing_weight",
    "tangential_weight",
)
#: Features a library's gait.json may lack, with the value its gaits were solved with: the cost's
#: swing and tangential terms came after the first libraries, which were solved without them.
ABSENT = {"swing_weight": 0.0, "tangential_weight": 0.0}
#: A feature varies over the library when its range exceeds this fraction of its largest |value|
#: (float64 round-off of values written through JSON is ~1e-16 relative; 1e-9 is far above it and
#: far below any grid step worth learning).
CONSTANT_RTOL = 1e-9
#: Entries of z whose spread over the library is below this are constants: the centred values are
#: 0 there whatever the scale, so scale 1 only avoids dividing by 0.
SPREAD_FLOOR = 1e-12
#: Variance fraction the PCA basis may drop: 1e-10 keeps z to ~1e-5 of its spread (sqrt), below the
#: network's own held-out error (measured 1e-2 to 0.18 of the spread), so the basis never limits
#: the prediction.
PCA_DROP = 1e-10


@dataclasses.dataclass(frozen=True)
class Dataset:
    """Converged library points as arrays.

    Attributes:
      features: (n, F) spec numbers, :data:`FEATURES` order.  z: (n, size) float64 solutions.
      grid_index: (n, A) int grid indices (A axes).  shape: (A,) the grid's shape.
      info: JSON-ready facts shared by every point: robot {name, config, asset_sha256}, nlp
        {formulation, nodes, bezier_degree, variables, and with multipliers ``multipliers``:
        [m_e, m_i + 2 n]}, and the library's path.
      multipliers: (n, m_e + m_i + 2 n) float64, each point's equality then inequality-and-bound
        multipliers (the library's ``multipliers.npz``), or None when a point lacks them.
      penalty: (n,) each point's final penalty (the manifest's), or None.
    """

    features: np.ndarray
    z: np.ndarray
    grid_index: np.ndarray
    shape: tuple[int, ...]
    info: dict
    multipliers: np.ndarray | None = None
    penalty: np.ndarray | None = None

    def __post_init__(self):
        n = len(self.z)
        rows = {"features": len(self.features), "grid_index": len(self.grid_index)}
        rows |= {
            k: len(getattr(self, k))
            for k in ("multipliers", "penalty")
            if getattr(self, k) is not None
        }
        if any(r != n for r in rows.values()):
            raise ValueError(f"a Dataset's arrays must have z's {n} rows; got {rows}")

    @property
    def targets(self) -> np.ndarray:
        """(n, size [+ m]) what a model learns: z, then the multipliers when there are any."""
        if self.multipliers is None:
            return self.z
        return np.concatenate([self.z, self.multipliers], axis=1)

    @property
    def blocks(self) -> tuple[int, ...]:
        """The sizes of the targets' blocks: (size,) or (size, m)."""
        size = self.z.shape[1]
        return (size,) if self.multipliers is None else (size, self.multipliers.shape[1])


def spec_features(spec, robot=None) -> np.ndarray:
    """(F,) the :data:`FEATURES` of a :class:`~qdz.gait.spec.GaitSpec`."""
    values = {f: getattr(spec, f) for f in FEATURES if f != "stance_width"}
    values["stance_width"] = _stance_width(spec, robot)
    return np.array([float(values[f]) for f in FEATURES])


def spec_matrix(specs, robot=None) -> np.ndarray:
    """(B, F) the :data:`FEATURES` of a sequence of specs, as :func:`spec_features` row by row:
    one attribute getter a spec, a stance width left to ``robot`` resolved once for all."""
    get = operator.attrgetter(*FEATURES)
    rows = [get(s) for s in specs]
    w = FEATURES.index("stance_width")
    for i, r in enumerate(rows):
        if r[w] is None:
            rows[i] = r[:w] + (_stance_width(specs[i], robot),) + r[w + 1 :]
    return np.array(rows, np.float64).reshape(len(rows), len(FEATURES))


#: id(robot) -> (a weak reference to it, its default stance width): the width is computed from
#: the robot's model (0.75 ms, :func:`qdz.gait.spec.default_stance_width`), 25 times the network's
#: call for one spec, so once per robot object.
_WIDTHS: dict[int, tuple[weakref.ref, float]] = {}


def _stance_width(spec, robot) -> float:
    """``spec.resolved_stance_width(robot)``, the robot's default cached per robot object."""
    if spec.stance_width is not None:
        return float(spec.stance_width)
    if robot is None:
        return float(spec.resolved_stance_width(robot))
    hit = _WIDTHS.get(id(robot))
    if hit is None or hit[0]() is not robot:
        hit = (weakref.ref(robot), float(spec.resolved_stance_width(robot)))
        _WIDTHS[id(robot)] = hit
    return hit[1]


def read_library(lib: str | Path) -> Dataset:
    """The converged points of library ``lib``; an :class:`InputError` when it has none, or when
    its points disagree on the robot or the NLP."""
    from qdz.workflows.library import Z_FILE, read_manifest

    lib = Path(lib)
    man = read_manifest(lib)
    feats, zs, idx, info, mults, penalties = [], [], [], None, [], []
    for p in man["points"]:
        if p.get("status") != "SUCCESS" or not p.get("path"):
            continue
        gdir = lib / p["path"]
        meta = _read_json(gdir / "gait.json")
        try:
            z = np.load(gdir / Z_FILE, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise InputError(gdir / Z_FILE, None, None, f"not readable: {exc}") from None
        mults.append(_read_multipliers(gdir))
        penalties.append(float(p.get("penalty", math.nan)))
        point_info = {
            "robot": {k: meta["robot"][k] for k in ("name", "config", "asset_sha256")},
            "nlp": {k: meta["nlp"][k] for k in ("formulation", "nodes", "bezier_degree")}
            | {"variables": int(z.size)},
        }
        if info is None:
            info = point_info
        elif point_info != info:
            raise InputError(gdir, "robot/nlp", point_info, f"differs from the library's {info}")
        if z.shape != (info["nlp"]["variables"],) or not np.all(np.isfinite(z)):
            raise InputError(gdir / Z_FILE, None, list(z.shape), "not a finite (size,) vector")
        spec = meta["spec"]
        feats.append([float(spec[f] if f in spec else ABSENT[f]) for f in FEATURES])
        zs.append(np.asarray(z, np.float64))
        idx.append(p["grid_index"])
    if not zs:
        raise InputError(lib / "manifest.json", "points", None, "no converged point to learn from")
    shape = tuple(len(v) for v in man["axes"].values()) if isinstance(man["axes"], dict) else ()
    info["library"] = str(lib)
    multipliers = None
    # Multipliers are learned only when every point has them, all of one size (a library
    # solved before they were stored has none).
    if all(m is not None for m in mults) and len({(a.size, b.size) for a, b in mults}) == 1:
        multipliers = np.stack([np.concatenate(m) for m in mults])
        info["nlp"]["multipliers"] = [int(mults[0][0].size), int(mults[0][1].size)]
    penalty = np.array(penalties)
    return Dataset(
        np.array(feats),
        np.stack(zs),
        np.array(idx, int),
        shape,
        info,
        multipliers,
        None if np.all(np.isnan(penalty)) else penalty,
    )


def _read_multipliers(gdir: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """(eq, ineq) of a point's ``multipliers.npz``, or None without one; a damaged or non-finite
    file is an :class:`InputError`."""
    from qdz.workflows.library import MULTIPLIERS_FILE

    file = gdir / MULTIPLIERS_FILE
    if not file.is_file():
        return None
    try:
        with np.load(file, allow_pickle=False) as npz:
            eq, ineq = (np.asarray(npz[k], np.float64) for k in ("eq", "ineq"))
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(file, None, None, f"not readable: {exc}") from None
    if (
        eq.ndim != 1
        or ineq.ndim != 1
        or not (np.all(np.isfinite(eq)) and np.all(np.isfinite(ineq)))
    ):
        raise InputError(file, None, None, "not two finite vectors eq and ineq")
    return eq, ineq


def _read_json(file: Path) -> dict:
    try:
        return json.loads(file.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(file, None, None, f"not readable JSON: {exc}") from None


def split_points(grid_index: np.ndarray, fraction: float, seed: int) -> np.ndarray:
    """(n,) bool: the validation points, ``fraction`` of all drawn (seeded) among the points
    inside the grid (no index at an axis's end), so validation measures interpolation."""
    grid_index = np.asarray(grid_index)
    n = len(grid_index)
    lo, hi = grid_index.min(axis=0), grid_index.max(axis=0)
    inner = np.flatnonzero(np.all((grid_index > lo) & (grid_index < hi), axis=1))
    k = min(len(inner), max(1, round(fraction * n))) if n >= 4 else 0
    val = np.zeros(n, bool)
    val[np.random.default_rng(seed).choice(inner, size=k, replace=False)] = True
    return val


@dataclasses.dataclass(frozen=True)
class Normaliser:
    """Spec features to network inputs in [-1, 1] over the trained range.

    Attributes: lo, hi: (F,) trained ranges.  varying: (F,) bool, the features fed."""

    lo: np.ndarray
    hi: np.ndarray
    varying: np.ndarray

    @classmethod
    def fit(cls, features: np.ndarray) -> Normaliser:
        lo, hi = features.min(axis=0), features.max(axis=0)
        size = np.maximum(np.abs(lo), np.abs(hi))
        return cls(lo, hi, (hi - lo) > CONSTANT_RTOL * np.maximum(size, 1e-300))

    def __call__(self, features: np.ndarray) -> np.ndarray:
        f = np.asarray(features, np.float64)[..., self.varying]
        lo, hi = self.lo[self.varying], self.hi[self.varying]
        return 2.0 * (f - lo) / (hi - lo) - 1.0

    def outside(self, features: np.ndarray) -> list[str]:
        """Names of the features of one spec (F,) outside the trained range."""
        f = np.asarray(features, np.float64)
        tol = CONSTANT_RTOL * np.maximum(np.maximum(np.abs(self.lo), np.abs(self.hi)), 1e-300)
        bad = (f < self.lo - tol) | (f > self.hi + tol)
        return [
            f"{name} {v:g} (trained {a:g}..{b:g})"
            for name, v, a, b, out in zip(FEATURES, f, self.lo, self.hi, bad)
            if out
        ]


@dataclasses.dataclass(frozen=True)
class Basis:
    """z = mean + scale * (c @ components) with c = coords * sigma (float64 throughout).

    Attributes: mean, scale: (size,).  components: (k, size) orthonormal rows.  sigma: (k,) the
    coordinates' spreads over the library (the network predicts coords = c / sigma, each of
    spread ~1)."""

    mean: np.ndarray
    scale: np.ndarray
    components: np.ndarray
    sigma: np.ndarray

    @classmethod
    def fit(cls, z: np.ndarray, drop: float = PCA_DROP, blocks: tuple[int, ...] = ()) -> Basis:
        """The basis of the rows of z (n, size).  ``blocks``: the sizes of z's blocks (z, then
        the multipliers); with more than one, each block's scale is multiplied by the square root
        of its varying entries, so that every block carries the same total variance and the loss
        (:attr:`weights`) weighs the solution and its multipliers alike, whatever their sizes
        (721 and ~2,900 entries at K = 11)."""
        mean = z.mean(axis=0)
        spread = z.std(axis=0)
        scale = np.where(spread > SPREAD_FLOOR, spread, 1.0)
        if len(blocks) > 1:
            for part in np.split(np.arange(z.shape[1]), np.cumsum(blocks)[:-1]):
                scale[part] *= math.sqrt(max(1, int(np.sum(spread[part] > SPREAD_FLOOR))))
        x = (z - mean) / scale
        _, s, vt = np.linalg.svd(x, full_matrices=False)
        var = s**2
        if var.sum() == 0.0:
            k = 1
        else:
            kept = np.cumsum(var) / var.sum()
            k = int(np.searchsorted(kept, 1.0 - drop) + 1)
        k = max(1, min(k, len(s)))
        sigma = s[:k] / math.sqrt(len(z))
        return cls(mean, scale, vt[:k], np.where(sigma > 0, sigma, 1.0))

    def coords(self, z: np.ndarray) -> np.ndarray:
        return ((z - self.mean) / self.scale) @ self.components.T / self.sigma

    def z(self, coords: np.ndarray) -> np.ndarray:
        c = np.asarray(coords, np.float64) * self.sigma
        return self.mean + self.scale * (c @ self.components)

    @property
    def weights(self) -> np.ndarray:
        """(k,) each coordinate's share of the variance: the loss weighs its error by it, so the
        loss is the mean squared error of the scaled z (as a fraction of its total variance)."""
        v = self.sigma**2
        return v / v.sum()
