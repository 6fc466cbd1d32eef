"""Gait specifications: YAML files that say which gait to generate.

A spec (``configs/paper/*.yaml``)::

    name: gait1                     # optional, defaults to the file's stem
    description: Table I, gait 1    # optional
    robot: ../robots/vision60.yaml  # robot config, relative to this file
    formulation: decomposed         # 'decomposed' (the paper's method) or 'full' (its baseline)
    nodes: 11                       # collocation nodes K = 2N + 1 (odd, >= 3); default 11
    frequency: 2.5                  # gait-cycle frequency f in Hz: T = 1 / (2 f) ...
    # period: {min: 0.3, max: 0.5}  # ... or bounds on the step duration T in s (one of the two)
    clearance: 0.11                 # swing-toe height at mid-step, m: a number or {min, max}
    speed: 0.0                      # average forward speed, m/s; default 0 (stepping in place)
    torque_limit: 50.0              # |u| bound for every joint, N m; default 50 (the paper's)
    friction: 0.6                   # friction coefficient of the pyramid; default 0.6
    stance_width: 0.14              # stance toes this far (m) from the centreline or more;
                                    # default: the robot's (below)
    torque_weight: 1.0e-6           # cost weight of sum_j ||u_j||^2, (m/s)^2 / (N m)^2;
                                    # default 0 (below)
    swing_weight: 1.0e-7            # cost weight of the swing legs' joint accelerations squared,
                                    # (m/s)^2 / (rad/s^2)^2; default 0 (below)
    tangential_weight: 1.0e-7       # cost weight of the stance toes' tangential forces squared,
                                    # (m/s)^2 / N^2; default 0 (below)
    # base_height: {min: 0.2, max: 0.25}  # optional bounds on the base's height at every node, m
    bezier_degree: 5                # degree M of the virtual-constraint polynomials; default 5
    standing_height: 0.65           # initial guess: toe depth below the hip, fraction of the
                                    # leg's reach
    solver: {max_iter: 2000}        # optional overrides of qdz.solver.Options

``frequency`` is the gait-cycle (stride) frequency: one cycle of the periodic gait is two steps, the
step of the NLP and its relabeled mirror image, so the step duration is T = 1 / (2 f).  (Table I of
the paper gives "frequency (Hz)" without defining it.  Read as steps per second, T = 1 / f, none of
its gaits survives its own PD law (22) in MuJoCo for more than a few seconds, while with
T = 1 / (2 f) they do; see the reproduction report.)

``stance_width`` (m) bounds each stance toe's distance from the gait's centreline, the world line
y = 0 about which the relabeling mirrors one step onto the next.  The paper's cost (21) prices only
torso motion; for the amble it is cheapest to stand both diagonal toes on the centreline (hip roll
at its limit), where nothing resists a roll, and that gait rolls over under the PD law (22).  Left
out, the bound is the robot's own, :func:`default_stance_width`: :data:`STANCE_WIDTH_FRACTION`
(0.75) of the toes' lateral distance with every hip roll at 0, the legs hanging under the hips
(0.1575 m on the Vision 60, so 0.118 m).  The paper's stepping gaits settle with their toes
0.124-0.128 m out (0.79-0.81 of it) when nothing bounds them, so the default keeps them where they
stand and keeps every gait, on every robot, off the centreline.  A spec's own number (0 included)
is kept; ``GaitSpec.stance_width`` is None for "the robot's", resolved by :meth:`GaitSpec.params`.

``base_height`` (m; a number, or ``{min: .., max: ..}`` with either end optional; default none)
bounds the base's height above the floor at every node.  Eq. (21)'s cost does not fix the posture,
and the stance height decides much of how a gait behaves under the PD law (22): IPOPT's exact
amble stands 0.47 m tall, strikes with 0.09 N s a toe and drifts backwards at 0.26 m/s, while the
exact ambles held at or below 0.25 m crouch at 0.21-0.22 m, strike with 0.64-0.81 N s a toe and
walk forwards at 0.41-0.42 m/s.

``torque_weight`` ((m/s)^2 per (N m)^2, default 0: eq. (21) alone) adds w sum_j ||u_j||^2 over
the nodes to the cost.  Eq. (21) is nearly flat on the feasible set (the paper's gaits stop at
costs of 1e-7 to 1e-6 under a stationarity tolerance of 1e-4), so a solved gait can be one point
of a family of equally good gaits, which has no derivative with respect to the spec
(``qdz sensitivity`` reports the reduced Hessian's smallest eigenvalue and flags a singular
one).  A weight w > 0 makes the optimum unique; its curvature 2 w per (N m)^2 must stand above
the solve's stationarity for the derivatives to match re-solves, so a sensitivity study tightens
the spec's ``solver:`` tolerances with it.  The default stays 0: at w = 1e-6 gaits 1-4 converge in
about twice the iterations (211-285 against 86-142), stand 0.51 m tall instead of 0.385 m with half
the mean torque (2.6-2.8 against 5.5 N m), but drift backwards at 0.50-0.53 m/s in the 20 s replay
(0.12-0.13 m/s at w = 0), and gaits 1 and 4 miss the validation's swing-height check at node 0 by
1.1-1.7 um.

``swing_weight`` ((m/s)^2 per (rad/s^2)^2) and ``tangential_weight`` ((m/s)^2 per N^2), default
0, add w_s sum_j ||theta''_swing,j||^2 (the joint accelerations of the swing legs 0 and 3) and
w_t sum_j ||lambda_xy,j||^2 (the stance toes' tangential ground forces) to the cost: together they
make the gait locally unique (:mod:`qdz.gait.nlp` names the family eq. (21) leaves free: the
internal force between the stance toes, the swing legs' trajectory; each term alone leaves the
other's part singular).  At :data:`UNIQUENESS_WEIGHTS` (1e-7 each) the reduced Hessian's smallest
eigenvalue is 7.0-7.5e-9 of ||H_L||_F on the five paper gaits, above the flag's 1e-10
(:data:`qdz.solver.implicit.CURVATURE_RTOL`), and a spec that wants derivatives
(``qdz sensitivity``) sets them.  They are not the default: the swing term reshapes the stepping
gaits (0.14 m lower, eq. (21) cost 4-8e-4 instead of 1e-7 to 5e-7), gaits 1-3 converge in 3-4
times the iterations, validate and walk 20 s, but gait 4 and the amble stop at their iteration
caps just above the stationarity tolerance (docs/decisions.md#gait-uniqueness).

``frequency`` and ``clearance`` may each be a single number (the bound is then an equality) or a
mapping ``{min: .., max: ..}``.  Everything is checked before any compute; each failure is one
:class:`~qdz.errors.InputError` naming the file, the key and the value.

The spec splits into static choices (robot, formulation, node count, Bezier degree, solver caps:
they shape the compiled program) and traced numbers, :class:`GaitParams`, so that one compiled
NLP serves every spec with the same static choices.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from qdz.config import check_keys, expect, load_yaml
from qdz.errors import InputError
from qdz.robot import params as robot_params
from qdz.robot.model import Robot, load_robot
from qdz.solver import CHOICES, Options

FORMULATIONS = ("decomposed", "full")
#: Steps in one cycle of the gait: the NLP's step and its relabeled mirror (frequency = 1 / (2 T)).
STEPS_PER_CYCLE = 2
#: Defaults of the optional keys.  ``stance_width`` None: the robot's own,
#: :func:`default_stance_width` (the module docstring says why); ``standing_height`` None: the
#: guess's own depth (:data:`qdz.gait.guess.STANDING_HEIGHT`).
DEFAULTS = {
    "nodes": 11,
    "speed": 0.0,
    "torque_limit": 50.0,
    "friction": 0.6,
    "bezier_degree": 5,
    "formulation": "decomposed",
    "standing_height": None,
    "stance_width": None,
    "torque_weight": 0.0,
    "swing_weight": 0.0,
    "tangential_weight": 0.0,
}
#: ``swing_weight`` and ``tangential_weight`` that make the paper's gaits locally unique (smallest
#: reduced eigenvalue 7.0-7.5e-9 of ||H_L||_F against CURVATURE_RTOL 1e-10 on gaits 1-4 and the
#: amble).  Not the default: at these weights gaits 1-3 converge, validate and walk, but gait 4
#: ends at its 1000-iteration cap and the amble at its outer-iteration cap, at stationarity
#: 1.05e-4 and 1.26e-4 against the gait tolerance 1e-4 (docs/decisions.md#gait-uniqueness).
UNIQUENESS_WEIGHTS = {"swing_weight": 1.0e-7, "tangential_weight": 1.0e-7}
#: The default ``stance_width`` as a fraction of the toes' lateral distance at hip roll 0
#: (:func:`toe_width`).  The paper's stepping gaits stand at 0.79-0.81 of it unbounded (0.124-0.128
#: m of 0.1575 m on the Vision 60) and the walking amble at 0.89 (its spec's 0.14 m); at 1.0 (the
#: toes exactly under the hips) the amble's solve fails the validation's swing-height check.  0.75
#: leaves the stepping gaits' optimum inside the bound and keeps every toe 3/4 of the hips' width
#: off the centreline, where a plan that stands on it rolls over under the PD law (22).
STANCE_WIDTH_FRACTION = 0.75
#: No bound on the base height (``base_height`` absent).
_NO_HEIGHT = (-math.inf, math.inf)
_REQUIRED = {"robot", "clearance"}
_OPTIONAL = {
    "name",
    "description",
    "formulation",
    "nodes",
    "frequency",
    "period",
    "speed",
    "torque_limit",
    "friction",
    "stance_width",
    "torque_weight",
    "swing_weight",
    "tangential_weight",
    "base_height",
    "bezier_degree",
    "standing_height",
    "solver",
}
#: Solver options for gait specs where they differ from :class:`qdz.solver.Options` (a spec's own
#: ``solver:`` section overrides these).  tol_stationarity 1e-4: the cost of eq. (21), the base
#: velocity, is flat along most of the feasible set, so the last decades of stationarity buy
#: little: on gait 1, tightening 1e-4 to 1e-5 takes 100 more iterations and lowers the cost by
#: 1.5 %.  The paper sets IPOPT's tol to 1e-8 (Sec. IV), an optimality error that IPOPT divides
#: by a multiplier-size scale s_d >= 1; FROST's own default is 1e-3.  tol_violation 1e-6: every
#: row is scaled (dynamics by m g, impact momentum by m sqrt(g l), lengths in m), so 1e-6 is
#: 0.26 mN of force (m g = 258 N), 1 um of toe height, 100 times inside the full-order residual
#: that ``qdz validate`` demands (1e-4 of m g), and ten times tighter than the paper's own
#: setting (Sec. IV: "objective tolerance and equality constraint tolerance configured as 10^-8
#: and 10^-5").  Below it the decomposed impact (20) is nearly degenerate: the lifting legs'
#: momentum rows of the two bipeds differ only through the trunk's lever arms, the constraint
#: Jacobian's smallest singular values there are ~1e-8, and the solver crawls or stalls between
#: 1e-8 and 1e-6 on 40 % of a frequency x clearance grid.
#: ``max_feasibility`` 10: from qdz's guess the feasibility phase (constraints alone) reaches
#: violations of ~2.5e-3 within 10 LM iterations (gait 1: 2.9e-3 at iteration 9, 2.5e-3 at 25) and
#: then crawls (the same near-dependent impact rows) to its cap; handing over to the augmented
#: Lagrangian there instead of after 100 iterations cuts the paper's gaits 1-4 from
#: 374/316/322/387 to 286/239/250/255 iterations at a cap of 25, and 25 -> 10 cuts the 4 x 4
#: grid's median from 190 to 171 iterations, 16 of 16 converged.  Skipping the phase
#: (``feasibility_first`` False) gives 180 and 3x costlier optima.
#: ``backtrack`` 3 and ``delta_shrink`` 0.01: halve a rejected LM step (up to 3 times) before
#: raising the damping, and let the damping fall 100x (not 3x) after a step its model predicted
#: well.  Over a 4 x 4 frequency x clearance grid and the paper's gaits 1-4 (20 solves, one
#: process): median 296 -> 182 iterations, 444 -> 252 factorizations, all converged.
#: ``geodesic``: LM steps with geodesic acceleration (:mod:`qdz.solver`), off.  The same 21 solves
#: (gaits 1-4, the amble, the 4 x 4 grid), interleaved in one process, R''(v, v) by forward over
#: forward mode: median 170 -> 111 iterations, 23.3 -> 30.4 ms an iteration, the median solve
#: 1.11x faster, compile 102 -> 186 s, and the vmapped batch program's XLA CPU compile crashes
#: (segfault); by the second difference (what ``geodesic`` computes): 170 -> 121 iterations,
#: 21.9 -> 26.3 ms, 1.07x, compile 106 -> 153 s.  20 of 21 converge either way (the amble
#: neither).  A 7-11 % faster solve does not pay for ~50 s more compile on a cold start; a spec
#: may set ``solver: {geodesic: true}``.
#: ``delta_min`` 1e-14 (Options: 1e-12): the floor under the LM damping, relative to the
#: curvature's diagonal.  Traced in a gait-4 solve, most iterations after the feasibility phase
#: are full steps that the model predicts exactly (rho 0.99) yet cut the violation and the cost
#: only ~6 % each, with the damping sitting on the floor: the directions left to move in have
#: curvature below 1e-12 of the diagonal (the nearly dependent impact rows), and there the
#: damping, not the curvature, sets the step.  Over the 4 x 4 grid (one process, interleaved):
#: median 179.5 -> 129.5 iterations, median solve 3.07 -> 2.46 s, 16 of 16 converged, median cost
#: 5.8e-7 -> 3.9e-7; 1e-13: 136.5, 1e-16: 129.5, 1e-10: 484.5 with 5 of 16 failing.  Gaits 1-4:
#: 169/103/175/169 -> 133/93/106/148 iterations, all validated and standing 20 s.
#: ``configs/paper/gait4_full.yaml`` keeps 1e-12: its optimum at 1e-14 rolls over in the replay.
GAIT_SOLVER_DEFAULTS = {
    "tol_stationarity": 1e-4,
    "tol_violation": 1e-6,
    "max_feasibility": 10,
    "backtrack": 3,
    "delta_shrink": 0.01,
    "delta_min": 1e-14,
}
#: Options fields a spec may set, with their types.
_SOLVER_FIELDS = {f.name: f.type for f in dataclasses.fields(Options)}


@struct.dataclass
class GaitParams:
    """The traced numbers of a gait spec (each a 0-d float array; a batch adds a leading axis).

    Attributes:
      period_min, period_max: () bounds on the step duration T (s).
      clearance_min, clearance_max: () bounds on the swing-toe height at mid-step (m).
      speed: () average forward speed (m/s): x(T) - x(0) = speed * T.
      torque_limit: () |u_i| bound (N m).
      friction: () friction coefficient mu of the pyramid |f_x|, |f_y| <= mu f_z.
      stance_width: () least distance (m) of each stance toe from the gait's centreline y = 0.
      base_height_min, base_height_max: () bounds on the base's height at every node (m; -inf and
        inf when the spec sets none).
      torque_weight: () weight of the torque regulariser sum_j ||u_j||^2 in the cost
        (:mod:`qdz.gait.nlp`; (m/s)^2 per (N m)^2).
      swing_weight: () weight of sum_j ||theta''_j||^2, the output joints' accelerations,
        in the cost ((m/s)^2 per (rad/s^2)^2).
      tangential_weight: () weight of sum_j ||lambda_xy,j||^2, the stance toes' tangential ground
        forces, in the cost ((m/s)^2 per N^2).
      robot: None (the robot's own inertias and geometry, constants of the programs), or a
        :class:`qdz.robot.params.RobotParams`: the robot's masses, centres of mass, inertias,
        body and contact-point positions as traced inputs (:meth:`GaitSpec.params`
        ``traced_robot``).
    """

    period_min: Any
    period_max: Any
    clearance_min: Any
    clearance_max: Any
    speed: Any
    torque_limit: Any
    friction: Any
    stance_width: Any
    base_height_min: Any
    base_height_max: Any
    torque_weight: Any
    swing_weight: Any
    tangential_weight: Any
    robot: Any = None


@dataclasses.dataclass(frozen=True)
class GaitSpec:
    """A validated gait spec (see the module docstring).

    ``nodes``, ``bezier_degree``, ``formulation`` and ``robot`` are static; :meth:`params` gives
    the traced numbers.  ``solver`` holds the Options overrides given in the file.
    """

    file: Path | None
    name: str
    robot: Path
    formulation: str = DEFAULTS["formulation"]
    nodes: int = DEFAULTS["nodes"]
    period_min: float = 0.4
    period_max: float = 0.4
    clearance_min: float = 0.1
    clearance_max: float = 0.1
    speed: float = DEFAULTS["speed"]
    torque_limit: float = DEFAULTS["torque_limit"]
    friction: float = DEFAULTS["friction"]
    stance_width: float | None = DEFAULTS["stance_width"]
    base_height_min: float | None = None
    base_height_max: float | None = None
    torque_weight: float = DEFAULTS["torque_weight"]
    swing_weight: float = DEFAULTS["swing_weight"]
    tangential_weight: float = DEFAULTS["tangential_weight"]
    bezier_degree: int = DEFAULTS["bezier_degree"]
    standing_height: float | None = None
    description: str = ""
    solver: tuple[tuple[str, Any], ...] = ()

    def params(self, robot: Robot | None = None, traced_robot: bool = False) -> GaitParams:
        """The traced numbers; a ``stance_width`` left to the robot is resolved for ``robot``
        (default: the spec's own robot config, loaded once per process).  ``traced_robot``: the
        robot's own parameters (:func:`qdz.robot.params.nominal`) as traced inputs too, so that
        derivatives reach them (needs ``robot``)."""
        f = lambda v: jnp.asarray(v, dtype=jnp.result_type(float))  # noqa: E731
        if traced_robot and robot is None:
            raise ValueError("traced_robot needs the robot")
        return GaitParams(
            period_min=f(self.period_min),
            period_max=f(self.period_max),
            clearance_min=f(self.clearance_min),
            clearance_max=f(self.clearance_max),
            speed=f(self.speed),
            torque_limit=f(self.torque_limit),
            friction=f(self.friction),
            stance_width=f(self.resolved_stance_width(robot)),
            base_height_min=f(
                _NO_HEIGHT[0] if self.base_height_min is None else self.base_height_min
            ),
            base_height_max=f(
                _NO_HEIGHT[1] if self.base_height_max is None else self.base_height_max
            ),
            torque_weight=f(self.torque_weight),
            swing_weight=f(self.swing_weight),
            tangential_weight=f(self.tangential_weight),
            robot=robot_params.nominal(robot) if traced_robot else None,
        )

    def resolved_stance_width(self, robot: Robot | None = None) -> float:
        """The spec's ``stance_width``, or where it has none :func:`default_stance_width` of
        ``robot`` (default: the robot of the spec's robot config)."""
        if self.stance_width is not None:
            return float(self.stance_width)
        return default_stance_width(robot) if robot is not None else _robot_width(self.robot)

    def options(self, **overrides) -> Options:
        """The solver options: :data:`GAIT_SOLVER_DEFAULTS` over :class:`Options`' defaults, then
        the spec's ``solver`` section, then ``overrides``."""
        return Options(**{**GAIT_SOLVER_DEFAULTS, **dict(self.solver), **overrides})

    @property
    def frequency(self) -> tuple[float, float]:
        """(min, max) gait-cycle frequency in Hz, 1 / (2 T)."""
        return 1.0 / (STEPS_PER_CYCLE * self.period_max), 1.0 / (STEPS_PER_CYCLE * self.period_min)

    def to_dict(self) -> dict:
        """JSON-ready description (for gait.json)."""
        d = dataclasses.asdict(self)
        d["file"] = None if self.file is None else os.fspath(self.file)
        d["robot"] = os.fspath(self.robot)
        d["stance_width"] = self.resolved_stance_width()
        d["solver"] = dict(self.solver)
        d["frequency_min"], d["frequency_max"] = self.frequency
        return d

    def replace(self, **changes) -> GaitSpec:
        """A copy with fields changed, validated again."""
        new = dataclasses.replace(self, **changes)
        _check_consistency(new)
        return new


def _number(file, key, value, *, positive=False, nonnegative=False) -> float:
    expect(file, key, value, (int, float), "a number")
    value = float(value)
    if not math.isfinite(value):
        raise InputError(file, key, value, "must be finite")
    if positive and value <= 0:
        raise InputError(file, key, value, "must be positive")
    if nonnegative and value < 0:
        raise InputError(file, key, value, "must not be negative")
    return value


def _range(file, key, value, *, open_ends=False, **kw) -> tuple:
    """A number (min = max) or a mapping {min, max}; with ``open_ends`` either end may be left out
    (None), but not both."""
    if isinstance(value, dict):
        ends = {"min", "max"}
        check_keys(file, value, key, set() if open_ends else ends, ends if open_ends else set())
        lo, hi = (
            None
            if open_ends and value.get(end) is None
            else _number(file, f"{key}.{end}", value[end], **kw)
            for end in ("min", "max")
        )
        if lo is None and hi is None:
            raise InputError(file, key, value, "give min, max or both")
        if lo is not None and hi is not None and lo > hi:
            raise InputError(file, f"{key}.min", lo, f"is greater than {key}.max = {hi}")
        return lo, hi
    v = _number(file, key, value, **kw)
    return v, v


def _integer(file, key, value) -> int:
    expect(file, key, value, int, "an integer")
    return int(value)


def toe_width(robot: Robot) -> float:
    """The least lateral distance |y| (m) of a toe from the trunk's centreline with the trunk level
    and every joint at 0: the legs hang under the hips.  Hip pitch and knee turn about lateral
    axes, so with the hip rolls at 0 it is the same in every pose of those joints."""
    model = robot.quad.mj_model
    data = mujoco.MjData(model)
    data.qpos[:] = robot.quad.to_qpos(np.zeros(robot.quad.n))
    mujoco.mj_kinematics(model, data)
    return float(np.min(np.abs(data.site_xpos[robot.quad.point_sites, 1])))


def default_stance_width(robot: Robot) -> float:
    """The ``stance_width`` of a spec that sets none: :data:`STANCE_WIDTH_FRACTION` of
    :func:`toe_width` (0.118 m on the Vision 60)."""
    return STANCE_WIDTH_FRACTION * toe_width(robot)


def _robot_width(config: Path) -> float:
    """:func:`default_stance_width` of the robot config at ``config``, loaded once per process
    and file version (its path and modification time)."""
    path = Path(config)
    return _cached_width(os.fspath(path), path.stat().st_mtime_ns if path.exists() else None)


@functools.lru_cache(maxsize=16)
def _cached_width(config: str, mtime_ns: int | None) -> float:
    return default_stance_width(load_robot(config))


def load_spec(path: str | os.PathLike) -> GaitSpec:
    """Parse and validate a gait spec file (see the module docstring)."""
    path = Path(path)
    data = load_yaml(path)
    check_keys(path, data, "", _REQUIRED, _OPTIONAL)
    name = expect(path, "name", data.get("name", path.stem), str, "a string")
    description = expect(path, "description", data.get("description", ""), str, "a string")

    robot_value = expect(path, "robot", data["robot"], str, "a path to a robot config")
    robot = (
        (path.parent / robot_value).resolve()
        if not os.path.isabs(robot_value)
        else Path(robot_value)
    )
    if not robot.is_file():
        raise InputError(path, "robot", robot_value, f"robot config not found ({robot})")

    formulation = data.get("formulation", DEFAULTS["formulation"])
    if formulation not in FORMULATIONS:
        raise InputError(
            path, "formulation", formulation, f"must be one of {', '.join(FORMULATIONS)}"
        )

    nodes = _integer(path, "nodes", data.get("nodes", DEFAULTS["nodes"]))
    if nodes < 3 or nodes % 2 == 0:
        raise InputError(
            path, "nodes", nodes, "must be odd and at least 3 (K = 2N + 1 collocation nodes)"
        )
    degree = _integer(path, "bezier_degree", data.get("bezier_degree", DEFAULTS["bezier_degree"]))
    if degree < 3:
        raise InputError(path, "bezier_degree", degree, "must be at least 3")

    if ("frequency" in data) == ("period" in data):
        raise InputError(
            path,
            "frequency",
            data.get("frequency"),
            "give exactly one of 'frequency' (Hz) and 'period' (s)",
        )
    if "frequency" in data:
        f_lo, f_hi = _range(path, "frequency", data["frequency"], positive=True)
        period = (1.0 / (STEPS_PER_CYCLE * f_hi), 1.0 / (STEPS_PER_CYCLE * f_lo))
    else:
        period = _range(path, "period", data["period"], positive=True)
    clearance = _range(path, "clearance", data["clearance"], nonnegative=True)
    speed = _number(path, "speed", data.get("speed", DEFAULTS["speed"]))
    torque = _number(
        path, "torque_limit", data.get("torque_limit", DEFAULTS["torque_limit"]), positive=True
    )
    friction = _number(path, "friction", data.get("friction", DEFAULTS["friction"]), positive=True)
    width = data.get("stance_width", DEFAULTS["stance_width"])
    if width is not None:
        width = _number(path, "stance_width", width, nonnegative=True)
    height = (
        None,
        None,
    )  # base_height: absent = no bound; a number, or {min, max} with either end open
    if data.get("base_height") is not None:
        height = _range(path, "base_height", data["base_height"], open_ends=True, positive=True)
    torque_weight = _number(
        path,
        "torque_weight",
        data.get("torque_weight", DEFAULTS["torque_weight"]),
        nonnegative=True,
    )
    regularisers = {
        key: _number(path, key, data.get(key, DEFAULTS[key]), nonnegative=True)
        for key in ("swing_weight", "tangential_weight")
    }
    solver = solver_options(path, data.get("solver", {}))
    standing = data.get("standing_height")
    if standing is not None:
        standing = _number(path, "standing_height", standing, positive=True)
        if not standing < 1.0:
            raise InputError(
                path, "standing_height", standing, "must be below 1 (a fraction of the leg's reach)"
            )

    spec = GaitSpec(
        file=path,
        name=name,
        robot=robot,
        formulation=formulation,
        nodes=nodes,
        period_min=period[0],
        period_max=period[1],
        clearance_min=clearance[0],
        clearance_max=clearance[1],
        speed=speed,
        torque_limit=torque,
        friction=friction,
        stance_width=width,
        base_height_min=height[0],
        base_height_max=height[1],
        torque_weight=torque_weight,
        **regularisers,
        bezier_degree=degree,
        standing_height=standing,
        description=description,
        solver=solver,
    )
    _check_consistency(spec)
    return spec


def solver_options(path, section) -> tuple[tuple[str, Any], ...]:
    """A ``solver:`` section (``path``: the file it is in) checked against :class:`Options`'
    fields and types, as sorted (key, value) pairs; else :class:`InputError` naming the key."""
    if not isinstance(section, dict):
        raise InputError(path, "solver", section, "must be a mapping of qdz.solver.Options fields")
    check_keys(path, section, "solver", set(), set(_SOLVER_FIELDS))
    out = []
    for key, value in section.items():
        default = getattr(Options(), key)
        if isinstance(default, bool):  # before int: a bool is an int
            expect(path, f"solver.{key}", value, bool, "true or false")
        elif isinstance(default, str):
            if value not in CHOICES[key]:
                raise InputError(
                    path, f"solver.{key}", value, f"must be one of {', '.join(CHOICES[key])}"
                )
        elif isinstance(default, int):
            value = _integer(path, f"solver.{key}", value)
            if value < 1:
                raise InputError(path, f"solver.{key}", value, "must be at least 1")
        else:
            value = _number(path, f"solver.{key}", value, positive=True)
        out.append((key, value))
    return tuple(sorted(out))


def _check_consistency(spec: GaitSpec) -> None:
    """Checks that hold for specs built in code too (``GaitSpec(...)``,
    :meth:`GaitSpec.replace`)."""
    f = spec.file
    if spec.formulation not in FORMULATIONS:
        raise InputError(
            f, "formulation", spec.formulation, f"must be one of {', '.join(FORMULATIONS)}"
        )
    if spec.nodes < 3 or spec.nodes % 2 == 0:
        raise InputError(
            f, "nodes", spec.nodes, "must be odd and at least 3 (K = 2N + 1 collocation nodes)"
        )
    if not 0 < spec.period_min <= spec.period_max:
        raise InputError(
            f, "period", (spec.period_min, spec.period_max), "needs 0 < T_min <= T_max"
        )
    if not 0 <= spec.clearance_min <= spec.clearance_max:
        raise InputError(
            f, "clearance", (spec.clearance_min, spec.clearance_max), "needs 0 <= min <= max"
        )
    if spec.friction <= 0:
        raise InputError(f, "friction", spec.friction, "must be positive")
    if spec.torque_limit <= 0:
        raise InputError(f, "torque_limit", spec.torque_limit, "must be positive")
    if not (math.isfinite(spec.torque_weight) and spec.torque_weight >= 0):
        raise InputError(f, "torque_weight", spec.torque_weight, "must be a finite weight >= 0")
    for key in ("swing_weight", "tangential_weight"):
        w = getattr(spec, key)
        if not (isinstance(w, (int, float)) and math.isfinite(w) and w >= 0):
            raise InputError(f, key, w, "must be a finite weight >= 0")
    w = spec.stance_width
    if w is not None and not (isinstance(w, (int, float)) and math.isfinite(w) and w >= 0):
        raise InputError(f, "stance_width", spec.stance_width, "must be a finite distance >= 0 (m)")
    for end in ("min", "max"):
        h = getattr(spec, f"base_height_{end}")
        if h is not None and not (math.isfinite(h) and h > 0):
            raise InputError(f, f"base_height.{end}", h, "must be a finite height > 0 (m)")
    if (
        spec.base_height_min is not None
        and spec.base_height_max is not None
        and spec.base_height_min > spec.base_height_max
    ):
        raise InputError(
            f, "base_height", (spec.base_height_min, spec.base_height_max), "needs min <= max"
        )
