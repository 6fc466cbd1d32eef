"""Seeded perturbations of a replay (:func:`qdz.sim.replay.replay`, ``qdz robustness``).

Each perturbation is one kind at one level, drawn from ``numpy.random.default_rng(seed)``: the
same (kind, level, seed, gait, robot) gives the same perturbation, bit for bit.  Level 0 (or 1 for
``strength``) is the nominal replay.  The kinds and what their level is:

* ``push`` (N s): an impulse J of that size on the trunk's centre of mass, a horizontal force
  F = J / :data:`PUSH_DURATION` held for PUSH_DURATION, starting at t0 = ``start`` + U(0, 2 T)
  (a random phase of the gait cycle of two steps), its direction ``direction`` degrees from +x
  (counter-clockwise), or uniform in [0, 360) when ``direction`` is 'random'.
* ``payload`` (kg): a point mass m on the trunk at r = c + U(-b, b) (c the trunk's centre of mass,
  b ``com_box``): the trunk's mass M + m, its centre of mass (M c + m r) / (M + m), its principal
  inertia plus the parallel-axis terms of both masses about the new centre (their products of
  inertia, m |r - c| ^ 2 / 4 at most, 1e-4 kg m^2 for 1 kg at 2 cm, are left out).
* ``strength`` (factor): every motor's torque is the commanded torque times the level.
* ``friction`` (coefficient): every geom's sliding friction set to the level (MuJoCo takes the
  larger of two geoms').
* ``rough`` (m): the floor replaced by a height field of independent N(0, level^2) heights on a
  :data:`TERRAIN_CELL` grid (MuJoCo interpolates linearly between them).
* ``step`` (m): a band of height ``level`` (negative: a trench), :data:`STEP_WIDTH` wide, across
  the path, its near edge U(:data:`STEP_GAP`) beyond the front toes (ahead) or behind the rear
  toes (behind), the side drawn with probability 1/2: a step up and down (the stepping gaits
  drift either way).
* ``slope`` (degrees): gravity tilted by the level about a horizontal axis of random azimuth, the
  same dynamics as a plane ground inclined by the level.
* ``noise`` (rad): the controller sees theta + N(0, level^2) and theta' + N(0, (level
  :data:`NOISE_RATE_SCALE`)^2), fresh at every step.
* ``delay`` (ms): the controller sees theta, theta' of round(level / dt) steps before.

On terrain the start state is lifted by the highest ground under the four initial toes, so no
toe starts inside the ground (the robot drops by at most that).
"""

from __future__ import annotations

import collections
import dataclasses
import math

import mujoco
import numpy as np

from qdz.errors import InputError
from qdz.sim.scene import Terrain, scene_of

KINDS = ("push", "payload", "strength", "friction", "rough", "step", "slope", "noise", "delay")
#: The level of each kind that is the nominal replay.
NOMINAL = {k: (1.0 if k == "strength" else 0.0) for k in KINDS}
#: A push's duration (s): 50 ms, a shove (shorter than a step, 0.2 s; long against the 0.5 ms
#: simulation step), so its impulse, not its force, is what counts.
PUSH_DURATION = 0.05
#: Default push start (s) and payload centre-of-mass box (m) when a config gives none: 1 s is five
#: steps of the paper's gaits, past the start's transient; 10 x 5 x 5 cm is a backpack on the
#: Vision 60's 0.9 m trunk.
PUSH_START = 1.0
COM_BOX = (0.10, 0.05, 0.05)
#: Height-field grid spacing (m): 4 cm, about twice the foot sphere's diameter (2 x 2 cm), so a
#: toe meets one facet at a time.
TERRAIN_CELL = 0.04
#: Half-extents (m) of a terrain's field about the start: 4 m ahead and behind (20 s at 0.2 m/s),
#: 2 m to either side.
TERRAIN_HALF = (4.0, 2.0)
#: A step band's width (m) and the range of its near edge's distance from the toes (m).
STEP_WIDTH = 0.3
STEP_GAP = (0.02, 0.2)
#: theta' noise per unit theta noise (1/s): a velocity differenced from encoder angles at 500 Hz
#: and filtered has ~20 times the angle's noise per second.
NOISE_RATE_SCALE = 20.0


@dataclasses.dataclass
class Perturbation:
    """One perturbation (module docstring); :func:`make` draws one."""

    kind: str
    level: float
    seed: int
    terrain: Terrain | None = None
    lift: float = 0.0
    strength: float = 1.0
    push: tuple | None = None  # (t0, force (3,))
    payload: tuple | None = None  # (mass, offset (3,) from the trunk's centre of mass)
    friction: float | None = None
    gravity: np.ndarray | None = None
    noise: float = 0.0
    delay: int = 0
    rng: np.random.Generator | None = None
    _history: collections.deque | None = None

    def apply_model(self, model: mujoco.MjModel, scene) -> None:
        """The model errors: payload, friction, gravity (the slope)."""
        if self.payload is not None:
            _add_payload(model, scene.trunk, *self.payload)
        if self.friction is not None:
            model.geom_friction[:, 0] = self.friction
        if self.gravity is not None:
            model.opt.gravity[:] = self.gravity

    def step(self, model, data, scene, t: float) -> None:
        """The push's force on the trunk at time ``t`` (zero outside its window)."""
        if self.push is None:
            return
        t0, force = self.push
        on = t0 <= t < t0 + PUSH_DURATION
        data.xfrc_applied[scene.trunk, :3] = force if on else 0.0

    def sense(self, theta, dtheta):
        """What the controller sees of theta, theta' (noise, delay)."""
        if self.noise > 0.0:
            theta = theta + self.rng.normal(0.0, self.noise, theta.shape)
            dtheta = dtheta + self.rng.normal(0.0, self.noise * NOISE_RATE_SCALE, theta.shape)
        if self.delay > 0:
            if self._history is None:
                self._history = collections.deque(maxlen=self.delay + 1)
            self._history.append((theta.copy(), dtheta.copy()))
            theta, dtheta = self._history[0]
        return theta, dtheta

    def to_dict(self) -> dict:
        out = {"kind": self.kind, "level": self.level, "seed": self.seed}
        if self.push is not None:
            out["push_time"], out["push_force"] = self.push[0], self.push[1].tolist()
        if self.payload is not None:
            out["payload_mass"], out["payload_offset"] = self.payload[0], self.payload[1].tolist()
        if self.gravity is not None:
            out["gravity"] = self.gravity.tolist()
        if self.terrain is not None:
            out["lift"] = self.lift
        return out


def make(kind: str, level: float, seed: int, gait, robot, params: dict | None = None):
    """The perturbation ``kind`` at ``level`` drawn with ``seed`` for ``gait`` on ``robot``;
    ``params``: the kind's options from the study config (``direction``, ``start``,
    ``com_box``)."""
    params = params or {}
    if kind not in KINDS:
        raise InputError(None, "perturbation", kind, "must be one of " + ", ".join(KINDS))
    level = float(level)
    if not math.isfinite(level):
        raise InputError(None, f"perturbations.{kind}.levels", level, "must be finite")
    rng = np.random.default_rng(seed)
    p = Perturbation(kind, level, int(seed), rng=rng)
    if level == NOMINAL[kind]:
        return p
    if kind == "push":
        p.push = _push(rng, level, gait, params)
    elif kind == "payload":
        box = np.asarray(params.get("com_box", COM_BOX), float)
        p.payload = (level, rng.uniform(-box, box))
    elif kind == "strength":
        p.strength = level
    elif kind == "friction":
        p.friction = level
    elif kind in ("rough", "step"):
        p.terrain, p.lift = _terrain(kind, rng, level, gait, robot)
    elif kind == "slope":
        p.gravity = _tilted_gravity(rng, level, robot)
    elif kind == "noise":
        p.noise = level
    elif kind == "delay":
        p.delay = int(round(level * 1e-3 / scene_of(robot).model.opt.timestep))
    return p


def _push(rng, level: float, gait, params: dict) -> tuple:
    start = float(params.get("start", PUSH_START))
    t0 = start + rng.uniform(0.0, 2.0 * gait.period)
    direction = params.get("direction", "random")
    angle = rng.uniform(0.0, 2 * math.pi) if direction == "random" else math.radians(direction)
    force = level / PUSH_DURATION * np.array([math.cos(angle), math.sin(angle), 0.0])
    return float(t0), force


def _add_payload(model, body: int, mass: float, offset) -> None:
    """A point mass at ``offset`` (m, world-aligned trunk frame) from the body's centre of mass
    (module docstring).  The trunk frame is taken as the inertial frame's axes (the Vision 60's
    trunk inertia is diagonal in it), the offset rotated into the principal axes."""
    m0, c0 = float(model.body_mass[body]), model.body_ipos[body].copy()
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, model.body_iquat[body])
    r = c0 + np.asarray(offset, float)
    c = (m0 * c0 + mass * r) / (m0 + mass)
    inertia = model.body_inertia[body].copy()
    for m, p in ((m0, c0 - c), (mass, r - c)):
        d = rot.reshape(3, 3).T @ p  # principal-axis components
        inertia = inertia + m * (d @ d - d * d)
    model.body_mass[body] = m0 + mass
    model.body_ipos[body] = c
    model.body_inertia[body] = inertia


def _tilted_gravity(rng, degrees: float, robot) -> np.ndarray:
    g = scene_of(robot).model.opt.gravity.copy()
    azimuth, tilt = rng.uniform(0.0, 2 * math.pi), math.radians(degrees)
    axis = np.array([-math.sin(azimuth), math.cos(azimuth), 0.0])  # uphill along the azimuth
    quat = np.zeros(4)
    mujoco.mju_axisAngle2Quat(quat, axis, tilt)
    out = np.zeros(3)
    mujoco.mju_rotVecQuat(out, g, quat)
    return out


def initial_toes(gait, robot) -> np.ndarray:
    """(4, 3) world positions of the toe bodies at the gait's initial state."""
    scene = scene_of(robot)
    data = mujoco.MjData(scene.model)
    scene.set_state(data, gait.q[0], gait.dq[0])
    mujoco.mj_kinematics(scene.model, data)
    return data.xpos[scene.toe_bodies].copy()


def _terrain(kind: str, rng, level: float, gait, robot) -> tuple[Terrain, float]:
    toes = initial_toes(gait, robot)
    cx, cy = float(gait.q[0, 0]), float(gait.q[0, 1])
    rx, ry = TERRAIN_HALF
    nx, ny = (int(round(2 * h / TERRAIN_CELL)) + 1 for h in (rx, ry))
    x = np.linspace(cx - rx, cx + rx, nx)
    if kind == "rough":
        heights = rng.normal(0.0, level, (ny, nx))
    else:
        ahead = rng.uniform() < 0.5
        gap = rng.uniform(*STEP_GAP)
        edge = toes[:, 0].max() + gap if ahead else toes[:, 0].min() - gap - STEP_WIDTH
        band = (x >= edge) & (x <= edge + STEP_WIDTH)
        heights = np.repeat(np.where(band, level, 0.0)[None], ny, axis=0)
    terrain = Terrain(heights, (rx, ry), (cx, cy))
    return terrain, max(0.0, float(np.max(_height_at(terrain, toes[:, :2]))))


def _height_at(terrain: Terrain, xy) -> np.ndarray:
    """The field's height (bilinear, as MuJoCo's triangles at the grid nodes) at points (n, 2);
    the largest of the four surrounding nodes, so the lift clears any facet."""
    h = terrain.heights
    ny, nx = h.shape
    fx = (xy[:, 0] - terrain.center[0] + terrain.half[0]) / (2 * terrain.half[0]) * (nx - 1)
    fy = (xy[:, 1] - terrain.center[1] + terrain.half[1]) / (2 * terrain.half[1]) * (ny - 1)
    i0, j0 = (
        np.clip(np.floor(fy).astype(int), 0, ny - 2),
        np.clip(np.floor(fx).astype(int), 0, nx - 2),
    )
    return np.max([h[i0, j0], h[i0 + 1, j0], h[i0, j0 + 1], h[i0 + 1, j0 + 1]], axis=0)
