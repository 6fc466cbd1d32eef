"""The model directory: weights through flax's msgpack serialisation, a JSON meta file, a plot.

``MODEL_DIR`` holds

* ``weights.msgpack``: :func:`flax.serialization.msgpack_serialize` of {params, normaliser, basis}
  (arrays only; no pickle: msgpack has no code objects);
* ``model.json``: the format, the robot (name, config, asset sha256), the NLP's static choices
  (formulation, nodes, Bezier degree, z's size, and the multipliers' sizes when the model
  predicts them), the network, the features' trained ranges, the training config and history
  (with the library's median final penalty, a warm start's), the validation error, and the
  weights file's sha256;
* ``loss.png``: the training and validation loss curves.

:func:`load_model` checks every one of these; :meth:`LearnedModel.check` refuses another robot
(asset sha256) or NLP; each failure is one :class:`~qdz.errors.InputError`.  A spec outside the
trained range is predicted with a :class:`OutsideRangeWarning`.  Writes are atomic (a temporary
sibling directory renamed into place).
"""

from __future__ import annotations

import dataclasses
import datetime
import functools
import hashlib
import json
import os
import shutil
import tempfile
import warnings
from pathlib import Path

import numpy as np

from qdz.errors import InputError
from qdz.learn.data import (
    CONSTANT_RTOL,
    FEATURES,
    Basis,
    Normaliser,
    spec_features,
    spec_matrix,
)

FORMAT = "qdz-learned-start"
#: 2: the features include swing_weight and tangential_weight (version 1's models have 9).
#: 3: the network may predict the multipliers too (``nlp.multipliers``, ``training.penalty``).
FORMAT_VERSION = 3
#: The versions :func:`load_model` reads: a version 2 model predicts z alone.
READ_VERSIONS = (2, 3)
META = "model.json"
WEIGHTS = "weights.msgpack"
PLOT = "loss.png"
_META_KEYS = ("format", "version", "robot", "nlp", "network", "features", "weights")
#: Specs outside the trained range a batch's warning names (a sweep's batch may have 1,024).
WARN_NAMED = 3


class OutsideRangeWarning(UserWarning):
    """A spec outside the range a model was trained on: its prediction is an extrapolation."""


@dataclasses.dataclass(frozen=True, eq=False)
class LearnedModel:
    """A loaded model directory.  meta: model.json; params: the network's (float32) parameters."""

    directory: Path
    meta: dict
    params: dict
    normaliser: Normaliser
    basis: Basis

    def check(self, robot, nlp) -> None:
        """Refuse (one :class:`InputError`) a robot or NLP other than the model's."""
        file = self.directory / META
        want = self.meta["robot"]["asset_sha256"]
        if robot.asset_hash != want:
            raise InputError(
                file,
                "robot.asset_sha256",
                want[:16],
                f"the model was trained for another robot asset (this one's is "
                f"{robot.asset_hash[:16]}, {robot.config.asset})",
            )
        have = {
            "formulation": nlp.formulation.name,
            "nodes": nlp.n_nodes,
            "bezier_degree": nlp.degree,
            "variables": nlp.layout.size,
        }
        if self.multiplier_sizes is not None and hasattr(nlp, "cold_warm_start"):
            cold = nlp.cold_warm_start()
            have["multipliers"] = [int(cold.lam.shape[-1]), int(cold.nu.shape[-1])]
        for key, value in have.items():
            if self.meta["nlp"][key] != value:
                raise InputError(
                    file,
                    f"nlp.{key}",
                    self.meta["nlp"][key],
                    f"the model was trained for another NLP (the spec's {key} is {value})",
                )

    @functools.cached_property
    def _parts(self) -> dict[str, tuple]:
        """The arguments of :func:`qdz.learn.model.network_z` for z's columns of the basis and,
        with multipliers, for theirs: two programs of fixed column counts, so that z is the same
        to the bit whether or not the multipliers are wanted (XLA's float32 product rounds a
        column by the product's width: 1e-4 apart, measured), and a start or a predicted gait
        pays for z's 721 columns alone, not for 2,990 (1,024 specs: ~2 ms against ~11 ms at
        K = 11; BENCHMARKS.md section 10)."""
        from qdz.learn.train import network_constants

        size, b = int(self.meta["nlp"]["variables"]), self.basis
        cuts = {"z": slice(0, size)}
        if self.multiplier_sizes is not None:
            cuts["multipliers"] = slice(size, None)
        return {
            name: network_constants(
                self.params, Basis(b.mean[c], b.scale[c], b.components[:, c], b.sigma)
            )
            for name, c in cuts.items()
        }

    @property
    def multiplier_sizes(self) -> tuple[int, int] | None:
        """(m_e, m_i + 2 n) of the multipliers the model predicts besides z, or None."""
        sizes = self.meta["nlp"].get("multipliers")
        return None if sizes is None else (int(sizes[0]), int(sizes[1]))

    def predict(self, features, part: str = "z") -> np.ndarray:
        """(n, size) float64 z of spec features (n, F) or (F,) (``part='multipliers'``: the
        (n, m_e + m_i + 2 n) multipliers of a model that has them); one call of the compiled
        :func:`qdz.learn.model.network_z` (:func:`qdz.learn.train.run_network`)."""
        from qdz.learn.train import run_network

        hidden = self.meta["network"]["hidden"]
        return run_network(self._parts[part], hidden, self.normaliser, features)

    def warm_starts(self, specs, robot=None):
        """(z (B, size), :class:`qdz.solver.WarmStart` with a leading axis B, or None) for a
        sequence of specs: the predicted multipliers (inequality ones clipped at 0), the
        penalty the library's solves ended with (:data:`qdz.workflows.tangent_starts.
        PENALTY_FLOOR` at least) and the warm first inner tolerance; None for a model without
        multipliers.  Two network calls (z, then the multipliers: :attr:`_parts`), one warning
        for the specs outside the trained range."""
        from qdz.solver import WarmStart
        from qdz.solver.types import NO_INNER_CAP, WARM_OMEGA
        from qdz.workflows.tangent_starts import PENALTY_FLOOR

        f = spec_matrix(specs, robot)
        self.warn_outside(specs, f)
        z = self.predict(f)
        if self.multiplier_sizes is None:
            return z, None
        m_e, _ = self.multiplier_sizes
        m = self.predict(f, "multipliers")
        mu = max(float(self.meta["training"].get("penalty") or 0.0), PENALTY_FLOOR)
        warm = WarmStart(
            lam=m[:, :m_e],
            nu=np.maximum(m[:, m_e:], 0.0),
            mu=np.full(len(z), mu),
            omega=np.full(len(z), WARM_OMEGA),
            max_inner=np.full(len(z), NO_INNER_CAP, np.int32),
        )
        return z, warm

    def outside(self, features: np.ndarray) -> np.ndarray:
        """(n,) bool: the rows of features (n, F) with a feature outside the trained range."""
        f = np.atleast_2d(np.asarray(features, np.float64))
        n = self.normaliser
        tol = CONSTANT_RTOL * np.maximum(np.maximum(np.abs(n.lo), np.abs(n.hi)), 1e-300)
        return np.any((f < n.lo - tol) | (f > n.hi + tol), axis=1)

    def warn_outside(self, specs, features: np.ndarray, stacklevel: int = 3) -> None:
        """One :class:`OutsideRangeWarning` for the specs (rows of ``features``) outside the
        trained range, naming the first :data:`WARN_NAMED` of them and their features."""
        out = np.flatnonzero(self.outside(features))
        if out.size == 0:
            return
        named = [
            f"{specs[i].name} ({'; '.join(self.normaliser.outside(features[i]))})"
            for i in out[:WARN_NAMED]
        ]
        more = f", and {out.size - WARN_NAMED} more" if out.size > WARN_NAMED else ""
        count = "" if len(specs) == 1 else f"{out.size} of {len(specs)} specs "
        warnings.warn(
            f"{count}outside the range of {self.directory}: {', '.join(named)}{more}:"
            " the prediction extrapolates",
            OutsideRangeWarning,
            stacklevel=stacklevel,
        )

    def start(self, spec, robot=None) -> np.ndarray:
        """(size,) float64 z for ``spec``, warning when the spec is outside the trained range."""
        f = spec_features(spec, robot)[None]
        self.warn_outside([spec], f)
        return self.predict(f)[0]

    def starts(self, specs, robot=None) -> np.ndarray:
        """(B, size) float64 z for a sequence of specs: one network call (:meth:`predict`), the
        features vectorised (:func:`qdz.learn.data.spec_matrix`); one warning for the specs
        outside the trained range."""
        f = spec_matrix(specs, robot)
        self.warn_outside(specs, f)
        return self.predict(f)


def save_model(trained, directory: str | os.PathLike, *, force: bool = False) -> Path:
    """Write a :class:`qdz.learn.train.Trained` to ``directory`` (atomic; an existing one is
    replaced only with ``force``)."""
    from flax import serialization

    from qdz.workflows.programs import QDZ_VERSION

    directory = Path(directory)
    if directory.exists() and not force:
        raise InputError(directory, None, None, "already exists; pass --force to replace it")
    n, b = trained.normaliser, trained.basis
    state = {
        "params": trained.params,
        "normaliser": {"lo": n.lo, "hi": n.hi, "varying": n.varying.astype(np.uint8)},
        "basis": {"mean": b.mean, "scale": b.scale, "components": b.components, "sigma": b.sigma},
    }
    blob = serialization.msgpack_serialize(serialization.to_state_dict(state))
    cfg = trained.config
    meta = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "qdz_version": QDZ_VERSION,
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "robot": trained.info["robot"],
        "nlp": trained.info["nlp"],
        "library": trained.info.get("library"),
        "network": {
            "kind": "mlp",
            "activation": "tanh",
            "dtype": "float32",
            "hidden": list(cfg.hidden),
            "inputs": int(n.varying.sum()),
            "outputs": int(b.sigma.size),
        },
        "features": {
            "names": list(FEATURES),
            "min": n.lo.tolist(),
            "max": n.hi.tolist(),
            "varying": n.varying.tolist(),
        },
        "training": {
            **dataclasses.asdict(cfg),
            "points": int(trained.validation.size),
            "penalty": trained.info.get("penalty"),
            "validation_points": int(trained.validation.sum()),
            "best_step": trained.best_step,
            "train_s": trained.train_s,
            "history": trained.history,
        },
        "validation": trained.metrics,
        "weights": {"file": WEIGHTS, "sha256": hashlib.sha256(blob).hexdigest()},
    }
    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{directory.name}.", dir=directory.parent))
    try:
        (tmp / WEIGHTS).write_bytes(blob)
        text = json.dumps(meta, indent=1, allow_nan=True)
        (tmp / META).write_text(text + "\n")
        plot_history(trained.history, tmp / PLOT)
        if directory.exists():
            shutil.rmtree(directory)
        os.rename(tmp, directory)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return directory


def plot_history(history: dict, path: Path) -> None:
    """The loss curves (log scale) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.semilogy(history["step"], history["train"], label="train")
    if np.any(np.isfinite(history["validation"])):
        ax.semilogy(history["step"], history["validation"], label="validation (held-out points)")
    ax.set_xlabel("step")
    ax.set_ylabel("MSE of scaled z / its variance")
    ax.legend()
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)


def load_model(directory: str | os.PathLike) -> LearnedModel:
    """Read and check a model directory (see the module docstring); cached per process by path
    and the files' modification times."""
    directory = Path(directory)
    stamps = tuple(
        (directory / f).stat().st_mtime_ns if (directory / f).is_file() else None
        for f in (META, WEIGHTS)
    )
    return _load(os.fspath(directory), stamps)


@functools.lru_cache(maxsize=8)
def _load(directory: str, stamps) -> LearnedModel:
    from flax import serialization

    directory = Path(directory)
    meta_file, weights_file = directory / META, directory / WEIGHTS
    if not directory.is_dir():
        what = "not a model directory (qdz learn writes one)" if directory.exists() else "not found"
        raise InputError(directory, None, None, what)
    meta = _read_meta(meta_file)
    if not weights_file.is_file():
        raise InputError(weights_file, None, None, "missing: a model directory holds it")
    blob = weights_file.read_bytes()
    if hashlib.sha256(blob).hexdigest() != meta["weights"].get("sha256"):
        raise InputError(weights_file, None, None, f"damaged: its sha256 is not the one in {META}")
    try:
        state = serialization.msgpack_restore(blob)
        params = state["params"]
        n, b = state["normaliser"], state["basis"]
        normaliser = Normaliser(
            np.asarray(n["lo"], float), np.asarray(n["hi"], float), np.asarray(n["varying"]) > 0
        )
        basis = Basis(*(np.asarray(b[k], float) for k in ("mean", "scale", "components", "sigma")))
    except Exception as exc:  # noqa: BLE001  (msgpack and key errors have many types)
        raise InputError(
            weights_file, None, None, f"damaged ({type(exc).__name__}: {exc})"
        ) from None
    _check_shapes(meta_file, meta, params, normaliser, basis)
    return LearnedModel(directory, meta, params, normaliser, basis)


def _read_meta(file: Path) -> dict:
    if not file.is_file():
        raise InputError(file, None, None, "missing: a model directory holds it (qdz learn)")
    try:
        meta = json.loads(file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(file, None, None, f"damaged: not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise InputError(
            file, None, type(meta).__name__, "damaged: the top level must be an object"
        )
    for key in _META_KEYS:
        if key not in meta:
            raise InputError(file, key, None, "damaged: required key is missing")
    if meta["format"] != FORMAT or meta["version"] not in READ_VERSIONS:
        raise InputError(
            file,
            "format",
            [meta["format"], meta["version"]],
            f"must be {FORMAT} {' or '.join(map(str, READ_VERSIONS))}",
        )
    for key in ("formulation", "nodes", "bezier_degree", "variables"):
        if key not in meta["nlp"]:
            raise InputError(file, f"nlp.{key}", None, "damaged: required key is missing")
    if "asset_sha256" not in meta["robot"]:
        raise InputError(file, "robot.asset_sha256", None, "damaged: required key is missing")
    return meta


def _check_shapes(file: Path, meta: dict, params, normaliser: Normaliser, basis: Basis) -> None:
    """The arrays agree with model.json and with each other, and are finite."""
    import jax

    size, k = int(meta["nlp"]["variables"]), int(meta["network"]["outputs"])
    mult = meta["nlp"].get("multipliers")
    if mult is not None:
        if not (
            isinstance(mult, list) and len(mult) == 2 and all(isinstance(m, int) for m in mult)
        ):
            raise InputError(file, "nlp.multipliers", mult, "damaged: expected [m_e, m_i]")
        size += sum(mult)
    F = len(FEATURES)
    want = {
        "lo": (normaliser.lo, (F,)),
        "hi": (normaliser.hi, (F,)),
        "varying": (normaliser.varying, (F,)),
        "mean": (basis.mean, (size,)),
        "scale": (basis.scale, (size,)),
        "components": (basis.components, (k, size)),
        "sigma": (basis.sigma, (k,)),
    }
    for name, (a, shape) in want.items():
        if a.shape != shape:
            raise InputError(file, name, list(a.shape), f"damaged: expected shape {shape}")
    leaves = [np.asarray(x) for x in jax.tree.leaves(params)] + [a for a, _ in want.values()]
    if not all(np.all(np.isfinite(x)) for x in leaves):
        raise InputError(file, "weights", None, "damaged: non-finite values")
    if int(normaliser.varying.sum()) != int(meta["network"]["inputs"]):
        raise InputError(file, "network.inputs", meta["network"]["inputs"], "damaged: mismatch")


def learned_start(model_dir, spec, nlp, robot=None) -> np.ndarray:
    """(size,) float64 start z for ``spec`` from the model at ``model_dir``: the call for
    ``qdz solve --init-from MODEL_DIR`` and ``warm_start: learned``.  Refuses a model of
    another robot or NLP (:class:`InputError`); warns outside the trained range."""
    model = load_model(model_dir)
    model.check(nlp.robot if robot is None else robot, nlp)
    return model.start(spec, nlp.robot if robot is None else robot)


def learned_starts(model_dir, specs, nlp) -> np.ndarray:
    """(B, size) float64 starts for a batch of specs in one network call (:meth:`LearnedModel.
    starts`): the sweep's batch.  Refuses as :func:`learned_start` does; one warning for the
    specs outside the trained range."""
    model = load_model(model_dir)
    model.check(nlp.robot, nlp)
    return model.starts(specs, nlp.robot)


def learned_warm_starts(model_dir, specs, nlp):
    """(z (B, size), :class:`qdz.solver.WarmStart` batch or None) for a batch of specs
    (:meth:`LearnedModel.warm_starts`): the sweep's batch and ``qdz solve --init-from``.
    Refuses as :func:`learned_start` does."""
    model = load_model(model_dir)
    model.check(nlp.robot, nlp)
    return model.warm_starts(specs, nlp.robot)


def is_model_dir(path) -> bool:
    """Whether ``path`` is a model directory (has model.json), not a gait directory: how
    ``--init-from`` tells the two apart."""
    return (Path(path) / META).is_file()
