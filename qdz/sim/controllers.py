"""The controllers of a replay (:func:`qdz.sim.replay.replay`, ``qdz replay --controller NAME``).

Every controller applies a joint-space PD law about a reference, clipped by the actuators' limits
u_lo, u_hi (the robot's ``torque_limit``, ctrl or force range times gear):

    u = clip(u_ff(tau) - k_p (theta - B(tau)) - k_d (theta' - B'(tau)), u_lo, u_hi),

and they differ in the reference time tau and the feedforward u_ff:

* ``pd`` (the default; the paper's law (22), Sec. IV): tau = t, the clock; u_ff = 0.
* ``pd-feedforward``: tau = t; u_ff = u*(tau), the plan's torques (linear between its nodes,
  relabeled like the references).  The former ``feedforward=True``.
* ``hzd``: the HZD tracking controller as a user deploys it: the outputs y = theta - B(s) are
  driven to zero by the same PD law with the plan's feedforward, but the phase s in [0, 1] is a
  function of the state, reset at each detected touchdown, not the clock:

      tau = k T + s T,   B'(tau) = dB/ds (s) ds/dt,

  k the number of touchdowns detected so far (step k uses ``joint_relabel^k @ B``).  The phase is

  - ``base-x`` when the plan's trunk advances at least :data:`PHASE_MIN_TRAVEL` over a step
    (infinite by default, so no gait; the constant says why): s = (p(x) - p+)/(p- - p+),
    p = x_trunk - mean x of the stance toes, p+ and p- its planned values at the step's start
    and end (the plan's q(0), q(T) through MuJoCo's kinematics); p moves monotonically as the
    trunk vaults over its stance toes, and ds/dt = x_trunk' / (p- - p+) (stance toes are still);
  - ``time`` otherwise (for stepping in place no coordinate of the state moves monotonically
    over the plan's step; for the amble it is the measured better choice): s = (t - t_k) / T,
    t_k the last detected touchdown: the clock restarted by every touchdown, ds/dt = 1 / T.

  The swing legs' references also carry a foot-placement term (:class:`FootPlacement`):
  B_swing(s) + s diag(J)^-1 K (v - v*), the toe moved along the trunk's low-passed velocity
  error (K the robot config's ``replay.placement``, :data:`K_PLACE` where it sets none), as HZD
  controllers of legged robots are deployed with a velocity regulator.
  s is held at 1 (the plan's pre-impact pose) until the touchdown is detected, and a step is ended
  regardless at s_clock = (t - t_k)/T = :data:`STEP_TIMEOUT` (a foot that never lands).  A
  touchdown is a swing toe's normal contact force above :data:`TOUCHDOWN_FORCE` m g for
  :data:`DEBOUNCE_STEPS` consecutive simulation steps, once s_clock >= :data:`ARM_PHASE` (the
  swing toes scuffing the floor at lift-off are no touchdown).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from qdz.errors import InputError

#: The controllers, by name (the first is the default: the paper's law).
CONTROLLERS = ("pd", "pd-feedforward", "hzd")
#: A touchdown: a swing toe's normal force above this fraction of m g (2.6 N for the Vision 60),
#: the replay's touchdown-timing threshold (:data:`qdz.sim.replay.TOUCHDOWN_FORCE`).
TOUCHDOWN_FORCE = 0.01
#: Consecutive simulation steps (0.5 ms each: 2 ms) the force must last: a bounce of a toe
#: (MuJoCo's soft contact separates for a step or two after a fast strike) is no touchdown.
DEBOUNCE_STEPS = 4
#: The clock phase (t - t_k)/T from which touchdowns are detected: the paper's stepping gaits land
#: 11-13 % of T early, never half a step early, and the swing toes may drag at lift-off.
ARM_PHASE = 0.5
#: A step that sees no touchdown ends at this clock phase: 30 % of T late is beyond every late
#: touchdown seen in nominal replays (all landed early) and keeps a missed foot from freezing
#: the references for good.
STEP_TIMEOUT = 1.3
#: The trunk's planned travel over its stance toes (m) from which the phase is ``base-x``:
#: infinite, so every gait takes the ``time`` phase.  The paper's amble travels 6.2 cm a step
#: (the stepping gaits < 1 mm); with the ``base-x`` phase (from 2 cm) it walked 0.21 m/s of its
#: 0.35 over 20 s, 31 of 137 steps timed out, tracking RMS 0.063 rad; with ``time``: 0.43 m/s,
#: none timed out, 0.019 rad.  Set a finite travel (e.g. 0.02) to use ``base-x``.
PHASE_MIN_TRAVEL = math.inf
#: Foot-placement gains (s), x and y, where a robot config's ``replay.placement`` sets none: the
#: Vision 60's (they do not carry over: on qd12 they topple every gait within 4 s, and its config
#: sets its own, docs/decisions.md#hzd-foot-placement-per-robot).  y: a swing toe lands 0.3 m
#: further sideways per 1 m/s of lateral velocity error; gait 1 over 20 s (x gain 0): 0.3 s drifts
#: 0.015 m/s, tracking RMS 0.0028 rad; 0.1 s drifts -0.048 m/s, 0.054 rad.  x: negative, measured:
#: the offset a swing leg carries to touchdown leaves the new stance leg's reference at the reset, a
#: push against the offset, which outweighs where the toe lands.  Over 5 s, amble (planned 0.35 m/s)
#: at x gain +0.3, 0, -0.3, -0.45, -0.6: 0.54, 0.43, 0.38, 0.358, 0.333 m/s (-0.6: 3 steps timed
#: out); gait 1 at 0 and -0.3: 0.015 (20 s) and 0.005 m/s.
K_PLACE = np.array([-0.45, 0.3])
#: Just below one step: tau = k T + s T with s = 1 stays in step k (Gait.reference takes
#: floor(tau / T + 1e-12) as the step; 1e-9 of T is 0.2 ns, far below the 0.5 ms step).
_END = 1.0 - 1e-9


def check_controller(name: str, key: str = "controller", file=None) -> str:
    """``name`` if it is one of :data:`CONTROLLERS`, else one InputError naming ``key``."""
    if name not in CONTROLLERS:
        raise InputError(file, key, name, "must be one of " + ", ".join(CONTROLLERS))
    return name


class ClockPhase:
    """tau = t (``pd`` and ``pd-feedforward``): the reference time is the simulation time."""

    resets = 0
    phase = "clock"

    def time(self, t: float, data, forces) -> tuple[float, float]:
        """(tau, d tau / dt) at time ``t``."""
        return t, 1.0


class StatePhase:
    """The ``hzd`` controller's reference time from the state (module docstring)."""

    def __init__(self, gait, scene, weight: float, dt: float, offsets):
        self.T, self.scene, self.offsets = gait.period, scene, np.asarray(offsets, float)
        self.stance = (np.asarray(gait.stance, bool), ~np.asarray(gait.stance, bool))
        self.swing = tuple(np.flatnonzero(~a) for a in self.stance)  # swing legs, step parity
        self.threshold = TOUCHDOWN_FORCE * weight
        self.k, self.t_k, self.count, self.resets, self.timeouts, self.s = 0, 0.0, 0, 0, 0, 0.0
        self.p_plus, self.p_minus = (
            _progress(scene, gait.q[i], gait.stance, self.offsets) for i in (0, -1)
        )
        travel = self.p_minus - self.p_plus
        self.phase = "base-x" if abs(travel) >= PHASE_MIN_TRAVEL else "time"

    def time(self, t: float, data, forces) -> tuple[float, float]:
        """(tau, d tau / dt) at time ``t``; ``forces``: the (4, 3) toe contact forces, or a
        function returning them (called only once touchdowns are armed)."""
        clock = (t - self.t_k) / self.T
        if clock >= ARM_PHASE:
            f = forces() if callable(forces) else forces
            swing = self.swing[self.k % 2]
            self.count = self.count + 1 if np.any(f[swing, 2] > self.threshold) else 0
        else:
            self.count = 0
        if self.count >= DEBOUNCE_STEPS or clock >= STEP_TIMEOUT:
            self.timeouts += self.count < DEBOUNCE_STEPS
            self.resets += 1
            self.k, self.t_k, self.count, clock = self.k + 1, t, 0, 0.0
        if self.phase == "time":
            s, rate = clock, 1.0
        else:
            p = _progress_data(self.scene, data, self.stance[self.k % 2], self.offsets)
            span = self.p_minus - self.p_plus
            s, rate = (p - self.p_plus) / span, self._xdot(data) / span * self.T
        if not 0.0 <= s < _END:
            s, rate = min(max(s, 0.0), _END), 0.0
        self.s = s
        return self.k * self.T + s * self.T, rate

    def _xdot(self, data) -> float:
        return float(data.qvel[self.scene.base_dof[0]])


class FootPlacement:
    """The ``hzd`` controller's velocity regulation: the swing legs' hip roll and hip pitch
    references are moved so that each swing toe lands

        delta = diag(K) (v - v*)     (horizontal, world x and y; m)

    further along the trunk's velocity error (Raibert's foot placement), v the trunk's velocity
    low-passed with time constant T (its oscillation within a step averages out), v* = (planned
    speed, 0), K the robot config's ``replay.placement`` (:data:`K_PLACE` where it sets none).
    The lateral term stabilizes the plan's sideways lean (under the plan's torques
    gait 1's roll grows e-fold every ~0.6 s and falls at 3.3 s; with it, it holds); the
    sagittal gain is negative (:data:`K_PLACE` says why) and holds the amble near its speed.
    A joint offset is delta / J, J = d toe / d joint (MuJoCo's Jacobian at the plan's initial
    pose; hip roll for y, hip pitch for x), ramped in with the phase, s delta / J, so the
    references stay continuous at touchdown."""

    def __init__(self, gait, scene, dt: float, offsets, gains=K_PLACE):
        self.T, self.dt, self.scene = gait.period, dt, scene
        self.gains = np.asarray(gains, float)
        self.v_star = np.array([gait.speed, 0.0])
        self.v = self.v_star.copy()
        model = scene.model
        data = mujoco.MjData(model)
        scene.set_state(data, gait.q[0], np.zeros(18))
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        self.inv = np.zeros((4, 2))  # 1 / (d y / d hip roll), 1 / (d x / d hip pitch) per leg
        jac = np.zeros((3, model.nv))
        for leg, point in enumerate(_toe_points(scene, data, offsets)):
            mujoco.mj_jac(model, data, jac, None, point, scene.toe_bodies[leg])
            roll, pitch = scene.joint_dof[3 * leg], scene.joint_dof[3 * leg + 1]
            self.inv[leg] = 1.0 / jac[1, roll], 1.0 / jac[0, pitch]
        # (12,) offsets per metre of y and of x, the swing legs' only, per step parity (the
        # stance legs of odd steps are the gait's swing legs).
        stance = np.asarray(gait.stance, bool)
        self.per_y, self.per_x = [], []
        for swing in (~stance, stance):
            y, x = np.zeros((4, 3)), np.zeros((4, 3))
            y[swing, 0], x[swing, 1] = self.inv[swing, 0], self.inv[swing, 1]
            self.per_y.append(y.reshape(12))
            self.per_x.append(x.reshape(12))
        self.vel = np.asarray(scene.base_dof[:2])

    def offset(self, data, parity: int, s: float) -> np.ndarray:
        """(12,) reference offsets at phase ``s`` of a step of ``parity`` (k mod 2)."""
        v = data.qvel[self.vel]
        self.v += (v - self.v) * (self.dt / self.T)
        delta = self.gains * (self.v - self.v_star)
        return s * (delta[1] * self.per_y[parity] + delta[0] * self.per_x[parity])


class PhaseTable:
    """B(s), dB/dtau and the planned torque of the gait's step on a grid of N + 1 phases s_j =
    j / N, N = round(T / dt) (the simulation's step: under the ``time`` phase tau - k T is a
    multiple of dt, so the grid holds every reference the controller asks for, up to the sum's
    round-off), linear in between (the ``base-x`` phase; the interpolation error is at most
    |B''| / (8 N^2), 4e-7 rad for |B''| = 10 rad at N = 400 - Gait.reference's per-call cost,
    ~1 ms, is most of a replay's).  Odd steps relabel like :meth:`Gait.reference`."""

    def __init__(self, gait, dt: float):
        self.T, self.n = gait.period, max(1, int(round(gait.period / dt)))
        tau = np.linspace(0.0, self.T * _END, self.n + 1)
        self.b, self.db = gait.reference(tau)
        self.u = gait.planned_torque(tau)
        self.relabel = np.asarray(gait.joint_relabel, float).T
        # (N + 1, 36) rows [B, dB/dtau, u*] per step parity, odd steps relabeled once here: the
        # relabeling is a signed permutation, so relabeling before or after the interpolation
        # gives the same numbers to the bit.
        even = np.concatenate([self.b, self.db, self.u], axis=1)
        odd = np.concatenate([a @ self.relabel for a in (self.b, self.db, self.u)], axis=1)
        self.rows = (even, odd)

    def at(self, k: int, s: float):
        """(B, dB/dtau, u*) (12,) each at step ``k`` (only its parity matters), phase ``s`` in
        [0, 1]."""
        x = min(max(s, 0.0), 1.0) * self.n
        j = min(int(x), self.n - 1)
        w = x - j
        rows = self.rows[k % 2]
        out = (1.0 - w) * rows[j] + w * rows[j + 1]
        return out[:12], out[12:24], out[24:]


def _toe_points(scene, data, offsets) -> np.ndarray:
    """(4, 3) world positions of the contact points (``offsets`` (4, 3) in their bodies)."""
    b = scene.toe_bodies
    return data.xpos[b] + np.einsum("nij,nj->ni", data.xmat[b].reshape(-1, 3, 3), offsets)


def _progress(scene, q, stance, offsets) -> float:
    """p = x_trunk - mean x of the stance toes at qdz's state ``q`` (MuJoCo's kinematics)."""
    data = mujoco.MjData(scene.model)
    scene.set_state(data, q, np.zeros(18))
    mujoco.mj_kinematics(scene.model, data)
    return _progress_data(scene, data, np.asarray(stance, bool), offsets)


def _progress_data(scene, data, stance, offsets) -> float:
    toes = _toe_points(scene, data, offsets)[stance, 0]
    return float(data.xpos[scene.trunk, 0] - np.mean(toes))


def phase_of(name: str, gait, scene, weight: float, dt: float, offsets):
    """The reference-time object of controller ``name`` (``offsets``: the robot's
    ``contact_offset``, each contact point in its body's frame)."""
    return StatePhase(gait, scene, weight, dt, offsets) if name == "hzd" else ClockPhase()


def uses_feedforward(name: str) -> bool:
    """Whether controller ``name`` adds the plan's torques."""
    return name in ("pd-feedforward", "hzd")


def describe(name: str) -> str:
    """One line for reports."""
    return {
        "pd": "PD law (22), the paper's: time-based references",
        "pd-feedforward": "PD law (22) plus the planned torques (not the paper's law)",
        "hzd": "HZD tracking: phase from the state, reset at touchdown, PD plus feedforward",
    }[name]
