"""Sensitivities of a solved gait: how its cost, torques, base height, step impulse, Bezier
coefficients, torques and trajectory change per unit change of each spec parameter.

The derivatives are the implicit ones of :mod:`qdz.solver.implicit` at the solution z* of the
spec's NLP: one factorization of the KKT system at z*, then one tangent per parameter.  A
parameter is named as in the spec YAML: ``frequency`` (a number: both period bounds move,
T = 1 / (2 f), so dT/df = -2 T^2), ``clearance`` (a number: both bounds move), ``speed``,
``torque_limit``, ``friction``, ``stance_width``, ``torque_weight``, ``swing_weight``,
``tangential_weight`` (each where > 0: the residual's sqrt(w) has no derivative at 0), and for a
spec with ranges ``period.min`` / ``period.max``, ``clearance.min`` / ``clearance.max``,
``base_height.min`` / ``base_height.max``.

The gait's z* is the one ``qdz solve`` returns for the spec (the spec recorded in gait.json,
re-solved by :func:`qdz.workflows.pipeline.solve_spec` from the same guess), so that re-solving the
spec at p + h and p - h (its ``solver:`` tolerances tightened) reproduces the derivatives by central
differences where the gait is unique (:attr:`Sensitivity.flags` empty).
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from qdz.errors import InputError
from qdz.gait.spec import STEPS_PER_CYCLE, GaitParams, GaitSpec

#: The scalars of the table, in its column order (each a function of (z, p); :func:`_report`).
SCALARS = ("cost", "base_cost", "peak_torque", "mean_torque", "base_height", "step_impulse")
#: The arrays of the gait file whose derivatives ``--json`` writes, in their own shapes.
ARRAYS = ("bezier", "u", "q")
#: Units of the scalars (for the table's header).
UNITS = {
    "cost": "(m/s)^2",
    "base_cost": "(m/s)^2",
    "peak_torque": "N m",
    "mean_torque": "N m",
    "base_height": "m",
    "step_impulse": "N s",
}


@dataclasses.dataclass(frozen=True)
class Sensitivity:
    """The sensitivities of one gait.

    Attributes:
      spec: the :class:`GaitSpec`.  parameters: the parameters' YAML names, in order.
      values: name -> value at z* (the scalars and the arrays).
      derivatives: parameter -> name -> d value / d parameter (numpy, the value's shape).
      flags: the KKT analysis' flag names (empty: the derivatives exist and are given).
      min_curvature: the reduced Hessian's smallest eigenvalue over ||H_L||_F.
      null_dim, rank, active, weak: see :class:`qdz.solver.implicit.KKTInfo`.
      inconsistency: parameter -> the dependent rows' part of its motion (~0 where right).
      timings: solve_s, derivative_s, compile_s.
      status: the solve's status name.
    """

    spec: GaitSpec
    parameters: tuple[str, ...]
    values: dict
    derivatives: dict
    flags: tuple[str, ...]
    min_curvature: float
    null_dim: int
    rank: int
    active: int
    weak: int
    inconsistency: dict
    timings: dict
    status: str

    @property
    def unique(self) -> bool:
        """Whether the gait is locally unique and its derivatives are given (no flag)."""
        return not self.flags

    def table(self) -> str:
        """The scalars' derivatives, one row per parameter."""
        head = f"{'parameter':<16}" + "".join(f"{k:>14}" for k in SCALARS)
        units = f"{'':<16}" + "".join(f"{UNITS[k]:>14}" for k in SCALARS)
        rows = [head, units + "  (per unit of the parameter)"]
        rows.append(f"{'value':<16}" + "".join(f"{self.values[k]:>14.4g}" for k in SCALARS))
        for name in self.parameters:
            d = self.derivatives[name]
            rows.append(f"{name:<16}" + "".join(f"{float(d[k]):>14.4g}" for k in SCALARS))
        status = "unique" if self.unique else "NOT UNIQUE: " + ", ".join(self.flags)
        rows.append(
            f"gait {status}; reduced Hessian min eigenvalue {self.min_curvature:.3g} of ||H_L||, "
            f"null space {self.null_dim}, active rows {self.active} ({self.weak} weak); "
            f"solve {self.timings['solve_s']:.2f} s, "
            f"derivatives {self.timings['derivative_s']:.2f} s"
        )
        return "\n".join(rows)

    def to_json(self) -> dict:
        """The JSON document of ``qdz sensitivity --json``."""
        return {
            "gait": self.spec.name,
            "unique": self.unique,
            "flags": list(self.flags),
            "status": self.status,
            "min_curvature": self.min_curvature,
            "null_dim": self.null_dim,
            "rank": self.rank,
            "active": self.active,
            "weak": self.weak,
            "timings": self.timings,
            "values": {k: np.asarray(v).tolist() for k, v in self.values.items()},
            "parameters": {
                name: {
                    "derivatives": {
                        k: np.asarray(v).tolist() for k, v in self.derivatives[name].items()
                    },
                    "inconsistency": float(self.inconsistency[name]),
                }
                for name in self.parameters
            },
        }


def directions(spec: GaitSpec, p: GaitParams, robot=None) -> dict[str, GaitParams]:
    """YAML parameter name -> the tangent of :class:`GaitParams` that a unit change of it makes
    (module docstring); with the robot traced (``p.robot``), also the robot's named parameters
    (:data:`qdz.robot.params.NAMED`, of ``robot``)."""
    import jax
    import jax.numpy as jnp

    zero = {f.name: 0.0 for f in dataclasses.fields(GaitParams)}
    zero["robot"] = None if p.robot is None else jax.tree.map(jnp.zeros_like, p.robot)

    def d(**fields):
        return GaitParams(**{**zero, **fields})

    out = {}
    T_lo, T_hi = float(p.period_min), float(p.period_max)
    if T_lo == T_hi:
        # T = 1 / (STEPS_PER_CYCLE f): dT/df = -STEPS_PER_CYCLE T^2.
        dT = -STEPS_PER_CYCLE * T_lo**2
        out["frequency"] = d(period_min=dT, period_max=dT)
    else:
        out["period.min"], out["period.max"] = d(period_min=1.0), d(period_max=1.0)
    if float(p.clearance_min) == float(p.clearance_max):
        out["clearance"] = d(clearance_min=1.0, clearance_max=1.0)
    else:
        out["clearance.min"], out["clearance.max"] = d(clearance_min=1.0), d(clearance_max=1.0)
    for name in ("speed", "torque_limit", "friction", "stance_width"):
        out[name] = d(**{name: 1.0})
    for name in ("torque_weight", "swing_weight", "tangential_weight"):
        if float(getattr(p, name)) > 0:
            out[name] = d(**{name: 1.0})
    lo, hi = float(p.base_height_min), float(p.base_height_max)
    if np.isfinite(lo) and lo == hi:
        out["base_height"] = d(base_height_min=1.0, base_height_max=1.0)
    else:
        if np.isfinite(lo):
            out["base_height.min"] = d(base_height_min=1.0)
        if np.isfinite(hi):
            out["base_height.max"] = d(base_height_max=1.0)
    if p.robot is not None:
        from qdz.robot import params as robot_params

        for name in robot_params.NAMED:
            out[name] = d(robot=robot_params.parameter_direction(robot, name))
    return out


def _report(nlp, z, p) -> dict:
    """The table's scalars and the gait file's arrays at (z, p), as JAX functions."""
    import jax.numpy as jnp

    v = nlp.layout.unravel(z)
    full = nlp.to_full(v)
    u = full.u
    return {
        "cost": nlp.cost(z, p),
        "base_cost": nlp.base_cost(z, p),
        "peak_torque": jnp.max(jnp.abs(u)),
        "mean_torque": jnp.mean(jnp.abs(u)),
        "base_height": jnp.mean(full.q[:, 2]),
        "step_impulse": jnp.sum(jnp.sqrt(jnp.sum(v.Lambda**2, axis=-1))),
        "bezier": full.alpha,
        "u": u,
        "q": full.q,
    }


def derivative_program(nlp, thresholds=None):
    """The jitted (z, p, dirs) -> (values, d values (P, ...), KKTInfo, inconsistency (P,)), with
    ``dirs`` a :class:`GaitParams` of P stacked directions: one KKT factorization, P tangents."""
    import jax

    from qdz.solver.implicit import kkt_system, tangent
    from qdz.workflows.pipeline import gait_problem

    def program(z, p, dirs):
        def build(q):
            return gait_problem(nlp, z, q)

        system = kkt_system(build, p, z, True, thresholds)

        def one(dp):
            dz, inc = tangent(build, p, z, system, dp, nan_on_flag=False)
            _, dvals = jax.jvp(lambda zz, pp: _report(nlp, zz, pp), (z, p), (dz, dp))
            return dvals, inc

        dvals, inc = jax.lax.map(one, dirs)
        return _report(nlp, z, p), dvals, system.info, inc

    return jax.jit(program)


_PROGRAMS: dict[Any, Any] = {}


def sensitivities(
    spec: GaitSpec,
    z,
    robot=None,
    solve_s: float = float("nan"),
    status="?",
    robot_parameters: bool = False,
):
    """The :class:`Sensitivity` of the gait z (the spec's NLP variables) of ``spec``; with
    ``robot_parameters``, by the robot's named parameters too (:mod:`qdz.robot.params`: the
    robot traced, one more program)."""
    import jax
    import jax.numpy as jnp

    from qdz.solver.implicit import flag_names
    from qdz.workflows.pipeline import nlp_for, robot_for

    robot = robot or robot_for(spec)
    nlp = nlp_for(spec, robot)
    p = spec.params(robot, traced_robot=robot_parameters)
    dirs = directions(spec, p, robot)
    names = tuple(dirs)
    stacked = jax.tree.map(lambda *a: jnp.asarray(a, float), *dirs.values())
    key = (id(nlp), robot_parameters)
    t0 = time.perf_counter()
    if key not in _PROGRAMS:
        _PROGRAMS[key] = derivative_program(nlp).lower(jnp.asarray(z, float), p, stacked).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    values, dvals, info, inc = jax.block_until_ready(
        _PROGRAMS[key](jnp.asarray(z, float), p, stacked)
    )
    derivative_s = time.perf_counter() - t0
    values = {k: np.asarray(v) for k, v in values.items()}
    derivs = {n: {k: np.asarray(v[i]) for k, v in dvals.items()} for i, n in enumerate(names)}
    return Sensitivity(
        spec=spec,
        parameters=names,
        values={k: (float(v) if v.ndim == 0 else v) for k, v in values.items()},
        derivatives=derivs,
        flags=tuple(flag_names(info.flags)),
        min_curvature=float(info.min_curvature),
        null_dim=int(info.null_dim),
        rank=int(info.rank),
        active=int(info.active),
        weak=int(info.weak),
        inconsistency={n: float(inc[i]) for i, n in enumerate(names)},
        timings={"solve_s": solve_s, "derivative_s": derivative_s, "compile_s": compile_s},
        status=status,
    )


def spec_of_gait(gait, gait_dir=None) -> GaitSpec:
    """The :class:`GaitSpec` recorded in a gait's gait.json (what ``qdz solve`` solved)."""
    rec = gait.metadata.get("spec")
    file = Path(gait_dir) / "gait.json" if gait_dir is not None else None
    if not isinstance(rec, dict):
        raise InputError(file, "spec", rec, "must be the spec's record")
    fields = {f.name for f in dataclasses.fields(GaitSpec)}
    kw = {k: v for k, v in rec.items() if k in fields}
    try:
        kw["file"] = None if kw.get("file") is None else Path(kw["file"])
        kw["robot"] = Path(kw["robot"])
        kw["solver"] = tuple(sorted(dict(kw.get("solver") or {}).items()))
        return GaitSpec(**kw)
    except (KeyError, TypeError) as e:
        raise InputError(file, "spec", rec.get("name"), f"is not a spec record ({e})") from e


def gait_sensitivities(
    gait_dir: str | os.PathLike, robot_parameters: bool = False
) -> tuple[Sensitivity, float]:
    """The :class:`Sensitivity` of the gait in ``gait_dir``: its spec (gait.json) solved as ``qdz
    solve`` solves it, then differentiated.  Also returns the largest difference between the
    re-solved gait's q and the file's (0 where the solve reproduces the file)."""
    from qdz.gait.files import load_gait
    from qdz.workflows.pipeline import robot_of_gait, solve_spec

    gait = load_gait(gait_dir)
    spec = spec_of_gait(gait, gait_dir)
    robot = robot_of_gait(gait, gait_dir)
    sol = solve_spec(spec, robot=robot)
    diff = (
        float(np.max(np.abs(sol.gait.q - gait.q))) if sol.gait.q.shape == gait.q.shape else np.inf
    )
    sens = sensitivities(spec, sol.z, robot, sol.timings["solve_s"], sol.status, robot_parameters)
    return sens, diff


def bar_chart(sens: Sensitivity, path, quantities=SCALARS) -> Path:
    """A bar chart: for each scalar, its derivative by each parameter, scaled by the parameter's
    value (the change for a 100 % change of the parameter, where the value is not 0)."""
    from qdz.sim.plots import _plt, _save

    plt = _plt()
    fig, axes = plt.subplots(1, len(quantities), figsize=(3.2 * len(quantities), 3.6))
    names = list(sens.parameters)
    for ax, q in zip(np.atleast_1d(axes), quantities):
        vals = [float(sens.derivatives[n][q]) for n in names]
        ax.barh(range(len(names)), vals, color="tab:blue")
        ax.set_yticks(range(len(names)), names if ax is np.atleast_1d(axes)[0] else [])
        ax.axvline(0.0, color="k", lw=0.6)
        ax.set_title(f"d {q} / d p\n[{UNITS[q]} per unit]", fontsize=9)
        ax.tick_params(labelsize=8)
    title = sens.spec.name + (
        "" if sens.unique else "  (NOT UNIQUE: " + ", ".join(sens.flags) + ")"
    )
    fig.suptitle(title)
    return _save(fig, path)


def write_json(sens: Sensitivity, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(sens.to_json(), indent=1) + "\n")
    return path
