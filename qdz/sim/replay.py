"""Replay of a gait in MuJoCo (CPU, C engine) under the paper's time-based PD law (22), Sec. IV.

The whole quadruped is simulated on the floor of the robot's scene (contacts, friction), from the
gait's initial state (q(0), q'(0)).  The scene sets the contact model: the Vision 60 scene uses
elliptic (isotropic Coulomb) friction cones, not MuJoCo's default pyramidal ones, whose friction
depends on the direction of sliding (assets/vision60/scene.xml says why it matters here).
Every simulation step applies

    u = -k_p (theta - B(t)) - k_d (theta' - B'(t)),

with the paper's gains k_p = 230, 230, 300 and k_d = 5 for hip roll, hip pitch and knee (all legs),
clipped by the actuators' limits.  The references switch to the next step's at t = T, relabeled:
step k uses ``joint_relabel^k @ B(s)`` (:meth:`qdz.gait.files.Gait.reference`).  No other feedback, no
heuristics: as in the paper, the gait must be stable under this open-loop-timed law.

The *touchdown timing* of every step: the time the striking toes first carry a normal force of
:data:`TOUCHDOWN_FORCE` times the robot's weight, less the planned strike t = k T.  Under law (22)
the stance legs sag by about torque / k_p, so the swing toes meet the floor before t = k T; a toe
that lands early while still moving forward lands short, and each such step gives up part of its
planned progress.  The timing says how much a plan depends on landing on time: the paper's stepping
gaits land 22-27 ms early (11-13 % of T) and drift backwards at ~0.12 m/s; of the ambles planned at
0.35 m/s, the one whose swing toes descend onto the floor at 3 m/s lands 5 ms early and walks at
0.33 m/s, three whose touchdown speed was bounded land 21-24 ms early and advance at 0.01-0.09 m/s
(BENCHMARKS.md, session 16).

A run *falls* at the first time the base height leaves +-25 % of its planned mean, |roll| or |pitch|
exceeds 0.3 rad, or the trunk touches the floor; the run stops there.  Reported: survival time,
base height and attitude bands, average forward speed, tracking RMS per joint and mean |u| per joint
type (the rows of Table II), and time series for the plots (:mod:`qdz.sim.plots`).
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import mujoco
import numpy as np

from qdz.errors import InputError
from qdz.gait.files import Gait
from qdz.robot.model import Robot

#: The paper's gains (Sec. IV) per joint type: hip roll, hip pitch, knee.
KP = (230.0, 230.0, 300.0)
KD = (5.0, 5.0, 5.0)
#: Fall criteria (the reproduction's acceptance): relative base-height band and attitude bound.
HEIGHT_BAND = 0.25
ATTITUDE_LIMIT = 0.3
#: A striking toe has touched down once its normal contact force exceeds this fraction of the robot's
#: weight m g (2.6 N for the Vision 60): a contact that carries load, not a graze, and far below a
#: stance toe's load (~130 N in the paper gaits' plans).  For gait 1 and the amble the times equal, to
#: the simulation step, those of any contact force at all (threshold 1e-12 N; session 16).
TOUCHDOWN_FORCE = 0.01
#: The stiffest contact ``replay`` accepts, in simulation steps: MuJoCo resolves a contact's time
#: constant only down to about two steps (its documentation's advice for solref).
MIN_TIMECONST_STEPS = 2
#: Samples recorded per second for plots and statistics.
RECORD_RATE = 500.0
#: Simulation steps whose references :func:`replay` evaluates in one vectorized call (and whose
#: tracking and torque statistics it sums at once): 4,096 steps are 2 s at 0.5 ms, 0.4 MB of buffers.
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
      feedforward: whether the planned torques were added to law (22) (a diagnostic).
      series: dict of recorded arrays: 't' (S,), 'theta', 'dtheta', 'ref', 'dref', 'u' (S, 12),
        'base' (S, 6), 'grf' (S, 4, 3) (world-frame contact force on each toe).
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
            "gains": {"kp": list(KP), "kd": list(KD)},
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
    """The robot's simulation scene (robot plus floor) from its config's ``scene``."""
    scene = robot.config.scene
    if scene is None:
        raise InputError(
            robot.config.file, "scene", None, "replay needs a scene (the robot on a floor)"
        )
    return mujoco.MjModel.from_xml_path(os.fspath(scene))


def replay(
    gait: Gait,
    robot: Robot,
    seconds: float = 20.0,
    *,
    kp=KP,
    kd=KD,
    feedforward: bool = False,
    contact_timeconst: float | None = None,
    video: str | os.PathLike | None = None,
    video_fps: int = 30,
    video_size: tuple[int, int] = (480, 640),
) -> Replay:
    """Simulate ``gait`` for ``seconds`` under the PD law (22) (see the module docstring).

    ``feedforward`` adds the planned torques u(t) (linear between nodes, relabeled like the
    references) to the PD law: not the paper's law (22), a diagnostic of whether a gait's failure
    comes from the PD tracking error or from the open-loop orbit itself.  ``contact_timeconst``
    sets the time constant of every contact (MuJoCo's solref[0], s; the scene's, MuJoCo's default
    0.02 s, when None), at least :data:`MIN_TIMECONST_STEPS` simulation steps: a diagnostic of
    how a replay depends on the contact's softness, which the NLP's rigid contact and impact do
    not model (a softer contact lets a fast strike skid; BENCHMARKS.md, session 19).  With
    ``video`` an MP4 is written through MuJoCo's offscreen renderer (set ``MUJOCO_GL=egl`` or
    ``osmesa`` on a headless machine), the camera following the trunk."""
    if not seconds > 0:
        raise InputError(None, "seconds", seconds, "must be positive")
    model = scene_model(robot)
    if contact_timeconst is not None:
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
    data = mujoco.MjData(model)
    names = list(robot.joint_names)
    jq = np.array([model.jnt_qposadr[model.joint(n).id] for n in names])
    jv = np.array([model.jnt_dofadr[model.joint(n).id] for n in names])
    bq = np.array([model.jnt_qposadr[model.joint(j).id] for j in _base_joint_names(robot)])
    acts = np.array([model.actuator(a).id for a in robot.actuator_names])
    gear = model.actuator_gear[acts, 0]
    kp_j = np.tile(np.asarray(kp, float), 4)
    kd_j = np.tile(np.asarray(kd, float), 4)
    lo, hi = model.actuator_ctrlrange[acts].T
    limited = model.actuator_ctrllimited[acts].astype(bool)
    lo, hi = np.where(limited, lo, -np.inf), np.where(limited, hi, np.inf)

    data.qpos[bq] = gait.q[0, :6]
    data.qpos[jq] = gait.q[0, 6:]
    data.qvel[bq] = gait.dq[0, :6]
    data.qvel[jv] = gait.dq[0, 6:]
    mujoco.mj_forward(model, data)

    trunk = model.body(robot.config.trunk or robot.spec.worldbody.bodies[0].name).id
    is_trunk = model.geom_bodyid == trunk  # (ngeom,) masks of the trunk's and the floor's geoms
    is_floor = model.geom_bodyid == 0
    toe_body = [model.site_bodyid[model.site(leg.toe).id] for leg in robot.config.legs]
    geom_leg = {
        g: i
        for i, b in enumerate(toe_body)
        for g in range(model.ngeom)
        if model.geom_bodyid[g] == b
    }

    nominal = float(np.mean(gait.q[:, 2]))
    dt = model.opt.timestep
    n_steps = int(round(seconds / dt))
    every = max(1, int(round(1.0 / (RECORD_RATE * dt))))
    rec = {k: [] for k in ("t", "theta", "dtheta", "ref", "dref", "u", "base", "grf")}
    err2 = np.zeros(12)
    n_err = 0
    u_abs = np.zeros(12)
    u_peak = 0.0
    x0 = float(data.qpos[bq[0]])
    fell, reason = False, ""
    renderer, frames, next_frame = None, [], 0.0
    if video is not None:
        renderer, camera = _renderer(model, video_size)
    f6 = np.zeros(6)
    T = gait.period
    u_lo, u_hi = lo * gear, hi * gear
    # Step k (1, 2, ...) spans [(k - 1) T, k T); the toes that swing in the gait's step strike on odd
    # k, the gait's stance toes (their relabeled images) on even k.
    strikers = (np.flatnonzero(~gait.stance), np.flatnonzero(gait.stance))
    n_strikes = int(np.floor(seconds / T + 0.5))
    touchdown = np.full((n_strikes, 2), np.nan)
    timing = [True] * n_strikes  # strike k's touchdowns still to be found
    weight = float(np.sum(model.body_mass)) * float(np.linalg.norm(model.opt.gravity))
    # The references (and planned torques) of REPLAY_CHUNK steps at a time, evaluated at once at the
    # times MuJoCo will reach (each mj_step adds the timestep to data.time, as np.add.accumulate
    # does, one addition after another); a step whose time differs evaluates its own.  The tracking
    # and torque statistics are summed over each chunk's recorded rows.
    theta_buf, ref_buf, u_buf = (np.empty((REPLAY_CHUNK, 12)) for _ in range(3))
    n_buf = 0

    def flush():
        nonlocal err2, u_abs, u_peak, n_err, n_buf
        if n_buf:
            err2 = err2 + np.sum((theta_buf[:n_buf] - ref_buf[:n_buf]) ** 2, axis=0)
            u_abs = u_abs + np.sum(np.abs(u_buf[:n_buf]), axis=0)
            u_peak = max(u_peak, float(np.max(np.abs(u_buf[:n_buf]))))
            n_err += n_buf
            n_buf = 0

    try:
        for i in range(n_steps):
            j = i % REPLAY_CHUNK
            if j == 0:
                flush()
                m = min(REPLAY_CHUNK, n_steps - i)
                times = np.add.accumulate(np.concatenate([[data.time], np.full(m - 1, dt)]))
                refs, drefs = gait.reference(times)
                planned = gait.planned_torque(times) if feedforward else None
            t = data.time
            if t == times[j]:
                ref, dref = refs[j], drefs[j]
                ff = planned[j] if feedforward else None
            else:
                ref, dref = gait.reference(t)
                ff = gait.planned_torque(t) if feedforward else None
            theta, dtheta = data.qpos[jq], data.qvel[jv]
            u = -kp_j * (theta - ref) - kd_j * (dtheta - dref)
            if feedforward:
                u = u + ff
            u = np.minimum(np.maximum(u, u_lo), u_hi)
            data.ctrl[acts] = u / gear
            theta_buf[n_buf], ref_buf[n_buf], u_buf[n_buf] = theta, ref, u
            n_buf += 1
            if i % every == 0:
                grf = _toe_forces(model, data, geom_leg, f6)
                base = data.qpos[bq].copy()
                for k, v in (
                    ("t", t),
                    ("theta", theta.copy()),
                    ("dtheta", dtheta.copy()),
                    ("ref", ref),
                    ("dref", dref),
                    ("u", u),
                    ("base", base),
                    ("grf", grf),
                ):
                    rec[k].append(v)
            if renderer is not None and t >= next_frame:
                camera.lookat[:] = data.xpos[trunk]
                renderer.update_scene(data, camera)
                frames.append(renderer.render().copy())
                next_frame += 1.0 / video_fps
            mujoco.mj_step(model, data)
            # The contacts in data are those of the state mj_step started from, at time t.
            k = math.floor(t / T + 0.5)  # the strike k T nearest to t
            if 1 <= k <= n_strikes and timing[k - 1]:
                normal = _toe_forces(model, data, geom_leg, f6)[:, 2]  # the floor's normal is z
                for j2, leg in enumerate(strikers[(k - 1) % 2]):
                    if np.isnan(touchdown[k - 1, j2]) and normal[leg] > TOUCHDOWN_FORCE * weight:
                        touchdown[k - 1, j2] = t - k * T
                timing[k - 1] = bool(np.isnan(touchdown[k - 1]).any())
            qpos = data.qpos
            z, pitch, roll = float(qpos[bq[2]]), float(qpos[bq[4]]), float(qpos[bq[5]])
            if abs(z - nominal) > HEIGHT_BAND * abs(nominal):
                fell, reason = (
                    True,
                    f"base height {z:.3f} m outside {nominal:.3f} m +- {100 * HEIGHT_BAND:.0f} %",
                )
            elif max(abs(pitch), abs(roll)) > ATTITUDE_LIMIT:
                fell, reason = (
                    True,
                    (
                        f"attitude |pitch| {abs(pitch):.2f}, |roll| {abs(roll):.2f} "
                        f"rad beyond {ATTITUDE_LIMIT}"
                    ),
                )
            elif data.ncon:
                g1, g2 = data.contact.geom1, data.contact.geom2
                if ((is_trunk[g1] & is_floor[g2]) | (is_trunk[g2] & is_floor[g1])).any():
                    fell, reason = True, "trunk touched the floor"
            if fell:
                break
        flush()
    finally:
        if renderer is not None:
            renderer.close()
    survived = float(data.time) if fell else float(seconds)
    touchdown = touchdown[
        : int(np.floor(survived / T - 0.5 + 1e-9))
    ]  # strikes whose window was simulated to its end
    series = {k: np.asarray(v) for k, v in rec.items()}
    base = series["base"]
    if video is not None:
        _write_video(video, frames, video_fps)
    return Replay(
        seconds=float(seconds),
        survived=survived,
        fell=fell,
        reason=reason,
        nominal_height=nominal,
        height_band=(float(base[:, 2].min()), float(base[:, 2].max())),
        pitch_band=(float(base[:, 4].min()), float(base[:, 4].max())),
        roll_band=(float(base[:, 5].min()), float(base[:, 5].max())),
        speed=float((data.qpos[bq[0]] - x0) / max(data.time, dt)),
        tracking_rms=np.sqrt(err2 / max(n_err, 1)),
        torque_mean=(u_abs / max(n_err, 1)).reshape(4, 3).mean(axis=0),
        torque_peak=u_peak,
        touchdown=touchdown,
        contact_timeconst=float(np.max(model.geom_solref[:, 0])),
        feedforward=bool(feedforward),
        series=series,
    )


def _toe_forces(model, data, geom_leg: dict, f6: np.ndarray) -> np.ndarray:
    """(4, 3) world-frame contact force on each toe at data's contacts (``geom_leg``: toe geom ->
    leg; ``f6``: a (6,) scratch array for ``mj_contactForce``)."""
    grf = np.zeros((4, 3))
    for c in range(data.ncon):
        con = data.contact[c]
        g1, g2 = con.geom1, con.geom2
        leg = geom_leg.get(g2, geom_leg.get(g1))
        if leg is None:
            continue
        mujoco.mj_contactForce(model, data, c, f6)
        fw = con.frame.reshape(3, 3).T @ f6[:3]  # force of geom1 on geom2, world frame
        grf[leg] += fw if g2 in geom_leg else -fw
    return grf


def _base_joint_names(robot: Robot) -> list[str]:
    """MJCF names of the six base joints (x, y, z, yaw, pitch, roll), from the quadruped's model."""
    m = robot.quad.mj_model
    by_qpos = {int(m.jnt_qposadr[j]): m.joint(j).name for j in range(m.njnt)}
    return [by_qpos[int(a)] for a in robot.quad.qpos_of[:6]]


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
