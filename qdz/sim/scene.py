"""The replay scene: the robot's own MJCF on a floor, and the map between qdz's coordinates and
the scene's base (six base joints, or the MJCF's free joint).

Two kinds of scene:

* The robot config's ``scene:`` (the Vision 60's ``assets/vision60/scene.xml``), used as it is: an
  MJCF of the robot plus a floor whose trunk has qdz's six base joints (slides x, y, z; hinges z,
  y, x) under the names of qdz's model, at the trunk origin.
* Otherwise the robot's own MJCF (``asset:``) as it ships, built with :class:`mujoco.MjSpec`: its
  trunk keeps its free joint (or its six base joints, with the trunk's ``pos`` zeroed as qdz's model
  does), the world's own planes (a floor at z = 0, as MuJoCo Menagerie's models have) are removed,
  and qdz adds its floor at z = -r, r the robot's foot-sphere radius
  (:attr:`qdz.robot.model.Robot.contact_radius`, the same on all four legs): the plan puts a stance
  contact point, the sphere's centre, at height 0, so the sphere then touches the floor.
  Keyframes stay: the free joint and every other joint are the MJCF's own, so their qpos fit.

A built scene's contact and integration settings are the Vision 60 scene's (:data:`FLOOR` and
:data:`OPTIONS`), which its replays are measured with: elliptic friction cones (isotropic Coulomb
friction; ``assets/vision60/scene.xml`` says why the pyramidal default biases a replay), impratio
100, and a 0.5 ms step with MuJoCo's implicitfast integrator.  The MJCF's own options other than
those (gravity among them) are kept.

Coordinates.  qdz's base is q = (x, y, z, yaw, pitch, roll), the orientation intrinsic Z-Y-X Euler
angles, R = Rz(yaw) Ry(pitch) Rx(roll), with q' their rates.  A MuJoCo free joint's qpos is the
body's position and unit quaternion (w, x, y, z); its qvel is the linear velocity in the world frame
and the angular velocity in the body frame (MuJoCo's convention; tests/test_replay.py checks both
against MuJoCo's kinematics of the six base joints).  The body
frame's angular velocity of Euler rates is omega = E(pitch, roll) q'[3:6] (:func:`body_rates`); the
map back (:func:`euler_rates`) is singular at pitch +-pi/2 only, beyond any replay (a replay falls
at |pitch| > 0.3 rad).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import weakref
from pathlib import Path

import mujoco
import numpy as np

from qdz.errors import InputError
from qdz.robot.model import GEOMETRY_TOL, Robot, compile_spec, load_mjcf

_FREE = mujoco.mjtJoint.mjJNT_FREE
#: The floor qdz adds to a built scene: the Vision 60 scene's (``assets/vision60/scene.xml``).
#: friction 0.6 is the paper's friction coefficient (MuJoCo takes the larger of two geoms'
#: frictions, so a foot's own larger friction wins); condim 3 is a point contact with Coulomb
#: friction, the contact of the gait NLP.  contype/conaffinity 1 is MuJoCo's default, so the
#: floor collides with every geom the MJCF lets collide.
FLOOR = {
    "friction": (0.6, 0.005, 0.0001),
    "condim": 3,
    "contype": 1,
    "conaffinity": 1,
    "size": (0.0, 0.0, 0.05),
}
#: A built scene's simulation options, the Vision 60 scene's: 0.5 ms steps (the PD law (22) is
#: applied every step; the knee's k_p = 300 N m/rad against a 0.2 kg shank), implicitfast,
#: elliptic cones with impratio 100 (friction constraints 100 times stiffer than the normal ones, so
#: a stance toe holds instead of creeping; MuJoCo Menagerie's quadrupeds' setting).
OPTIONS = {
    "timestep": 0.0005,
    "integrator": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
    "cone": mujoco.mjtCone.mjCONE_ELLIPTIC,
    "impratio": 100.0,
}


# --------------------------------------------------------------------------------------------
# Euler angles <-> quaternions and angular velocities


def euler_quat(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """The unit quaternion (w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def quat_euler(quat) -> np.ndarray:
    """(yaw, pitch, roll) of a quaternion (w, x, y, z), any norm; yaw and roll in (-pi, pi],
    pitch in [-pi/2, pi/2]."""
    w, x, y, z = np.asarray(quat, float) / np.linalg.norm(quat)
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    pitch = math.asin(min(1.0, max(-1.0, 2 * (w * y - x * z))))
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    return np.array([yaw, pitch, roll])


def _rate_matrix(pitch: float, roll: float) -> np.ndarray:
    """E with omega_body = E (yaw', pitch', roll') for R = Rz(yaw) Ry(pitch) Rx(roll)."""
    sp, cp = math.sin(pitch), math.cos(pitch)
    sr, cr = math.sin(roll), math.cos(roll)
    return np.array([[-sp, 0.0, 1.0], [cp * sr, cr, 0.0], [cp * cr, -sr, 0.0]])


def body_rates(euler, euler_dot) -> np.ndarray:
    """The body-frame angular velocity (3,) of Euler angles (yaw, pitch, roll) moving at
    ``euler_dot``."""
    return _rate_matrix(euler[1], euler[2]) @ np.asarray(euler_dot, float)


def euler_rates(euler, omega_body) -> np.ndarray:
    """(yaw', pitch', roll') of a body-frame angular velocity at Euler angles ``euler``."""
    return np.linalg.solve(_rate_matrix(euler[1], euler[2]), np.asarray(omega_body, float))


def free_state(q_base, dq_base) -> tuple[np.ndarray, np.ndarray]:
    """qdz's base (6,) and its rates (6,) -> a free joint's qpos (7,) and qvel (6,)."""
    q_base, dq_base = np.asarray(q_base, float), np.asarray(dq_base, float)
    qpos = np.concatenate([q_base[:3], euler_quat(*q_base[3:])])
    qvel = np.concatenate([dq_base[:3], body_rates(q_base[3:], dq_base[3:])])
    return qpos, qvel


def base_state(qpos, qvel) -> tuple[np.ndarray, np.ndarray]:
    """A free joint's qpos (7,) and qvel (6,) -> qdz's base (6,) and its rates (6,)."""
    qpos, qvel = np.asarray(qpos, float), np.asarray(qvel, float)
    euler = quat_euler(qpos[3:7])
    return (
        np.concatenate([qpos[:3], euler]),
        np.concatenate([qvel[:3], euler_rates(euler, qvel[3:6])]),
    )


# --------------------------------------------------------------------------------------------
# The scene


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """A compiled replay scene and where qdz's coordinates live in it.

    Attributes:
      model: the ``mujoco.MjModel``.  source: what it was made from, for reports.
      free: whether the base is a free joint (else six base joints).
      base_qpos: (7,) the free joint's qpos addresses, or (6,) the base joints'.
      base_dof: (6,) the base's dof addresses.
      joint_qpos, joint_dof: (12,) the leg joints' qpos and dof addresses, paper order.
      actuators: (12,) actuator ids, paper order.  trunk: the trunk's body id.
      toe_bodies: (4,) the body carrying each leg's contact point.
      floor_height: z of the floor plane (m).
    """

    model: mujoco.MjModel
    source: str
    free: bool
    base_qpos: np.ndarray
    base_dof: np.ndarray
    joint_qpos: np.ndarray
    joint_dof: np.ndarray
    actuators: np.ndarray
    trunk: int
    toe_bodies: np.ndarray
    floor_height: float

    def set_state(self, data: mujoco.MjData, q, dq) -> None:
        """Put qdz's state q, q' (18,) into ``data`` (other joints keep their values)."""
        q, dq = np.asarray(q, float), np.asarray(dq, float)
        if self.free:
            data.qpos[self.base_qpos], data.qvel[self.base_dof] = free_state(q[:6], dq[:6])
        else:
            data.qpos[self.base_qpos], data.qvel[self.base_dof] = q[:6], dq[:6]
        data.qpos[self.joint_qpos] = q[6:]
        data.qvel[self.joint_dof] = dq[6:]

    def state(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """qdz's state q, q' (18,) of ``data``."""
        if self.free:
            b, db = base_state(data.qpos[self.base_qpos], data.qvel[self.base_dof])
        else:
            b, db = data.qpos[self.base_qpos], data.qvel[self.base_dof]
        return (
            np.concatenate([b, data.qpos[self.joint_qpos]]),
            np.concatenate([db, data.qvel[self.joint_dof]]),
        )

    def height_pitch_roll(self, qpos) -> tuple[float, float, float]:
        """Base height, pitch and roll of ``qpos`` (the replay's fall test, every step)."""
        a = self.base_qpos
        if not self.free:
            return float(qpos[a[2]]), float(qpos[a[4]]), float(qpos[a[5]])
        w, x, y, z = (float(qpos[i]) for i in a[3:7])
        n2 = w * w + x * x + y * y + z * z
        pitch = math.asin(min(1.0, max(-1.0, 2 * (w * y - x * z) / n2)))
        roll = math.atan2(2 * (w * x + y * z), n2 - 2 * (x * x + y * y))
        return float(qpos[a[2]]), pitch, roll


@dataclasses.dataclass(frozen=True)
class Terrain:
    """A height field that replaces a scene's floor plane (:mod:`qdz.sim.perturb` makes them).

    Attributes:
      heights: (ny, nx) heights above the floor plane (m) on a regular grid, row 0 at y = cy - ry,
        column 0 at x = cx - rx (MuJoCo's hfield layout).
      half: (rx, ry) half-extents of the field (m).  center: (cx, cy) its centre (m).
    """

    heights: np.ndarray
    half: tuple
    center: tuple

    def apply(self, spec: mujoco.MjSpec) -> float:
        """Replace ``spec``'s floor plane by this height field, with the plane's contact
        properties; returns the plane's height.  MuJoCo's hfield spans [0, size z] above its
        geom's z, so the field's lowest point sits at the geom and its range is size z (at least
        :data:`_MIN_RELIEF`, MuJoCo refuses a zero range)."""
        planes = [g for g in spec.worldbody.geoms if g.type == mujoco.mjtGeom.mjGEOM_PLANE]
        if not planes:
            raise InputError(None, "terrain", None, "the scene has no floor plane to replace")
        plane = planes[0]
        floor = float(plane.pos[2])
        h = np.asarray(self.heights, float)
        lo, relief = float(h.min()), max(float(np.ptp(h)), _MIN_RELIEF)
        field = spec.add_hfield(name="qdz_terrain")
        field.nrow, field.ncol = h.shape
        field.size = [self.half[0], self.half[1], relief, _HFIELD_BASE]
        field.userdata = ((h - lo) / relief).reshape(-1).tolist()
        spec.worldbody.add_geom(
            name="qdz_terrain",
            type=mujoco.mjtGeom.mjGEOM_HFIELD,
            hfieldname="qdz_terrain",
            pos=[self.center[0], self.center[1], floor + lo],
            friction=list(plane.friction),
            condim=plane.condim,
            contype=plane.contype,
            conaffinity=plane.conaffinity,
            solref=list(plane.solref),
            solimp=list(plane.solimp),
            material=plane.material,
        )
        spec.delete(plane)
        return floor


#: The smallest relief (m) of a terrain's height field: MuJoCo needs size z > 0; 1 um of a flat
#: field is far below the contact's 1e-3 m margin of penetration.
_MIN_RELIEF = 1e-6
#: The depth (m) of a height field's solid base below its lowest point (MuJoCo's size[3]).
_HFIELD_BASE = 0.1


#: The flat-floor scene of each robot, compiled once per process: loading or building a scene
#: takes ~22 ms of CPU (the Vision 60's scene.xml and qd12's built scene alike), copying the
#: compiled model ~3 ms (2026-12-21, 2-core EPYC under a load of ~9); a study's worker replays
#: the same robot thousands of times.  Keyed by the Robot object itself (frozen), so a robot
#: loaded again from an edited config gets a scene of its own.
_SCENES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def scene_of(robot: Robot, terrain: Terrain | None = None) -> Scene:
    """The robot's replay scene (see the module docstring): its config's ``scene:`` when it has
    one, else one built from its MJCF; with ``terrain`` its floor plane is that height field.
    Every call returns a model of its own (callers change it: a payload, friction, the contact
    time constant); the flat-floor scene is compiled once per robot and copied
    (:data:`_SCENES`)."""
    if terrain is not None:
        return _compile_scene(robot, terrain)
    base = _SCENES.get(robot)
    if base is None:
        base = _SCENES[robot] = _compile_scene(robot, None)
    return dataclasses.replace(base, model=copy.copy(base.model))


def _compile_scene(robot: Robot, terrain: Terrain | None) -> Scene:
    if robot.config.scene is not None:
        return _config_scene(robot, terrain)
    return _built_scene(robot, terrain)


def _config_scene(robot: Robot, terrain: Terrain | None = None) -> Scene:
    """The config's ``scene:`` MJCF; qdz's base joints, leg joints, actuators and bodies by name."""
    path = robot.config.scene
    floor = None
    try:
        if terrain is None:
            model = mujoco.MjModel.from_xml_path(os.fspath(path))
        else:
            spec = mujoco.MjSpec.from_file(os.fspath(path))
            floor = terrain.apply(spec)
            model = spec.compile()
    except InputError:
        raise
    except Exception as exc:  # MuJoCo raises ValueError with its own multi-line text
        raise InputError(
            robot.config.file, "scene", os.fspath(path), "MuJoCo cannot load it: " + _line(exc)
        ) from None
    quad = robot.quad.mj_model

    def find(kind: str, name: str) -> int:
        i = mujoco.mj_name2id(model, getattr(mujoco.mjtObj, f"mjOBJ_{kind.upper()}"), name)
        if i < 0:
            raise InputError(
                robot.config.file,
                "scene",
                os.fspath(path),
                f"has no {kind} '{name}' (a scene must hold qdz's model of the robot: six base "
                "joints slide x, y, z, hinge z, y, x named as in the asset, or leave 'scene:' "
                "out and qdz builds one from the asset)",
            )
        return i

    quad_base = [int(quad.dof_jntid[a]) for a in robot.quad.qpos_of[:6]]
    base = [find("joint", quad.joint(j).name) for j in quad_base]
    trunk = find("body", quad.body(int(quad.jnt_bodyid[quad_base[0]])).name)
    return _scene(
        model,
        os.fspath(path),
        False,
        np.array([model.jnt_qposadr[j] for j in base]),
        np.array([model.jnt_dofadr[j] for j in base]),
        [find("joint", n) for n in robot.joint_names],
        np.array([find("actuator", n) for n in robot.actuator_names]),
        trunk,
        np.array([find("body", quad.body(int(b)).name) for b in robot.contact_body]),
        floor,
    )


def _built_scene(robot: Robot, terrain: Terrain | None = None) -> Scene:
    """The robot's own MJCF with its floor replaced by qdz's (see the module docstring)."""
    asset = robot.config.asset
    spec = load_mjcf(asset)
    spec.compiler.alignfree = False  # the free body's frame must stay the trunk frame qdz uses
    spec.compiler.fusestatic = False  # body ids stay those of qdz's model (contact_body)
    quad = robot.quad.mj_model
    trunk_id = int(quad.jnt_bodyid[quad.dof_jntid[robot.quad.qpos_of[0]]])
    trunk = spec.body(robot.config.trunk) if robot.config.trunk else spec.worldbody.bodies[0]
    radius = float(np.max(robot.contact_radius))
    if np.ptp(robot.contact_radius) > GEOMETRY_TOL:
        raise InputError(
            robot.config.file,
            "legs",
            np.asarray(robot.contact_radius).tolist(),
            "foot-sphere radii differ: one floor cannot be one radius below every contact point",
        )
    for geom in list(spec.worldbody.geoms):
        if geom.type == mujoco.mjtGeom.mjGEOM_PLANE:
            spec.delete(geom)
    free = len(trunk.joints) == 1 and trunk.joints[0].type == _FREE
    if not free:
        trunk.pos = [0.0, 0.0, 0.0]  # as qdz's model: q[:3] is the trunk frame's position
    _add_floor(spec, -radius)
    if terrain is not None:
        terrain.apply(spec)
    for key, value in OPTIONS.items():
        setattr(spec.option, key, value)
    model = compile_spec(spec, asset)
    jnt = [model.body_jntadr[trunk_id] + k for k in range(model.body_jntnum[trunk_id])]
    if free:
        bq = np.arange(7) + model.jnt_qposadr[jnt[0]]
        bv = np.arange(6) + model.jnt_dofadr[jnt[0]]
    else:
        bq = np.array([model.jnt_qposadr[j] for j in jnt])
        bv = np.array([model.jnt_dofadr[j] for j in jnt])
    return _scene(
        model,
        f"{Path(asset).name} with qdz's floor at z = {-radius:g} m",
        free,
        bq,
        bv,
        [model.joint(n).id for n in robot.joint_names],
        np.asarray(robot.quad.actuator_of),
        trunk_id,
        np.asarray(robot.contact_body),
        -radius,
    )


def _scene(model, source, free, bq, bv, joints, acts, trunk, toes, floor=None) -> Scene:
    planes = [g for g in range(model.ngeom) if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE]
    height = float(model.geom_pos[planes[0], 2]) if planes else math.nan
    height = height if floor is None else float(floor)
    return Scene(
        model=model,
        source=source,
        free=bool(free),
        base_qpos=np.asarray(bq, int),
        base_dof=np.asarray(bv, int),
        joint_qpos=np.array([model.jnt_qposadr[j] for j in joints]),
        joint_dof=np.array([model.jnt_dofadr[j] for j in joints]),
        actuators=np.asarray(acts, int),
        trunk=int(trunk),
        toe_bodies=np.asarray(toes, int),
        floor_height=height,
    )


def _add_floor(spec: mujoco.MjSpec, height: float) -> None:
    """qdz's floor plane at z = ``height``, a checker material and a light for videos."""
    tex = spec.add_texture(
        name="qdz_floor",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        mark=mujoco.mjtMark.mjMARK_EDGE,
        rgb1=[0.2, 0.3, 0.4],
        rgb2=[0.1, 0.2, 0.3],
        markrgb=[0.8, 0.8, 0.8],
        width=300,
        height=300,
    )
    mat = spec.add_material(name="qdz_floor", texuniform=True, texrepeat=[5, 5], reflectance=0.2)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
    spec.worldbody.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        pos=[0.0, 0.0, height],
        material=mat.name,
        **{k: list(v) if isinstance(v, tuple) else v for k, v in FLOOR.items()},
    )
    spec.worldbody.add_light(
        pos=[0.0, 0.0, 3.0], dir=[0.0, 0.0, -1.0], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    )


def _line(exc: Exception) -> str:
    return " ".join(str(exc).split())
