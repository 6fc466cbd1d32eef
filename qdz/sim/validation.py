"""Validation of a composed gait against the full quadruped, with MuJoCo's C engine (not MJX).

This is the paper's Fig. 5 check made quantitative: the decomposed NLP imposes the two bipeds'
equations, and here the composed quadruped trajectory is put into the *quadruped's own* equations,

* eq. (1) at every node:  D(q) q'' + H(q, q') = B u + sum_{stance toes} J_i^T lambda_i,
  with D and H from ``mj_inverse`` (which returns D q'' + H for the given q''), J_i from
  ``mj_jacSite``; the residual is reported relative to the robot's weight m g (the force scale);
* eq. (2) at t = T:  D (q'+ - q'-) = sum_{striking toes} J_i^T Lambda_i and J_i q'+ = 0,
  relative to the momentum scale m sqrt(g l) and in m/s;

and the quadruped's own impact map: eq. (2) *solved* for (q'+, Lambda) from the plan's pre-impact
state (:class:`ImpactMap`), to say in velocity units how far the plan's post-impact state is from
the one the robot would have, and, for a decomposed gait, how far that state leaves the symmetric
ansatz q_r = A q_f (eq. 13).  Under the ansatz the impact (20) is overdetermined by six rows: the
quadruped's map takes a symmetric state off the ansatz by G(q) Lambda, with G = N D^-1 J^T (6 x 6;
N spans the complement of the ansatz).  A soft landing (Lambda = 0) is always exact; a strike with
an impulse is exact only at a pose where G is singular and along its null vector, which holds on a
hypersurface of poses only, and elsewhere leaves a residual in proportion to the impulse.

Plus the kinematic and feasibility conditions a planner promises: stance toes on the floor and at
rest, swing toes above it and landing on it, friction-pyramid use, torque peaks against the spec's
``torque_limit`` and against each actuator's own limit (the MJCF's ctrlrange or forcerange times
gear, :attr:`qdz.robot.model.Robot.torque_limit`; the NLP bounds |u| by the smaller of the two),
joint limits and speed limits, and the periodicity error under the relabeling R.  Each check
names its bound (:attr:`Check.bound`).

Each check has a named tolerance; :data:`TOLERANCES` says why each is what it is.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

from qdz.gait.files import Gait
from qdz.gait.spec import GAIT_SOLVER_DEFAULTS
from qdz.robot.model import Robot

GRAVITY = 9.81

#: Check name -> (tolerance, unit, why).
TOLERANCES = {
    # The reproduction's acceptance bound.  The NLP imposes the dynamics to tol_violation (1e-6 of
    # m g) on the same scale, and the decomposition is exact (Proposition 1), so a correct gait is
    # far below.
    "dynamics": (
        1e-4,
        "relative to m g",
        "eq. (1) at the nodes; acceptance criterion of the reproduction",
    ),
    "impact_momentum": (
        1e-4,
        "relative to m sqrt(g l)",
        "eq. (2), momentum rows; same bound as eq. (1)",
    ),
    # The checks named in SOLVER_BOUND (below) are rows or bounds the NLP imposes unscaled, in these
    # units, to the solver's tol_violation: their 1e-6 (the gait default) becomes the gait's own
    # tol_violation where that is larger (check_tolerance).
    "impact_velocity": (1e-6, "m/s", "eq. (2): striking toes at rest after impact"),
    # Stance toes are held by J q'' + J' q' = 0 at the nodes and by the Hermite-Simpson defects in
    # between, so their positions drift by the collocation error, O(h^4); 1 mm is a tenth of the
    # 2 cm toe sphere and far below what a contact model resolves.
    "stance_height": (1e-3, "m", "stance toes on the floor at every node"),
    "stance_slip": (1e-3, "m", "stance toes' horizontal drift from node 0"),
    "stance_velocity": (1e-2, "m/s", "stance toes at rest at every node (collocation error of q')"),
    "swing_height": (1e-6, "m", "swing toes never below the floor after lift-off (nodes 1..K-1)"),
    "landing_height": (1e-6, "m", "swing toes on the floor at t = T"),
    # At t = 0 the swing toes are the previous step's stance toes (the periodicity maps toes 1, 2
    # at T onto toes 0, 3 at 0; the NLP has no row of its own for them, which would make its rows
    # dependent): their height drifts as the stance toes' does, so it has stance_height's bound.
    # Held to 1e-6 m instead, a gait solved just inside tol_violation fails by ~3e-6 m
    # (docs/decisions.md#liftoff-height).
    "liftoff_height": (1e-3, "m", "swing toes on the floor at t = 0 (as the stance toes)"),
    # The NLP imposes the pyramid on forces (N) and impulses (N s) in those units; a ratio
    # |f_t| / (mu f_z) is no test where f_z is itself ~0 (a toe that barely strikes).
    "friction": (
        1e-6,
        "N or N s",
        "max(|f_x|, |f_y|) - mu f_z over stance forces and impact impulses",
    ),
    "friction_use": (
        1.0 + 1e-6,
        "fraction of the pyramid",
        "max(|f_x|, |f_y|) / (mu f_z) where f_z > 1 N",
    ),
    "normal_force": (1e-6, "N", "-min f_z over the stance forces (a pull on the floor)"),
    # The NLP bounds every u_i by min(torque_limit, the actuator's limit) as a variable bound, met
    # to tol_violation (1e-6 by default, N m here); the spec's bound is its torque_limit + 1e-6.
    "torque": (None, "N m", "largest |u| (bound: the spec's torque limit)"),
    "actuator_torque": (
        1e-6,
        "N m",
        "largest |u_i| less joint i's own actuator limit (robot.torque_limit), at least 0",
    ),
    "joint_limits": (1e-9, "rad", "largest excursion beyond a joint limit"),
    # Bounds on the nodes' rates and q'+; no limit where the robot config gives none.
    "joint_velocity": (
        1e-6,
        "rad/s",
        "largest |theta'| beyond the robot's speed limit (nodes 0..K-1, and q'+ as node K)",
    ),
    "periodic_q": (1e-6, "m or rad", "R q(T) - v T e_x - q(0)"),
    "periodic_dq": (1e-6, "m/s or rad/s", "R q'+ - q'(0)"),
}

#: The checks of rows the NLP imposes unscaled to the solver's ``tol_violation`` (see
#: :func:`check_tolerance`); the others are physical bounds that do not move with the solver.
SOLVER_BOUND = (
    "impact_velocity",
    "swing_height",
    "landing_height",
    "friction",
    "friction_use",
    "normal_force",
    "joint_velocity",
    "periodic_q",
    "periodic_dq",
)

#: The gait default tol_violation, the slack in the SOLVER_BOUND entries of :data:`TOLERANCES`.
_GAIT_TOL_VIOLATION = GAIT_SOLVER_DEFAULTS["tol_violation"]


def check_tolerance(name: str, tol_violation: float | None = None) -> float:
    """The tolerance of check ``name`` for a gait solved to ``tol_violation`` (None: not recorded).

    A :data:`SOLVER_BOUND` check's bound is what the solver promised: the 1e-6 in its tolerance
    (:data:`TOLERANCES`; the gait default tol_violation) becomes ``tol_violation`` where that is
    larger, so that a gait solved to a looser tolerance (the amble, to the paper's 1e-5:
    ``configs/paper/amble.yaml``) is held to its own, and a tighter one still to 1e-6.  The
    physical bounds (dynamics, impact momentum, the stance toes, torques, joint limits) do not move.
    Each printed check names the tolerance it used.
    """
    tol = TOLERANCES[name][0]
    if name not in SOLVER_BOUND or tol_violation is None or not math.isfinite(tol_violation):
        return tol
    slack = max(float(tol_violation), _GAIT_TOL_VIOLATION)
    return 1.0 + slack if name == "friction_use" else slack


@dataclasses.dataclass(frozen=True)
class Check:
    """One validation check: its value, tolerance (value <= tol passes) and unit."""

    name: str
    value: float
    tol: float
    unit: str
    where: str = ""
    bound: str = ""

    @property
    def passed(self) -> bool:
        return bool(np.isfinite(self.value) and self.value <= self.tol)

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "value": self.value,
            "tol": self.tol,
            "unit": self.unit,
            "where": self.where,
            "bound": self.bound,
            "passed": self.passed,
        }


@dataclasses.dataclass(frozen=True)
class ImpactMap:
    """The quadruped's impact (2) solved for the post-impact state, against the plan's.

    Reported, not a pass/fail check: the plan's impact is checked by ``impact_momentum`` and
    ``impact_velocity``; this says what those residuals mean as velocities.

    Attributes:
      dq_plus: (18,) q'+ of the quadruped's map from the plan's (q, q'-) at t = T.
      impulse: (4, 3) the map's impulses (zero on the lifting toes 1, 2).
      dq_plus_error: max |q'+ (map) - q'+ (plan)|, m/s or rad/s; ``coordinate``: where.
      impulse_error: max |Lambda (map) - Lambda (plan)|, N s.
      off_ansatz: max |q_r'+ - A q_f'+| of the map's q'+ over the rear biped's coordinates (rad/s),
        for a decomposed gait (whose plan has it zero by construction); NaN for a full-body gait.
    """

    dq_plus: np.ndarray
    impulse: np.ndarray
    dq_plus_error: float
    coordinate: str
    impulse_error: float
    off_ansatz: float

    def to_dict(self) -> dict:
        return {
            "dq_plus": self.dq_plus.tolist(),
            "impulse": self.impulse.tolist(),
            "dq_plus_error": self.dq_plus_error,
            "coordinate": self.coordinate,
            "impulse_error": self.impulse_error,
            "off_ansatz": None if math.isnan(self.off_ansatz) else self.off_ansatz,
        }


def _impact_map(
    M: np.ndarray, J: np.ndarray, dq_minus: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (2) solved: M (q'+ - q'-) = J^T Lambda, J q'+ = 0, for (q'+, Lambda).

    The same KKT solve as :func:`qdz.robot.dynamics.impact_map`, which works on MJX's terms; this
    one takes MuJoCo C's M and J (numpy), so that validation shares nothing with the path it
    checks.

    Args:
      M: (n, n) mass matrix at the impact configuration.  J: (m, n) the striking toes' Jacobians,
        stacked.  dq_minus: (n,) pre-impact velocity.
    Returns:
      q'+ (n,) and Lambda (m,), from the (nonsingular, for J of full row rank) KKT system.
    """
    n, m = M.shape[0], J.shape[0]
    kkt = np.block([[M, -J.T], [J, np.zeros((m, m))]])
    sol = np.linalg.solve(kkt, np.concatenate([M @ dq_minus, np.zeros(m)]))
    return sol[:n], sol[n:]


@dataclasses.dataclass(frozen=True)
class Validation:
    """The result of :func:`validate`: the checks, and per-node residuals for plots.

    Attributes:
      checks: tuple of :class:`Check`.
      dynamics_residual: (K, 18) eq. (1) residual / (m g).
      torque_peak: (12,) max |u| per joint.  torque_mean: (3,) mean |u| per joint type
        (hip roll, hip pitch, knee) over the planned nodes.
      impact: :class:`ImpactMap`, the quadruped's own impact map from the plan's pre-impact state.
    """

    checks: tuple
    dynamics_residual: np.ndarray
    torque_peak: np.ndarray
    torque_mean: np.ndarray
    impact: ImpactMap

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    def to_dict(self) -> dict:
        return {
            "passed": self.passed,
            "checks": [c.to_dict() for c in self.checks],
            "torque_peak": self.torque_peak.tolist(),
            "torque_mean": self.torque_mean.tolist(),
            "impact_map": self.impact.to_dict(),
        }


def actuator_check(u_abs: np.ndarray, robot: Robot) -> tuple[str, float, str]:
    """("actuator_torque", value, where) of planned |u| (K, 12): the largest excess of a joint's
    peak |u| over its own actuator's limit (0 when every joint is inside; an actuator without a
    limit has none), and where the peak nearest its limit is."""
    peak = np.max(u_abs, axis=0)
    limit = np.asarray(robot.torque_limit, float)
    excess = np.where(np.isfinite(limit), peak - limit, -np.inf)
    j = int(np.argmax(excess)) if np.isfinite(limit).any() else int(np.argmax(peak))
    node = int(np.argmax(u_abs[:, j]))
    where = f"joint {robot.joint_names[j]}, node {node}: {peak[j]:.3g} of {limit[j]:.3g} N m"
    return "actuator_torque", max(float(np.max(excess)), 0.0), where


def _bound(name: str, spec: dict, robot: Robot) -> str:
    """What a check's bound is, where the tolerance alone does not say it."""
    if name == "torque":
        return f"the spec's torque_limit {float(spec.get('torque_limit', 50.0)):g} N m"
    if name == "actuator_torque":
        lim = np.asarray(robot.torque_limit, float).reshape(4, 3)
        if np.all(lim == lim[0]):
            types = ("hip roll", "hip pitch", "knee")
            return (
                "each actuator's limit: "
                + ", ".join(f"{t} {v:g}" for t, v in zip(types, lim[0]))
                + " N m"
            )
        return "each actuator's limit (N m): " + ", ".join(
            f"{n} {v:g}" for n, v in zip(robot.joint_names, lim.reshape(-1))
        )
    return ""


def _after_liftoff(where: str) -> str:
    """A ``worst`` location of nodes 1..K-1 with its node counted from 0."""
    head, _, rest = where.partition(", ")
    return f"node {int(head.split()[1]) + 1}, {rest}"


def validate(gait: Gait, robot: Robot) -> Validation:
    """Check ``gait`` in the full quadruped's equations with MuJoCo C (see the module docstring)."""
    from qdz.gait.nlp import leg_reach

    model = robot.quad.mj_model
    data = mujoco.MjData(model)
    quad = robot.quad
    mass = robot.mass
    force_scale = mass * GRAVITY
    momentum_scale = mass * math.sqrt(GRAVITY * leg_reach(robot))
    spec = gait.metadata.get("spec", {})
    mu = float(spec.get("friction", 0.6))
    torque_limit = float(spec.get("torque_limit", 50.0))
    speed = float(spec.get("speed", gait.speed))
    K = gait.t.size
    stance = np.flatnonzero(gait.stance)
    swing = np.flatnonzero(~gait.stance)
    B = np.asarray(quad.B)

    def site_jac(i):
        jp = np.zeros((3, model.nv))
        mujoco.mj_jacSite(model, data, jp, None, quad.point_sites[i])
        return jp[:, quad.qpos_of]

    dyn = np.zeros((K, 18))
    toe_p = np.zeros((K, 4, 3))
    toe_v = np.zeros((K, 4, 3))
    for k in range(K):
        data.qpos[:] = quad.to_qpos(gait.q[k])
        data.qvel[:] = quad.to_qpos(gait.dq[k])
        data.qacc[:] = quad.to_qpos(gait.ddq[k])
        mujoco.mj_inverse(model, data)
        r = data.qfrc_inverse[quad.qpos_of] - B @ gait.u[k]
        for i in stance:
            r -= site_jac(i).T @ gait.grf[k, i]
        dyn[k] = r / force_scale
        for i in range(4):
            toe_p[k, i] = data.site_xpos[quad.point_sites[i]]
            toe_v[k, i] = site_jac(i) @ gait.dq[k]

    # Impact (eq. 2) at the last node.
    data.qpos[:] = quad.to_qpos(gait.q[-1])
    mujoco.mj_forward(model, data)
    M = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, M)
    M = M[np.ix_(quad.qpos_of, quad.qpos_of)]
    imp = M @ (gait.dq_post - gait.dq[-1])
    post_v = []
    J_swing = []
    for i in swing:
        J = site_jac(i)
        imp -= J.T @ gait.impulse[i]
        post_v.append(J @ gait.dq_post)
        J_swing.append(J)
    post_v = np.concatenate(post_v) if post_v else np.zeros(0)
    dq_map, lam_map = _impact_map(M, np.concatenate(J_swing), gait.dq[-1])
    impulse_map = np.zeros((4, 3))
    impulse_map[swing] = lam_map.reshape(-1, 3)
    d = np.abs(dq_map - gait.dq_post)
    off = math.nan
    if spec.get("formulation", "decomposed") == "decomposed":
        off = float(
            np.max(np.abs(dq_map[robot.rear_coords] - robot.ansatz @ dq_map[robot.front_coords]))
        )
    impact = ImpactMap(
        dq_plus=dq_map,
        impulse=impulse_map,
        dq_plus_error=float(np.max(d)),
        coordinate=quad.coords[int(np.argmax(d))],
        impulse_error=float(np.max(np.abs(impulse_map[swing] - gait.impulse[swing]))),
        off_ansatz=off,
    )

    f = gait.grf[:, stance]
    fz = f[..., 2]
    tangential = np.maximum(np.abs(f[..., 0]), np.abs(f[..., 1]))
    lam_imp = gait.impulse[swing]
    excess = max(
        float(np.max(tangential - mu * fz)),
        float(
            np.max(np.maximum(np.abs(lam_imp[:, 0]), np.abs(lam_imp[:, 1])) - mu * lam_imp[:, 2])
        ),
    )
    loaded = fz > 1.0
    use = float(np.max(tangential[loaded] / (mu * fz[loaded]), initial=0.0))
    R = np.asarray(robot.relabel)
    per_q = R @ gait.q[-1] - gait.q[0]
    per_q[0] -= speed * gait.period
    per_dq = R @ gait.dq_post - gait.dq[0]
    jr = robot.joint_range
    theta = gait.q[:, 6:]
    excursion = np.max(np.maximum(np.maximum(jr[:, 0] - theta, theta - jr[:, 1]), 0.0))
    # |theta'| less the speed limit at the nodes, then after the impact (row K)
    overspeed = (
        np.abs(np.concatenate([gait.dq[:, 6:], gait.dq_post[None, 6:]])) - robot.velocity_limit
    )
    u_abs = np.abs(gait.u)

    def worst(a, axis_names=("node",)):
        idx = np.unravel_index(np.argmax(a), a.shape)
        return ", ".join(f"{n} {i}" for n, i in zip(axis_names, idx))

    sh = np.abs(toe_p[:, stance, 2])
    slip = np.linalg.norm(toe_p[:, stance, :2] - toe_p[0, stance, :2], axis=-1)
    sv = np.linalg.norm(toe_v[:, stance], axis=-1)
    low = -toe_p[1:, swing, 2]  # after lift-off; node 0 is liftoff_height
    checks = [
        ("dynamics", np.max(np.abs(dyn)), worst(np.abs(dyn), ("node", "coordinate"))),
        ("impact_momentum", np.max(np.abs(imp)) / momentum_scale, ""),
        ("impact_velocity", np.max(np.abs(post_v), initial=0.0), ""),
        ("stance_height", np.max(sh), worst(sh, ("node", "stance toe"))),
        ("stance_slip", np.max(slip), worst(slip, ("node", "stance toe"))),
        ("stance_velocity", np.max(sv), worst(sv, ("node", "stance toe"))),
        ("swing_height", max(np.max(low), 0.0), _after_liftoff(worst(low, ("node", "swing toe")))),
        ("landing_height", np.max(np.abs(toe_p[-1, swing, 2])), ""),
        ("liftoff_height", np.max(np.abs(toe_p[0, swing, 2])), ""),
        ("friction", max(excess, 0.0), ""),
        ("friction_use", use, ""),
        ("normal_force", -np.min(fz), worst(-fz, ("node", "stance toe"))),
        ("torque", np.max(u_abs), worst(u_abs, ("node", "joint"))),
        actuator_check(u_abs, robot),
        ("joint_limits", excursion, ""),
        ("joint_velocity", max(np.max(overspeed), 0.0), worst(overspeed, ("node", "joint"))),
        ("periodic_q", np.max(np.abs(per_q)), f"coordinate {int(np.argmax(np.abs(per_q)))}"),
        ("periodic_dq", np.max(np.abs(per_dq)), f"coordinate {int(np.argmax(np.abs(per_dq)))}"),
    ]
    tol_violation = gait.solver_options.get("tol_violation")
    out = []
    for name, value, where in checks:
        unit = TOLERANCES[name][1]
        tol = torque_limit + 1e-6 if name == "torque" else check_tolerance(name, tol_violation)
        out.append(Check(name, float(value), float(tol), unit, where, _bound(name, spec, robot)))
    return Validation(
        checks=tuple(out),
        dynamics_residual=dyn,
        torque_peak=np.max(u_abs, axis=0),
        torque_mean=np.mean(u_abs.reshape(K, 4, 3), axis=(0, 1)),
        impact=impact,
    )
