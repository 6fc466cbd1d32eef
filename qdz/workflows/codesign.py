"""Co-design: a robot's parameters optimised for a set of its gaits, by gradients through the
solved gaits (``scripts/codesign.py configs/experiments/codesign_vision60.yaml``).

The metric is the gaits' optimal cost: each gait spec's NLP cost (eq. (21)'s trunk vibration
plus ``torque_weight`` times the sum of squared torques, set by the experiment) at its solution,
over its value at the robot's own parameters, averaged over the gaits.  Its gradient with respect
to the robot's parameters is the envelope theorem's (:mod:`qdz.solver.value`): exact at a KKT
point and defined even where the gait is one of a family of equally good ones, which the paper's
gaits are (docs/decisions.md#codesign-metric).  Each optimiser step (optax, on the parameters
scaled to their bounds' half-widths, projected back into the bounds) re-solves every gait from
the previous step's solution, multipliers and penalty (:class:`qdz.solver.WarmStart`), with the
robot's parameters traced (:mod:`qdz.robot.params`): one solver program for every step.

At the end: the final robot is written as an MJCF and robot config (:func:`qdz.robot.params.
write_robot`), the gait specs re-pointed at it, and ``qdz reproduce`` run on them (solve from the
guess, validate in MuJoCo C, replay); the gradient at the final point is checked against central
differences of re-solves.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import yaml
from tqdm.auto import tqdm

from qdz.config import check_keys, expect, load_yaml
from qdz.errors import InputError
from qdz.gait.guess import initial_guess
from qdz.gait.spec import load_spec
from qdz.robot import params as rp
from qdz.solver import WarmStart, solve_problem
from qdz.solver.implicit import least_squares_multipliers
from qdz.solver.value import value_gradient
from qdz.workflows.pipeline import gait_problem, nlp_for, robot_for
from qdz.workflows.reproduce import reproduce

#: The keys of an experiment config.
KEYS = {"gaits", "parameters"}
OPTIONAL = {"description", "torque_weight", "optimizer", "check", "seconds"}
#: Defaults: optax's adam with a step of 0.1 of each parameter's half-range, 12 steps.
DEFAULT_OPTIMIZER = {"learning_rate": 0.1, "steps": 12}
#: The finite-difference check: its step, in units of each parameter's half-range, and the
#: stationarity tolerance its solves (the final point's and the differences') are tightened to.
#: At the gait specs' 1e-4 the re-solves stop anywhere on the flat valley of near-optimal gaits
#: within that tolerance: central differences of 0.002 m in the leg length then disagreed with
#: the gradient in sign (docs/decisions.md#codesign-metric).
DEFAULT_CHECK = {"step": 0.05, "tol_stationarity": 1e-6}
#: The penalty a warm-started re-solve resumes with at least (as tangent starts do:
#: qdz.workflows.tangent_starts.PENALTY_FLOOR).
WARM_PENALTY_FLOOR = 1e5


@dataclasses.dataclass(frozen=True)
class CodesignConfig:
    """A validated co-design experiment.

    Attributes:
      file: the config's path.  description: its text.
      gaits: the gait spec files (resolved).  torque_weight: set on every gait (None: the specs').
      names: the robot parameters (qdz.robot.params names).  lower, upper: (P,) bounds on each
        one's change from the robot's own value.
      learning_rate, steps: the optimiser's.  check_step: the check's step (half-range units);
        check_tol: its solves' stationarity tolerance.
      seconds: the final robot's replays.
    """

    file: Path
    description: str
    gaits: tuple[Path, ...]
    torque_weight: float | None
    names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    learning_rate: float
    steps: int
    check_step: float
    check_tol: float
    seconds: float


def load_codesign(path) -> CodesignConfig:
    """Read and check a co-design experiment config (module docstring; every error one
    :class:`InputError` naming the file and key)."""
    path = Path(path)
    data = load_yaml(path)
    check_keys(path, data, "", KEYS, OPTIONAL)
    gaits = expect(path, "gaits", data["gaits"], list, "a list of gait spec files")
    if not gaits:
        raise InputError(path, "gaits", gaits, "needs at least one gait spec")
    files = []
    for i, g in enumerate(gaits):
        f = (path.parent / str(g)).resolve()
        if not f.is_file():
            raise InputError(path, f"gaits[{i}]", g, f"gait spec not found ({f})")
        files.append(f)
    params = expect(
        path, "parameters", data["parameters"], dict, "a mapping: name -> [lower, upper]"
    )
    if not params:
        raise InputError(path, "parameters", params, "needs at least one robot parameter")
    lower, upper = [], []
    for name, bounds in params.items():
        key = f"parameters.{name}"
        if not (isinstance(bounds, list) and len(bounds) == 2):
            raise InputError(
                path, key, bounds, "must be [lower, upper] (the change allowed, m or kg)"
            )
        lo, hi = (float(expect(path, key, b, (int, float), "numbers")) for b in bounds)
        if not lo < 0.0 < hi:
            raise InputError(path, key, bounds, "must hold 0 (the robot's own value) inside")
        lower.append(lo)
        upper.append(hi)
    opt = data.get("optimizer", {})
    check_keys(
        path,
        expect(path, "optimizer", opt, dict, "a mapping"),
        "optimizer",
        set(),
        set(DEFAULT_OPTIMIZER),
    )
    opt = {**DEFAULT_OPTIMIZER, **opt}
    check = data.get("check", {})
    check_keys(
        path, expect(path, "check", check, dict, "a mapping"), "check", set(), set(DEFAULT_CHECK)
    )
    check = {**DEFAULT_CHECK, **check}
    weight = data.get("torque_weight")
    return CodesignConfig(
        file=path,
        description=str(data.get("description", path.stem)),
        gaits=tuple(files),
        torque_weight=None if weight is None else _positive(path, "torque_weight", weight),
        names=tuple(params),
        lower=np.asarray(lower),
        upper=np.asarray(upper),
        learning_rate=_positive(path, "optimizer.learning_rate", opt["learning_rate"]),
        steps=int(_positive(path, "optimizer.steps", opt["steps"])),
        check_step=_positive(path, "check.step", check["step"]),
        check_tol=_positive(path, "check.tol_stationarity", check["tol_stationarity"]),
        seconds=_positive(path, "seconds", data.get("seconds", 20.0)),
    )


def _positive(path, key, value) -> float:
    value = expect(path, key, value, (int, float), "a number")
    if not value > 0:
        raise InputError(path, key, value, "must be positive")
    return float(value)


@dataclasses.dataclass
class _Gait:
    """One gait of the experiment: its spec, NLP, traced parameters and last solve."""

    name: str
    spec: object
    nlp: object
    p: object
    z: object = None
    warm: object = None
    value0: float = float("nan")


class _Problem:
    """The experiment's compiled pieces: per NLP and options one warm-startable solve with the
    robot traced, one value-and-gradient program; the parameters' directions."""

    def __init__(self, cfg: CodesignConfig):
        specs = [load_spec(f) for f in cfg.gaits]
        if cfg.torque_weight is not None:
            specs = [s.replace(torque_weight=cfg.torque_weight) for s in specs]
        robots = {s.robot for s in specs}
        if len(robots) != 1:
            raise InputError(cfg.file, "gaits", [str(s.robot) for s in specs], "one robot only")
        self.robot = robot = robot_for(specs[0])
        self.nominal = rp.nominal(robot)
        self.directions = [
            rp.parameter_direction(robot, n, cfg.file, "parameters") for n in cfg.names
        ]
        self.scale = (cfg.upper - cfg.lower) / 2.0
        self.gaits = [
            _Gait(s.name, s, nlp_for(s, robot), s.params(robot, traced_robot=True)) for s in specs
        ]
        self._solves, self._values = {}, {}

    def robot_at(self, theta):
        """The RobotParams at the parameters' changes theta (P,)."""
        out = self.nominal
        for d, x in zip(self.directions, np.asarray(theta, float)):
            out = jax.tree.map(lambda a, b, x=x: a + x * b, out, d)
        return out

    def solve(self, g: _Gait, theta, tol: float | None = None):
        """Gait g at theta from its last solution, multipliers and penalty (qdz's guess the first
        time), to its spec's tolerances or to stationarity ``tol``."""
        opt = g.spec.options(**({} if tol is None else {"tol_stationarity": tol}))
        key = (id(g.nlp), opt)
        if key not in self._solves:
            self._solves[key] = jax.jit(
                lambda z0, p, w, nlp=g.nlp: solve_problem(gait_problem(nlp, z0, p), z0, opt, w)
            )
        p = g.p.replace(robot=self.robot_at(theta))
        if g.z is None:  # qdz's guess, cold
            z0 = jnp.asarray(
                g.nlp.layout.ravel(
                    initial_guess(g.nlp, g.spec.params(self.robot), g.spec.standing_height)
                )
            )
            warm = g.nlp.cold_warm_start()
        else:
            z0, warm = g.z, g.warm
        res = self._solves[key](z0, p, warm)
        return res, p

    def value_and_gradient(self, g: _Gait, res, p) -> tuple[float, np.ndarray]:
        """(f*, d f* / d theta (P,)) at a solve's KKT point (the envelope theorem)."""
        if id(g.nlp) not in self._values:

            def program(z, p, nlp=g.nlp):
                # The least-squares multipliers at z*, not the solver's last update: those carry
                # the solve's stationarity tolerance into the gradient (docs/decisions.md#
                # codesign-metric).
                pr = gait_problem(nlp, z, p)
                lam, nu = least_squares_multipliers(pr, z)
                grad = value_gradient(lambda q: gait_problem(nlp, z, q), p, z, lam, nu)
                along = [
                    sum(
                        jnp.vdot(a, b)
                        for a, b in zip(jax.tree.leaves(grad.robot), jax.tree.leaves(d))
                    )
                    for d in self.directions
                ]
                return pr.f(z), jnp.stack(along)

            self._values[id(g.nlp)] = jax.jit(program)
        f, grad = self._values[id(g.nlp)](res.z, p)
        return float(f), np.asarray(grad)

    def keep(self, g: _Gait, res) -> None:
        """Gait g's next start: this solve's z, multipliers and penalty (at least the floor)."""
        w = WarmStart.of(res)
        g.z, g.warm = res.z, w.replace(mu=jnp.maximum(w.mu, WARM_PENALTY_FLOOR))


def _evaluate(prob: _Problem, theta, first: bool = False, tol: float | None = None) -> dict:
    """Every gait solved at theta (warm from its last solution; from the guess with ``first``):
    the objective (mean of f*_g / f*_g(0)), its gradient in theta, and each gait's figures.
    ``converged`` is False if any gait did not converge (then the objective is not defined);
    ``tol``: the solves' stationarity tolerance (default the specs')."""
    out = {"theta": np.asarray(theta, float).tolist(), "gaits": {}, "converged": True}
    grads, ratios = [], []
    for g in prob.gaits:
        t0 = time.perf_counter()
        res, p = prob.solve(g, theta, tol)
        ok = bool(res.converged)
        f, grad = prob.value_and_gradient(g, res, p)
        if first:
            g.value0 = f
        out["gaits"][g.name] = {
            "status": res.status_name(),
            "iterations": int(res.iterations),
            "value": f,
            "gradient": grad.tolist(),
            "seconds": time.perf_counter() - t0,
        }
        out["converged"] &= ok
        if ok:
            prob.keep(g, res)
        ratios.append(f / g.value0)
        grads.append(grad / g.value0)
    out["objective"] = float(np.mean(ratios))
    out["gradient"] = np.mean(grads, axis=0).tolist()
    return out


def codesign(cfg: CodesignConfig, out, *, progress: bool = True, reproduce_final: bool = True):
    """Run the experiment into the directory ``out`` (refused if it exists and is not empty):
    ``history.json`` (every step), ``objective.png``, ``check.json`` (the gradient against
    central differences at the final point), ``robot/`` (the final robot's config and MJCF),
    ``specs/`` (the gaits on it) and, with ``reproduce_final``, ``reproduce/`` (``qdz reproduce``
    of those specs).  Returns the summary dict (also ``summary.json``)."""
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise InputError(out, None, None, "exists and is not empty: results are not overwritten")
    prob = _Problem(cfg)
    t_start = time.perf_counter()
    u = np.zeros(len(cfg.names))  # the changes in half-range units
    lo, hi = cfg.lower / prob.scale, cfg.upper / prob.scale
    opt = optax.adam(cfg.learning_rate)
    state = opt.init(u)
    history = []
    bar = tqdm(total=cfg.steps + 1, desc="codesign", unit="step", disable=not progress)
    for k in range(cfg.steps + 1):
        step = _evaluate(prob, u * prob.scale, first=(k == 0))
        step["step"] = k
        history.append(step)
        bar.update(1)
        bar.set_postfix(objective=f"{step['objective']:.4f}")
        if not step["converged"] or k == cfg.steps:
            break
        grad_u = np.asarray(step["gradient"]) * prob.scale
        updates, state = opt.update(grad_u, state, u)
        u = np.asarray(optax.projections.projection_box(optax.apply_updates(u, updates), lo, hi))
    bar.close()
    ok = [h for h in history if h["converged"]]
    best = min(ok, key=lambda h: h["objective"])
    out.mkdir(parents=True, exist_ok=True)
    (out / "history.json").write_text(json.dumps(history, indent=1))
    _plot(history, out / "objective.png")
    summary = {
        "config": str(cfg.file),
        "parameters": list(cfg.names),
        "initial": {"theta": history[0]["theta"], "objective": history[0]["objective"]},
        "final": {"theta": best["theta"], "objective": best["objective"], "step": best["step"]},
        "values": {n: g["value"] for n, g in best["gaits"].items()},
        "values_initial": {n: g["value"] for n, g in history[0]["gaits"].items()},
        "steps": len(history) - 1,
        "optimise_s": time.perf_counter() - t_start,
    }
    summary["check"] = _check(prob, cfg, best, progress)
    (out / "check.json").write_text(json.dumps(summary["check"], indent=1))
    summary["robot"] = str(_write_final(prob, cfg, best["theta"], out))
    if reproduce_final:
        summary["reproduced"] = bool(
            reproduce(
                out / "specs", out / "reproduce", seconds=cfg.seconds, formulations=["decomposed"]
            )
        )
    summary["wall_s"] = time.perf_counter() - t_start
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def _check(prob: _Problem, cfg: CodesignConfig, best: dict, progress: bool = True) -> dict:
    """The objective's gradient at the final point against central differences of re-solves
    (each gait warm from the final point's solution), one parameter at a time."""
    theta = np.asarray(best["theta"])
    bar = tqdm(total=1 + 2 * len(theta), desc="gradient check", unit="point", disable=not progress)
    at = _evaluate(prob, theta, tol=cfg.check_tol)  # the final point, tightened: the starts
    bar.update(1)
    starts = [(g.z, g.warm) for g in prob.gaits]
    out = {
        "theta": theta.tolist(),
        "tol_stationarity": cfg.check_tol,
        "gradient": at["gradient"],
        "converged": at["converged"],
        "gaits": at["gaits"],
        "parameters": {},
    }
    for i, name in enumerate(cfg.names):
        h = cfg.check_step * prob.scale[i]
        values = []
        for sign in (1.0, -1.0):
            for g, (z, w) in zip(prob.gaits, starts):
                g.z, g.warm = z, w
            e = _evaluate(prob, theta + sign * h * np.eye(len(theta))[i], tol=cfg.check_tol)
            values.append((e["objective"], e["converged"]))
            bar.update(1)
        fd = (values[0][0] - values[1][0]) / (2 * h)
        g_i = at["gradient"][i]
        out["parameters"][name] = {
            "step": h,
            "gradient": g_i,
            "central_difference": fd,
            "relative_error": abs(g_i - fd) / max(abs(fd), 1e-300),
            "converged": bool(values[0][1] and values[1][1]),
        }
    for g, (z, w) in zip(prob.gaits, starts):
        g.z, g.warm = z, w
    bar.close()
    return out


def _write_final(prob: _Problem, cfg: CodesignConfig, theta, out: Path) -> Path:
    """The final robot (``robot/``) and the gait specs on it (``specs/``, the experiment's
    torque weight in each); returns the robot config's path."""
    config = rp.write_robot(
        prob.robot, prob.robot_at(theta), out / "robot", name=f"{prob.robot.name}_codesign"
    )
    (out / "specs").mkdir()
    for f in cfg.gaits:
        data = yaml.safe_load(f.read_text())
        data["robot"] = str(config.resolve())
        if cfg.torque_weight is not None:
            data["torque_weight"] = cfg.torque_weight
        (out / "specs" / f.name).write_text(yaml.safe_dump(data, sort_keys=False))
    return config


def _plot(history: list[dict], path: Path) -> None:
    """The objective per step, and each gait's value over its value at the robot's own."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    steps = [h["step"] for h in history]
    for name in history[0]["gaits"]:
        v0 = history[0]["gaits"][name]["value"]
        ax.plot(
            steps, [h["gaits"][name]["value"] / v0 for h in history], lw=1, alpha=0.6, label=name
        )
    ax.plot(steps, [h["objective"] for h in history], "k-o", lw=2, label="objective (mean)")
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("optimal cost / at the robot's own")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
