"""Training: an optax loop over the library's points, early stopping on held-out grid points.

A training config (``configs/experiments/learn_*.yaml``; every key optional)::

    hidden: [32]            # widths of the MLP's tanh layers
    learning_rate: 1.0e-3   # AdamW's peak step, decayed by a cosine to 1 % of it
    weight_decay: 1.0e-3    # AdamW's decoupled weight decay (a small library overfits)
    steps: 20000            # full-batch steps at most
    eval_every: 50          # steps between validation losses (one compiled scan each)
    patience: 4000          # stop when the validation loss has not improved for this many steps
    validation: 0.15        # fraction of the points held out (inside the grid, seeded)
    seed: 0                 # the split and the initial weights: the same seed, the same model

The defaults, measured on a 4 x 4 frequency x clearance library of the 5-node gait 1 (12 points
trained, 4 inner points held out): hidden [32], 1e-3, decay 1e-3 predict the held-out z to 0.18 of
its spread; [64, 64], 3e-3, 1e-5 to 0.29 (best after 50 steps: it overfits); a least-squares
quadratic in the features reaches 0.11.

Full-batch steps: a 32 x 32 library is 1,024 points, one batch on any device; with no minibatch
sampling the seed alone decides the run.  The weights kept are those of the best validation loss.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from qdz.config import check_keys, expect, load_yaml
from qdz.errors import InputError
from qdz.learn.data import SPREAD_FLOOR, Basis, Dataset, Normaliser, split_points
from qdz.learn.model import DTYPE, MLP, ROWS, network_z


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """The training choices (see the module docstring for each key)."""

    hidden: tuple[int, ...] = (32,)
    learning_rate: float = 1e-3
    weight_decay: float = 1e-3
    steps: int = 20000
    eval_every: int = 50
    patience: int = 4000
    validation: float = 0.15
    seed: int = 0


def load_train_config(path: str | Path | None, **overrides) -> TrainConfig:
    """The config at ``path`` (None: the defaults), then ``overrides`` that are not None."""
    data = {} if path is None else load_yaml(path)
    fields = {f.name: f for f in dataclasses.fields(TrainConfig)}
    check_keys(path, data, "", set(), set(fields) | {"description"})
    data.pop("description", None)
    data.update({k: v for k, v in overrides.items() if v is not None})
    out = {}
    for key, value in data.items():
        if key == "hidden":
            expect(path, key, value, list, "a list of layer widths")
            for w in value:
                if isinstance(w, bool) or not isinstance(w, int) or w < 1:
                    raise InputError(path, key, value, "widths must be positive integers")
            out[key] = tuple(value)
        elif key in ("steps", "eval_every", "patience", "seed"):
            expect(path, key, value, int, "an integer")
            if value < (0 if key == "seed" else 1):
                raise InputError(path, key, value, "out of range")
            out[key] = value
        else:
            expect(path, key, value, (int, float), "a number")
            if not (0.0 <= value < (1.0 if key == "validation" else np.inf)):
                raise InputError(path, key, value, "out of range")
            out[key] = float(value)
    return TrainConfig(**out)


@dataclasses.dataclass(frozen=True)
class Trained:
    """A trained model: the network's parameters and the maps around it.

    Attributes: config, params (flax parameters, float32), normaliser, basis, validation: (n,)
    bool mask of the held-out points, history: {step, train, validation} lists (losses: mean
    squared error of the scaled z over its variance), best_step, train_s (seconds), info (from
    the :class:`Dataset`), metrics (errors of z on the held-out points)."""

    config: TrainConfig
    params: dict
    normaliser: Normaliser
    basis: Basis
    validation: np.ndarray
    history: dict
    best_step: int
    train_s: float
    info: dict
    metrics: dict


def train(data: Dataset, config: TrainConfig, progress: bool = False) -> Trained:
    """Fit the MLP to ``data`` (see the module docstring)."""
    from tqdm.auto import tqdm

    t0 = time.perf_counter()
    val = split_points(data.grid_index, config.validation, config.seed)
    tr = ~val
    normaliser = Normaliser.fit(data.features[tr])
    targets = data.targets
    basis = Basis.fit(targets[tr], blocks=data.blocks)
    x = jnp.asarray(normaliser(data.features), DTYPE)
    y = jnp.asarray(basis.coords(targets), DTYPE)
    w = jnp.asarray(basis.weights, DTYPE)
    net = MLP(tuple(config.hidden), int(basis.sigma.size))
    params = net.init(jax.random.PRNGKey(config.seed), x[:1])
    schedule = optax.cosine_decay_schedule(config.learning_rate, config.steps, alpha=0.01)
    opt = optax.adamw(schedule, weight_decay=config.weight_decay)
    state = opt.init(params)

    def loss(params, rows):
        err = net.apply(params, x[rows]) - y[rows]
        return jnp.mean(jnp.sum(w * err**2, axis=-1))

    tr_rows, val_rows = jnp.asarray(np.flatnonzero(tr)), jnp.asarray(np.flatnonzero(val))

    @jax.jit
    def chunk(params, state):
        def step(carry, _):
            params, state = carry
            grads = jax.grad(loss)(params, tr_rows)
            updates, state = opt.update(grads, state, params)
            return (optax.apply_updates(params, updates), state), None

        (params, state), _ = jax.lax.scan(step, (params, state), None, length=config.eval_every)
        v = loss(params, val_rows) if val.any() else loss(params, tr_rows)
        return params, state, loss(params, tr_rows), v

    history = {"step": [], "train": [], "validation": []}
    best, best_params, best_step, steps = np.inf, params, 0, 0
    with tqdm(total=config.steps, desc="learn", unit="step", disable=not progress) as bar:
        while steps < config.steps and steps - best_step < config.patience:
            params, state, lt, lv = chunk(params, state)
            steps += config.eval_every
            lt, lv = float(lt), float(lv)
            history["step"].append(steps)
            history["train"].append(lt)
            history["validation"].append(lv if val.any() else float("nan"))
            if lv < best:
                best, best_params, best_step = lv, params, steps
            bar.set_postfix(train=f"{lt:.2e}", val=f"{lv:.2e}", refresh=False)
            bar.update(config.eval_every)
    params = jax.device_get(best_params)
    info = dict(data.info)
    if data.penalty is not None and np.any(np.isfinite(data.penalty[tr])):
        info["penalty"] = float(np.nanmedian(data.penalty[tr]))  # a learned warm start's mu
    trained = Trained(config, params, normaliser, basis, val, history, best_step, 0.0, info, {})
    metrics = z_errors(trained, data) if val.any() else {}
    return dataclasses.replace(trained, train_s=time.perf_counter() - t0, metrics=metrics)


def predict_z(params: dict, hidden, normaliser: Normaliser, basis: Basis, features) -> np.ndarray:
    """(n, size) float64 z of spec features (n, F), through :func:`qdz.learn.model.network_z`."""
    return run_network(network_constants(params, basis), hidden, normaliser, features)


def run_network(constants: tuple, hidden, normaliser: Normaliser, features) -> np.ndarray:
    """(n, size) float64 z of spec features (n, F) or (F,): normalised (numpy, float64), padded
    with zero rows to a multiple of :data:`qdz.learn.model.ROWS`, one call of the compiled
    :func:`qdz.learn.model.network_z`."""
    x = _inputs(normaliser, features)
    n = len(x)
    pad = -n % ROWS if n else ROWS
    if pad:
        x = np.concatenate([x, np.zeros((pad, x.shape[1]), x.dtype)])
    z = network_z(*constants, x, hidden=tuple(hidden))
    return np.asarray(z, np.float64)[:n]


def network_constants(params: dict, basis: Basis) -> tuple:
    """The arguments of :func:`qdz.learn.model.network_z` before the inputs, on the device: the
    parameters and the basis (sigma and components float32, mean and scale float64)."""
    f64 = jnp.float64 if jax.config.jax_enable_x64 else DTYPE
    return (
        jax.tree.map(lambda a: jnp.asarray(a, DTYPE), params),
        jnp.asarray(basis.sigma, DTYPE),
        jnp.asarray(basis.components, DTYPE),
        jnp.asarray(basis.mean, f64),
        jnp.asarray(basis.scale, f64),
    )


def _inputs(normaliser: Normaliser, features) -> np.ndarray:
    """The network's float32 inputs of spec features (n, F) or (F,): normalised in float64."""
    return normaliser(np.atleast_2d(features)).astype(np.float32)


def z_errors(trained: Trained, data: Dataset) -> dict:
    """Errors of the prediction on the held-out points: the relative RMS of the scaled z (its
    error over its spread about the library's mean) and the largest error of any entry of z in
    units of its spread; with multipliers, their relative RMS too (``multipliers_relative_rms``)."""
    val, b, targets = trained.validation, trained.basis, data.targets
    size = data.z.shape[1]
    out = {"points": int(val.sum())}
    for name, part in (("", slice(0, size)), ("multipliers_", slice(size, None))):
        truth = targets[:, part]
        if truth.shape[1] == 0:
            continue
        scale, mean = b.scale[part], b.mean[part]
        # Each block through its own columns of the basis, as a loaded model predicts it.
        cut = Basis(mean, scale, b.components[:, part], b.sigma)
        pred = predict_z(
            trained.params, trained.config.hidden, trained.normaliser, cut, data.features[val]
        )
        scaled = (pred - truth[val]) / scale
        spread = np.sqrt(np.sum(((truth[~val] - mean) / scale) ** 2, 1))
        rms = np.sqrt(np.mean(np.sum(scaled**2, 1))) / np.sqrt(np.mean(spread**2))
        out[f"{name}relative_rms"] = float(rms)
        if not name:  # in units of each entry's own spread over the trained points
            own = truth[~val].std(axis=0)
            own = np.where(own > SPREAD_FLOOR, own, 1.0)
            out["max_scaled"] = float(np.max(np.abs(pred - truth[val]) / own))
    return out
