"""Replay of a gait in MuJoCo (CPU, C engine) under the paper's time-based PD law (22), Sec. IV.

The whole quadruped is simulated on the floor of the robot's replay scene (:mod:`qdz.sim.scene`:
its config's ``scene:``, or its own MJCF, free joint and all, on a floor qdz adds), from the
gait's initial state (q(0), q'(0)).  The scene sets the contact model: elliptic (isotropic
Coulomb) friction cones, not MuJoCo's default pyramidal ones, whose friction depends on the
direction of sliding (assets/vision60/scene.xml says why it matters here).  Every simulation step
applies

    u = -k_p (theta - B(t)) - k_d (theta' - B'(t)),

(the default controller, ``pd``; :mod:`qdz.sim.controllers` has the others: ``pd-feedforward``
adds the plan's torques, ``hzd`` takes the references' phase from the state, reset at every
detected touchdown),

with gains per joint type (hip roll, hip pitch, knee; all legs) from the robot config's
``replay:`` (:mod:`qdz.config`), the paper's k_p = 230, 230, 300 and k_d = 5 where it gives none,
clipped by the actuators' limits.  The references switch to the next step's at t = T, relabeled:
step k uses ``joint_relabel^k @ B(s)`` (:meth:`qdz.gait.files.Gait.reference`).  No other
feedback, no heuristics: as in the paper, the gait must be stable under this open-loop-timed law.

The *touchdown timing* of every step: the time the striking toes first carry a normal force of
:data:`TOUCHDOWN_FORCE` times the robot's weight, less the planned strike t = k T.  Under law (22)
the stance legs sag by about torque / k_p, so the swing toes meet the floor before t = k T; a toe
that lands early while still moving forward lands short, and each such step gives up part of its
planned progress.  The timing says how much a plan depends on landing on time: the paper's
stepping gaits land 22-27 ms early (11-13 % of T) and drift backwards at ~0.12 m/s; of the ambles
planned at 0.35 m/s, the one whose swing toes descend onto the floor at 3 m/s lands 5 ms early and
walks at 0.33 m/s, three whose touchdown speed is bounded land 21-24 ms early and advance at
0.01-0.09 m/s.

A run *falls* at the first time the base height leaves +-25 % of its planned mean, |roll| or |pitch|
exceeds 0.3 rad, or the trunk touches the floor; the run stops there.  Reported: survival time,
base height and attitude bands, average forward speed, tracking RMS per joint and mean |u| per joint
type (the rows of Table II), and time series for the plots (:mod:`qdz.sim.plots`), the base in
qdz's coordinates (Euler angles and their rates) whatever the scene's base joints.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import mujoco
import numpy as np

from qdz.config import PAPER_KD, PAPER_KP
from qdz.errors import InputError
from qdz.gait.files import Gait
from qdz.robot.model import Robot
from qdz.sim.controllers import (
    K_PLACE,
    FootPlacement,
    PhaseTable,
    check_controller,
    phase_of,
    uses_feedforward,
)
from qdz.sim.scene import Scene, scene_of

#: The paper's gains (Sec. IV) per joint type: hip roll, hip pitch, knee; a robot config's
#: ``replay:`` may set its own.
KP = PAPER_KP
KD = PAPER_KD
#: Fall criteria (the reproduction's acceptance): relative base-height band and attitude bound.
HEIGHT_BAND = 0.25
ATTITUDE_LIMIT = 0.3
#: A striking toe has touched down once its normal contact force exceeds this fraction of the
#: robot's weight m g (2.6 N for the Vision 60): a contact that carries load, not a graze, and far
#: below a stance toe's load (~130 N in the paper gaits' plans).  For gait 1 and the amble the
#: times equal, to the simulation step, those of any contact force at all (threshold 1e-12 N).
TOUCHDOWN_FORCE = 0.01
#: The stiffest contact ``replay`` accepts, in simulation steps: MuJoCo resolves a contact's time
#: constant only down to about two steps (its documentation's advice for solref).
MIN_TIMECONST_STEPS = 2
#: Samples recorded per second for plots and statistics.
RECORD_RATE = 500.0
#: Simulation steps whose references :func:`replay` evaluates in one vectorized call (and whose
#: tracking and torque statistics it sums at once): 4,096 steps are 2 s at 0.5 ms, 0.4 MB of
#: buffers.
REPLAY_CHUNK = 4096
JOINT_TYPES = ("hip roll", "hip pitch", "knee")


@dataclasses.dataclass(frozen=True)
class Replay:
    """The outcome of :func:`replay`.

    Attributes:
      seconds: requested duration (s).  survived: time simulated before a fall, or ``seconds``.
      fell: bool.  reason: why it fell ('' if not).
      nominal_height: planned mean base height (m).  height_band: (min, max) base height.
      roll_band, pitch_band: (min, max) (rad).  speed: average forward speed (m/s).
      tracking_rms: (12,) RMS of theta - B(t) per joint (rad).
      torque_mean: (3,) mean |u| per joint type over all legs and the whole run (N m; Table II).
      torque_peak: () largest |u| applied (N m).
      touchdown: (steps, 2) touchdown time of the two striking toes of each completed step k = 1, 2,
        ... (in leg order), less the planned strike k T (s; negative: early; NaN: no touchdown
        within half a step of k T; -T/2: the toe was already on the floor half a step before).
      contact_timeconst: () the contacts' time constant (s; MuJoCo's solref[0]) the run used.
      feedforward: whether the planned torques were added to the PD law.
      controller: the controller's name (:data:`qdz.sim.controllers.CONTROLLERS`).
      phase: how its references' time was found: 'clock', 'time' or 'base-x'.
      resets: the touchdowns the ``hzd`` controller detected (steps it ended; 0 for the others).
      timeouts: of those, the steps ended without a touchdown (:data:`STEP_TIMEOUT`).
      perturbation: what :mod:`qdz.sim.perturb` changed ({} for none).
      series: dict of recorded arrays: 't' (S,), 'theta', 'dtheta', 'ref', 'dref', 'u' (S, 12),
        'base', 'dbase' (S, 6) (qdz's base coordinates and their rates), 'grf' (S, 4, 3)
        (world-frame contact force on each toe).
      kp, kd: (3,) the gains used per joint type.  scene: what the scene was made from.
      placement: (K_x, K_y) the ``hzd`` controller's foot-placement gains (s; None for the others).
    """

    seconds: float
    survived: float
    fell: bool
    reason: str
    nominal_height: float
    height_band: tuple
    roll_band: tuple
    pitch_band: tuple
    speed: float
    tracking_rms: np.ndarray
    torque_mean: np.ndarray
    torque_peak: float
    touchdown: np.ndarray
    contact_timeconst: float
    feedforward: bool
    series: dict
    kp: tuple = KP
    kd: tuple = KD
    scene: str = ""
    controller: str = "pd"
    phase: str = "clock"
    resets: int = 0
    timeouts: int = 0
    perturbation: dict = dataclasses.field(default_factory=dict)
    placement: tuple | None = None

    def to_dict(self) -> dict:
        return {
            "seconds": self.seconds,
            "survived": self.survived,
            "fell": self.fell,
            "reason": self.reason,
            "nominal_height": self.nominal_height,
            "height_band": list(self.height_band),
            "roll_band": list(self.roll_band),
            "pitch_band": list(self.pitch_band),
            "speed": self.speed,
            "tracking_rms": self.tracking_rms.tolist(),
            "torque_mean": dict(zip(JOINT_TYPES, self.torque_mean.tolist())),
            "torque_peak": self.torque_peak,
            "touchdown": self.touchdown_summary(),
            "contact_timeconst": self.contact_timeconst,
            "feedforward": self.feedforward,
            "controller": self.controller,
            "phase": self.phase,
            "resets": self.resets,
            "timeouts": self.timeouts,
            "perturbation": self.perturbation,
            "gains": {"kp": list(self.kp), "kd": list(self.kd)},
            "placement": None if self.placement is None else list(self.placement),
            "scene": self.scene,
        }

    def touchdown_summary(self) -> dict:
        """The touchdown timing in ms (see the module docstring): mean, earliest and latest over
        the completed steps' strikes, and how many strikes found no floor."""
        td = self.touchdown.reshape(-1)
        hit = td[np.isfinite(td)] * 1e3
        if hit.size == 0:
            return {
                "strikes": int(td.size),
                "missed": int(td.size),
                "mean_ms": None,
                "earliest_ms": None,
                "latest_ms": None,
            }
        return {
            "strikes": int(td.size),
            "missed": int(td.size - hit.size),
            "mean_ms": float(np.mean(hit)),
            "earliest_ms": float(np.min(hit)),
            "latest_ms": float(np.max(hit)),
        }


def scene_model(robot: Robot) -> mujoco.MjModel:
    """The robot's replay scene's model (robot plus floor; :func:`qdz.sim.scene.scene_of`)."""
    return scene_of(robot).model


def parse_gains(flag: str, text: str, positive: bool) -> tuple[float, float, float]:
    """``--kp``/``--kd`` text 'A,B,C' -> (hip roll, hip pitch, knee) gains, finite and positive
    (``positive``, k_p) or not negative (k_d); else one InputError naming ``flag``."""
    try:
        gains = tuple(float(v) for v in text.split(","))
    except ValueError:
        gains = ()
    if len(gains) != 3:
        raise InputError(
            None, flag, text, "must be three numbers A,B,C (hip roll, hip pitch, knee)"
        )
    return tuple(_gains(flag, gains, positive).tolist())


def _gains(name: str, value, positive: bool) -> np.ndarray:
    """Gains per joint type (3,) checked: finite, positive (k_p) or not negative (k_d)."""
    try:
        g = np.asarray(value, float) if np.ndim(value) else np.full(3, float(value))
    except (TypeError, ValueError):
        g = np.full(0, np.nan)
    ok = g.shape == (3,) and np.all(np.isfinite(g)) and np.all(g > 0 if positive else g >= 0)
    if not ok:
        what = "positive" if positive else "not negative"
        shown = value if isinstance(value, str) else repr(value)
        raise InputError(None, name, shown, f"must be three finite gains, {what}")
    return g


def parse_placement(flag: str, text: str) -> tuple[float, float]:
    """``--placement`` text 'KX,KY' -> the foot-placement gains, two finite numbers; else one
    InputError naming ``flag``."""
    try:
        gains = tuple(float(v) for v in text.split(","))
    except ValueError:
        gains = ()
    if len(gains) != 2 or not all(math.isfinite(g) for g in gains):
        raise InputError(None, flag, text, "must be two finite numbers KX,KY (s)")
    return gains


def _placement(value) -> np.ndarray:
    """Foot-placement gains (K_x, K_y) checked: two finite numbers; None: :data:`K_PLACE`."""
    if value is None:
        return K_PLACE.copy()
    try:
        g = np.asarray(value, float)
    except (TypeError, ValueError):
        g = np.full(0, np.nan)
    if g.shape != (2,) or not np.all(np.isfinite(g)):
        raise InputError(None, "placement", value, "must be two finite gains (K_x, K_y) in s")
    return g


def replay(
    gait: Gait,
    robot: Robot,
    seconds: float = 20.0,
    *,
    kp=None,
    kd=None,
    placement=None,
    feedforward: bool = False,
    controller: str | None = None,
    perturbation=None,
    contact_timeconst: float | None = None,
    video: str | os.PathLike | None = None,
    video_fps: int = 30,
    video_size: tuple[int, int] = (480, 640),
    record: bool = True,
) -> Replay:
    """Simulate ``gait`` for ``seconds`` under a controller (see the module docstring).

    ``controller``: one of :data:`qdz.sim.controllers.CONTROLLERS`, default ``pd``, the paper's
    law (22).  ``feedforward=True`` is the deprecated spelling of ``controller='pd-feedforward'``
    (the planned torques u(t), linear between nodes, added to law (22): whether a gait's failure
    comes from the PD tracking error or from the open-loop orbit itself).  ``perturbation``: a
    :class:`qdz.sim.perturb.Perturbation` (a push, model error, friction, terrain, sensor noise
    or delay), None for the nominal replay.  ``kp``, ``kd``: the gains per joint type (hip roll,
    hip pitch, knee; three numbers, or one for all three), default the robot config's
    ``replay:`` (the paper's where it sets none).  ``placement``: the ``hzd`` controller's
    foot-placement gains (K_x, K_y) (s), default the robot config's ``replay.placement``
    (:data:`qdz.sim.controllers.K_PLACE` where it sets none).  ``contact_timeconst`` sets the
    time constant of every contact (MuJoCo's solref[0], s; the scene's, MuJoCo's default 0.02 s,
    when None), at least :data:`MIN_TIMECONST_STEPS` simulation steps: a diagnostic of how a
    replay depends on the contact's softness, which the NLP's rigid contact and impact do not
    model.  With ``video`` an MP4 is written through MuJoCo's offscreen renderer (set
    ``MUJOCO_GL=egl`` or ``osmesa`` on a headless machine), the camera following the trunk.
    ``record=False`` keeps no time series and no touchdown timing (``series`` is empty,
    ``touchdown`` has no rows) and takes the height and attitude bands from every step's fall
    test instead of the 500 Hz samples: what the robustness study reads, for less work a step
    (docs/decisions.md#replay-cost)."""
    if not seconds > 0:
        raise InputError(None, "seconds", seconds, "must be positive")
    name = check_controller(controller or ("pd-feedforward" if feedforward else "pd"))
    if feedforward and name != "pd-feedforward":
        raise InputError(None, "feedforward", feedforward, f"contradicts controller '{name}'")
    kp = _gains("kp", robot.config.replay_kp if kp is None else kp, positive=True)
    kd = _gains("kd", robot.config.replay_kd if kd is None else kd, positive=False)
    placement = _placement(robot.config.replay_placement if placement is None else placement)
    terrain = None if perturbation is None else perturbation.terrain
    scene = scene_of(robot, terrain=terrain)
    model = scene.model
    _set_timeconst(model, contact_timeconst)
    if perturbation is not None:
        perturbation.apply_model(model, scene)
    data = mujoco.MjData(model)
    q0 = np.array(gait.q[0], float)
    q0[2] += 0.0 if perturbation is None else perturbation.lift
    scene.set_state(data, q0, gait.dq[0])
    mujoco.mj_forward(model, data)
    n_steps = int(round(seconds / model.opt.timestep))
    offsets = robot.contact_offset
    law = _Law(gait, scene, kp, kd, placement, name, n_steps, perturbation, offsets)
    timing = _Touchdown(gait, scene, seconds)
    renderer = None if video is None else _renderer(model, video_size)
    try:
        reason, rec, x0 = _run(
            gait, scene, data, law, timing, renderer, video_fps, perturbation, record or video
        )
    finally:
        if renderer is not None:
            renderer[0].close()
    if video is not None:
        _write_video(video, rec.frames, video_fps)
    return _outcome(gait, scene, data, law, timing, rec, seconds, reason, x0, perturbation)


def _run(gait, scene, data, law, timing, renderer, fps, perturbation, record: bool):
    """The simulation loop: (why it fell or '', the recorder, the trunk's initial x).  Without
    ``record`` the recorder keeps only the bands of the fall test's values."""
    model = scene.model
    every = max(1, int(round(1.0 / (RECORD_RATE * model.opt.timestep)))) if record else 0
    rec = _Recorder(scene)
    bands = None if record else rec.bands
    nominal = float(np.mean(gait.q[:, 2]))
    contacts = _Contacts(scene)
    contacts.read(data)  # mj_forward's contacts of the initial state
    x0 = float(data.qpos[scene.base_qpos[0]])
    reason, next_frame = "", 0.0
    ctrl, acts, gear, strength = data.ctrl, scene.actuators, law.gear, law.strength
    for i in range(law.n_steps):
        t = data.time
        u, theta, dtheta, ref, dref = law.control(i, t, data, contacts)
        ctrl[acts] = u / gear if strength == 1.0 else strength * u / gear
        if perturbation is not None:
            perturbation.step(model, data, scene, t)
        if every and i % every == 0:
            rec.record(data, t, theta, dtheta, ref, dref, u, contacts.forces())
        if renderer is not None and t >= next_frame:
            r, camera = renderer
            camera.lookat[:] = data.xpos[scene.trunk]
            r.update_scene(data, camera)
            rec.frames.append(r.render().copy())
            next_frame += 1.0 / fps
        mujoco.mj_step(model, data)
        # The contacts in data are those of the state mj_step started from, at time t: the ones
        # the next step's controller sees.
        contacts.read(data)
        if record:
            timing.update(t, contacts)
        reason = _fall(scene, data, nominal, contacts, bands)
        if reason:
            break
    law.flush()
    return reason, rec, x0


def _outcome(gait, scene, data, law, timing, rec, seconds, reason, x0, perturbation) -> Replay:
    model, dt = scene.model, scene.model.opt.timestep
    fell = bool(reason)
    survived = float(data.time) if fell else float(seconds)
    series = rec.series()
    recorded = len(series["t"]) > 0  # every recorded run samples its first step
    if recorded:
        base = series["base"]
        bands = [(float(base[:, i].min()), float(base[:, i].max())) for i in (2, 4, 5)]
    else:
        bands = list(zip(*rec.bands))
    return Replay(
        seconds=float(seconds),
        survived=survived,
        fell=fell,
        reason=reason,
        nominal_height=float(np.mean(gait.q[:, 2])),
        height_band=bands[0],
        pitch_band=bands[1],
        roll_band=bands[2],
        speed=float((data.qpos[scene.base_qpos[0]] - x0) / max(data.time, dt)),
        tracking_rms=np.sqrt(law.err2 / max(law.n, 1)),
        torque_mean=(law.u_abs / max(law.n, 1)).reshape(4, 3).mean(axis=0),
        torque_peak=law.u_peak,
        touchdown=timing.completed(survived) if recorded else np.zeros((0, 2)),
        contact_timeconst=float(np.max(model.geom_solref[:, 0])),
        feedforward=law.feedforward,
        series=series,
        kp=tuple(law.kp[:3].tolist()),
        kd=tuple(law.kd[:3].tolist()),
        scene=scene.source,
        controller=law.name,
        phase=law.phase.phase,
        resets=int(law.phase.resets),
        timeouts=int(getattr(law.phase, "timeouts", 0)),
        perturbation={} if perturbation is None else perturbation.to_dict(),
        placement=None if law.place is None else tuple(law.place.gains.tolist()),
    )


def _set_timeconst(model: mujoco.MjModel, contact_timeconst: float | None) -> None:
    """Every geom's contact time constant (solref[0]) set to ``contact_timeconst`` (s), checked."""
    if contact_timeconst is None:
        return
    least = MIN_TIMECONST_STEPS * model.opt.timestep
    if not (np.isfinite(contact_timeconst) and contact_timeconst >= least):
        raise InputError(
            None,
            "contact_timeconst",
            contact_timeconst,
            f"must be at least {least:g} s ({MIN_TIMECONST_STEPS} simulation steps of "
            f"{model.opt.timestep:g} s; a stiffer contact is not resolved)",
        )
    model.geom_solref[:, 0] = contact_timeconst


def _fall(scene: Scene, data, nominal: float, contacts, bands=None) -> str:
    """Why the run falls at ``data``'s state ('' while it does not): the module docstring.
    ``bands``: [lo, hi] lists of (height, pitch, roll) widened to this state's, or None."""
    z, pitch, roll = scene.height_pitch_roll(data.qpos)
    if bands is not None:  # comparisons, not min/max calls: this runs every step
        lo, hi = bands
        for k, v in enumerate((z, pitch, roll)):
            if v < lo[k]:
                lo[k] = v
            if v > hi[k]:
                hi[k] = v
    if abs(z - nominal) > HEIGHT_BAND * abs(nominal):
        return f"base height {z:.3f} m outside {nominal:.3f} m +- {100 * HEIGHT_BAND:.0f} %"
    if max(abs(pitch), abs(roll)) > ATTITUDE_LIMIT:
        return (
            f"attitude |pitch| {abs(pitch):.2f}, |roll| {abs(roll):.2f} rad beyond {ATTITUDE_LIMIT}"
        )
    if contacts.trunk_on_floor():
        return "trunk touched the floor"
    return ""


class _Contacts:
    """The contacts of ``data``'s last forward pass, read once per simulation step: whether the
    trunk touches the floor, and the world-frame contact force on each toe (:meth:`forces`),
    computed on first use and kept until the next :meth:`read` (the controller, the recorder and
    the touchdown timing share it).  A step has a handful of contacts (4 on gait 1 standing), so
    plain Python on lists beats NumPy's per-call overhead: the trunk test 6-8 us against 38-48
    us with NumPy arrays, the forces 48-83 us against 83-158 us one ``mj_contactForce`` at a time
    and 234 us as NumPy arrays (2-core EPYC under a load of ~9; docs/decisions.md#replay-cost)."""

    def __init__(self, scene: Scene):
        model = scene.model
        self.model = model
        body = model.geom_bodyid
        leg_of = np.full(model.ngeom, -1)  # toe geom -> leg, else -1
        for leg, b in enumerate(scene.toe_bodies):
            leg_of[body == b] = leg
        self.leg_of = leg_of.tolist()
        trunk, floor = np.flatnonzero(body == scene.trunk), np.flatnonzero(body == 0)
        # geom pairs of the trunk and the world (the floor, a terrain), either order
        self.trunk_floor = {(int(a), int(b)) for a in trunk for b in floor}
        self.trunk_floor |= {(b, a) for a, b in self.trunk_floor}
        self.elliptic = model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
        self.f6 = np.zeros(6)
        self.data, self.geom, self._grf = None, [], None

    def read(self, data) -> None:
        self.data, self._grf = data, None
        self.geom = data.contact.geom.tolist() if data.ncon else []

    def trunk_on_floor(self) -> bool:
        pairs = self.trunk_floor
        return any((a, b) in pairs for a, b in self.geom)

    def forces(self) -> np.ndarray:
        """(4, 3) world-frame contact force on each toe."""
        if self._grf is None:
            self._grf = (
                _toe_forces(self.data, self.geom, self.leg_of)
                if self.elliptic
                else _toe_forces_pyramid(self.model, self.data, self.geom, self.leg_of, self.f6)
            )
        return self._grf


class _Law:
    """The controller's PD law at every step (:mod:`qdz.sim.controllers`), and the tracking and
    torque statistics of the run.

    Under the clock (``pd``, ``pd-feedforward``) the references (and planned torques) of
    REPLAY_CHUNK steps at a time are evaluated at once at the times MuJoCo will reach (each
    mj_step adds the timestep to data.time, as np.add.accumulate does, one addition after
    another); a step whose reference time differs evaluates its own.  ``hzd`` reads its phase
    table (:class:`qdz.sim.controllers.PhaseTable`) instead, and no chunk is evaluated for it.
    The tracking and torque statistics are summed over each chunk's rows.  A perturbation's sensors
    (noise, delay) change the theta, theta' the law sees, its motor strength the torque applied;
    the statistics are of the true theta and the commanded u."""

    def __init__(self, gait, scene, kp, kd, placement, name, n_steps: int, perturbation, offsets):
        model, acts = scene.model, scene.actuators
        self.gait, self.scene, self.n_steps, self.name = gait, scene, n_steps, name
        self.feedforward = uses_feedforward(name)
        self.perturbation = perturbation
        self.strength = 1.0 if perturbation is None else perturbation.strength
        self.dt = model.opt.timestep
        weight = float(np.sum(model.body_mass)) * float(np.linalg.norm(model.opt.gravity))
        self.phase = phase_of(name, gait, scene, weight, self.dt, offsets)
        hzd = name == "hzd"
        self.place = FootPlacement(gait, scene, self.dt, offsets, placement) if hzd else None
        self.table = PhaseTable(gait, self.dt) if hzd else None
        self.gear = model.actuator_gear[acts, 0]
        self.kp, self.kd = np.tile(kp, 4), np.tile(kd, 4)
        self.neg_kp = -self.kp
        self.joint_qpos, self.joint_dof = scene.joint_qpos, scene.joint_dof
        lo, hi = model.actuator_ctrlrange[acts].T
        limited = model.actuator_ctrllimited[acts].astype(bool)
        lo, hi = np.where(limited, lo, -np.inf), np.where(limited, hi, np.inf)
        self.u_lo, self.u_hi = lo * self.gear, hi * self.gear
        self.buf = [np.empty((REPLAY_CHUNK, 12)) for _ in range(3)]  # theta, ref, u
        self.theta_buf, self.ref_buf, self.u_buf = self.buf
        self.n_buf, self.n, self.u_peak = 0, 0, 0.0
        self.err2, self.u_abs = np.zeros(12), np.zeros(12)

    def control(self, i: int, t: float, data, contacts):
        """(u, theta, theta', ref, ref') at step ``i``, time ``t`` (``contacts``: a
        :class:`_Contacts` of ``data``)."""
        j = i % REPLAY_CHUNK
        if j == 0:
            self.flush()
            if self.table is None:
                m = min(REPLAY_CHUNK, self.n_steps - i)
                self.times = np.add.accumulate(np.concatenate([[t], np.full(m - 1, self.dt)]))
                self.refs, self.drefs = self.gait.reference(self.times)
                self.planned = self.gait.planned_torque(self.times) if self.feedforward else None
        ff = None
        if self.table is not None:
            phase = self.phase
            _, rate = phase.time(t, data, contacts.forces)
            parity = phase.k % 2
            ref, dref, ff = self.table.at(parity, phase.s)
            dref = dref * rate
            ref = ref + self.place.offset(data, parity, phase.s)
        else:
            tau, rate = self.phase.time(t, data, None)
            if tau == self.times[j] and rate == 1.0:
                ref, dref = self.refs[j], self.drefs[j]
                ff = self.planned[j] if self.feedforward else None
            else:
                ref, dref = self.gait.reference(tau)
                dref = dref * rate
                ff = self.gait.planned_torque(tau) if self.feedforward else None
        theta, dtheta = data.qpos[self.joint_qpos], data.qvel[self.joint_dof]
        seen, dseen = theta, dtheta
        if self.perturbation is not None:
            seen, dseen = self.perturbation.sense(theta, dtheta)
        u = self.neg_kp * (seen - ref) - self.kd * (dseen - dref)
        if ff is not None:
            u += ff
        np.maximum(u, self.u_lo, out=u)
        np.minimum(u, self.u_hi, out=u)
        n = self.n_buf
        self.theta_buf[n], self.ref_buf[n], self.u_buf[n] = theta, ref, u
        self.n_buf = n + 1
        return u, theta, dtheta, ref, dref

    def flush(self) -> None:
        if self.n_buf:
            theta, ref, u = (b[: self.n_buf] for b in self.buf)
            self.err2 = self.err2 + np.sum((theta - ref) ** 2, axis=0)
            self.u_abs = self.u_abs + np.sum(np.abs(u), axis=0)
            self.u_peak = max(self.u_peak, float(np.max(np.abs(u))))
            self.n += self.n_buf
            self.n_buf = 0


class _Touchdown:
    """The touchdown timing (module docstring).  Step k (1, 2, ...) spans [(k - 1) T, k T); the
    toes that swing in the gait's step strike on odd k, the gait's stance toes (their relabeled
    images) on even k."""

    def __init__(self, gait: Gait, scene: Scene, seconds: float):
        model = scene.model
        self.model, self.T = model, gait.period
        self.strikers = (np.flatnonzero(~gait.stance), np.flatnonzero(gait.stance))
        self.n_strikes = int(np.floor(seconds / self.T + 0.5))
        self.touchdown = np.full((self.n_strikes, 2), np.nan)
        self.open = [True] * self.n_strikes  # strike k's touchdowns still to be found
        self.weight = float(np.sum(model.body_mass)) * float(np.linalg.norm(model.opt.gravity))

    def update(self, t: float, contacts) -> None:
        k = math.floor(t / self.T + 0.5)  # the strike k T nearest to t
        if 1 <= k <= self.n_strikes and self.open[k - 1]:
            normal = contacts.forces()[:, 2]  # the floor's normal is z
            for j, leg in enumerate(self.strikers[(k - 1) % 2]):
                if (
                    np.isnan(self.touchdown[k - 1, j])
                    and normal[leg] > TOUCHDOWN_FORCE * self.weight
                ):
                    self.touchdown[k - 1, j] = t - k * self.T
            self.open[k - 1] = bool(np.isnan(self.touchdown[k - 1]).any())

    def completed(self, survived: float) -> np.ndarray:
        """The strikes whose window was simulated to its end."""
        return self.touchdown[: int(np.floor(survived / self.T - 0.5 + 1e-9))]


class _Recorder:
    """The time series of :class:`Replay`, at RECORD_RATE, the base in qdz's coordinates."""

    KEYS = ("t", "theta", "dtheta", "ref", "dref", "u", "base", "dbase", "grf")

    def __init__(self, scene: Scene):
        self.scene = scene
        self.rows = {k: [] for k in self.KEYS}
        self.frames = []
        # lo and hi of (height, pitch, roll) over every step, kept when no series is recorded
        self.bands = [[math.inf] * 3, [-math.inf] * 3]

    def record(self, data, t, theta, dtheta, ref, dref, u, grf) -> None:
        q, dq = self.scene.state(data)
        values = (t, theta.copy(), dtheta.copy(), ref, dref, u, q[:6], dq[:6], grf)
        for k, v in zip(self.KEYS, values):
            self.rows[k].append(v)

    def series(self) -> dict:
        out = {k: np.asarray(v) for k, v in self.rows.items()}
        if self.scene.free and len(out["base"]):
            # Euler angles from quaternions lie in (-pi, pi]; hinges are continuous: unwrap.
            out["base"][:, 3:] = np.unwrap(out["base"][:, 3:], axis=0)
        return out


def _toe_forces(data, geom: list, leg_of: list) -> np.ndarray:
    """(4, 3) world-frame contact force on each toe at data's contacts (``geom``: their geom
    pairs; ``leg_of``: geom -> leg or -1), for elliptic cones: a contact's force in its frame is
    then efc_force[efc_address : efc_address + dim] (normal, then tangents), what
    ``mj_contactForce`` copies; rotated to the world by the contact frame (its rows are the
    normal and the tangents) and counted as the force of geom1 on geom2 (negated where the toe is
    geom1)."""
    grf = [[0.0, 0.0, 0.0] for _ in range(4)]
    if geom:
        con, efc = data.contact, data.efc_force
        adr, dim, frame = con.efc_address.tolist(), con.dim.tolist(), con.frame.tolist()
        for c, (g1, g2) in enumerate(geom):
            l2 = leg_of[g2]
            leg = l2 if l2 >= 0 else leg_of[g1]
            a = adr[c]
            if leg < 0 or a < 0:
                continue
            n = dim[c]
            f0 = float(efc[a])
            f1 = float(efc[a + 1]) if n > 1 else 0.0
            f2 = float(efc[a + 2]) if n > 2 else 0.0
            r = frame[c]
            w = (
                r[0] * f0 + r[3] * f1 + r[6] * f2,
                r[1] * f0 + r[4] * f1 + r[7] * f2,
                r[2] * f0 + r[5] * f1 + r[8] * f2,
            )
            row = grf[leg]
            sign = 1.0 if l2 >= 0 else -1.0
            for k in range(3):
                row[k] += sign * w[k]
    return np.array(grf)


def _toe_forces_pyramid(model, data, geom: list, leg_of: list, f6: np.ndarray) -> np.ndarray:
    """:func:`_toe_forces` for pyramidal cones, through ``mj_contactForce`` (which decodes the
    pyramid's edge forces), one contact at a time."""
    grf = np.zeros((4, 3))
    for c, (g1, g2) in enumerate(geom):
        leg = leg_of[g2] if leg_of[g2] >= 0 else leg_of[g1]
        if leg < 0:
            continue
        mujoco.mj_contactForce(model, data, c, f6)
        fw = data.contact.frame[c].reshape(3, 3).T @ f6[:3]  # geom1 on geom2, world frame
        grf[leg] += fw if leg_of[g2] >= 0 else -fw
    return grf


def _renderer(model, size):
    try:
        renderer = mujoco.Renderer(model, height=size[0], width=size[1])
    except Exception as exc:  # noqa: BLE001  (GL back ends raise various types)
        raise InputError(
            None,
            "--video",
            None,
            f"MuJoCo's offscreen renderer is not available ({exc}); on a headless machine set "
            "MUJOCO_GL=osmesa (Debian: libosmesa6) or MUJOCO_GL=egl",
        ) from None
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.distance = 2.2
    camera.azimuth = 140.0
    camera.elevation = -20.0
    return renderer, camera


def _write_video(path, frames, fps) -> None:
    try:
        import imageio.v2 as imageio
    except ImportError:
        raise InputError(
            None,
            "--video",
            os.fspath(path),
            "writing MP4 needs imageio and imageio-ffmpeg (pip install 'qdz[video]')",
        ) from None
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.mp4")
    with imageio.get_writer(tmp, fps=fps, codec="libx264", quality=7, macro_block_size=8) as w:
        for f in frames:
            w.append_data(f)
    os.replace(tmp, path)
