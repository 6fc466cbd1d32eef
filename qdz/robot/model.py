"""Robot models: MJCF loading, the leg map, coordinates, mirror and relabeling, biped sub-models.

Conventions (DESIGN.md section 1, paper Sec. II-A):

* ``q`` in R^18: base position (x, y, z), base orientation as intrinsic Z-Y-X Euler angles
  (yaw, pitch, roll), then hip roll, hip pitch, knee of legs 0 (FL), 1 (RL), 2 (FR), 3 (RR).  In
  MJCF the base is three slide joints and three hinge joints (axes z, y, x, in that order) on the
  trunk; a trunk with a free joint is converted with :class:`mujoco.MjSpec`.  qdz puts the trunk
  frame at the world origin at ``q = 0`` (it zeroes the trunk's ``pos``), so ``q[:3]`` is the
  trunk frame's world position.
* ``u`` in R^12: joint torques, in the paper's leg order; an actuator's control is ``u / gear``.
* Nothing robot-specific is hard-coded: joints, sites and actuators are found through the leg map
  of the robot config, and the mirror map S is derived from the joint axes of the model.

A :class:`Mechanism` is any MuJoCo model seen through an ordered list of coordinates, contact
points and inputs; the quadruped and its two bipeds (paper Sec. II-B, masked sub-models of the
quadruped's own MJCF) are each one.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import os
from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np

from qdz.config import JOINT_TYPES, RobotConfig, load_robot_config
from qdz.errors import InputError

#: Base coordinate names, in the order of q (DESIGN.md section 1).
BASE_COORDS = ("x", "y", "z", "yaw", "pitch", "roll")
#: The joint types of one leg, in the order of q (the robot config's names for them).
LEG_JOINTS = JOINT_TYPES
#: Paper leg names, by index.
LEG_NAMES = ("FL", "RL", "FR", "RR")
#: Legs of the front biped and of the rear biped (DESIGN.md section 2).
FRONT_LEGS = (0, 2)
REAR_LEGS = (1, 3)

_SLIDE, _HINGE = mujoco.mjtJoint.mjJNT_SLIDE, mujoco.mjtJoint.mjJNT_HINGE
_BASE_SPEC = (
    (_SLIDE, (1, 0, 0)),
    (_SLIDE, (0, 1, 0)),
    (_SLIDE, (0, 0, 1)),
    (_HINGE, (0, 0, 1)),
    (_HINGE, (0, 1, 0)),
    (_HINGE, (1, 0, 0)),
)
#: Tolerance for comparing joint axes and anchors of the model when deriving the mirror map: they
#: come from an MJCF written with a few significant digits, so 1e-6 m (or 1e-6 for unit vectors)
#: separates "the same up to the file's rounding" from a real asymmetry.
GEOMETRY_TOL = 1e-6


def file_hash(path: str | os.PathLike) -> str:
    """sha256 of a file's bytes, as hex."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@dataclasses.dataclass(frozen=True, eq=False)
class Mechanism:
    """A compiled MuJoCo model seen through ordered coordinates, contact points and inputs.

    Attributes:
      name: a label for messages.
      mj_model: the compiled ``mujoco.MjModel`` (the C engine's model).
      coords: (n,) coordinate names; n == nq == nv (only slide and hinge joints).
      qpos_of: (n,) int, qpos address of each coordinate (equal to its dof address).
      n_base: number of leading base coordinates (6 for a floating base).
      points: (k,) names of the contact-point sites.
      point_sites: (k,) int site ids.
      inputs: (m,) names of the actuated joints, in input order.
      B: (n, m) actuation matrix in coordinate order; u are joint torques, so its entries are 0/1.
      actuator_of: (m,) actuator id driving each input.
      gear: (m,) gear of each actuator: ctrl = u / gear.
    """

    name: str
    mj_model: mujoco.MjModel
    coords: tuple[str, ...]
    qpos_of: np.ndarray
    n_base: int
    points: tuple[str, ...]
    point_sites: np.ndarray
    inputs: tuple[str, ...]
    B: np.ndarray
    actuator_of: np.ndarray
    gear: np.ndarray

    @property
    def n(self) -> int:
        return len(self.coords)

    @functools.cached_property
    def mjx(self):
        """The MJX model (``mjx.put_model``), built on first use; needs float64 enabled."""
        import jax

        from qdz.robot._mjx import mjx

        if not jax.config.jax_enable_x64:
            raise RuntimeError(
                "qdz computes in float64: call qdz.enable_float64() (or "
                "jax.config.update('jax_enable_x64', True)) before building dynamics"
            )
        with jax.ensure_compile_time_eval():  # concrete arrays, even when first used under a trace
            return mjx.put_model(self.mj_model)

    def to_qpos(self, q: np.ndarray) -> np.ndarray:
        """Coordinates (n,) -> MuJoCo qpos (nq,) (numpy)."""
        qpos = np.zeros(self.mj_model.nq)
        qpos[self.qpos_of] = q
        return qpos

    def from_qpos(self, qpos: np.ndarray) -> np.ndarray:
        """MuJoCo qpos or qvel (nq,) -> coordinates (n,) (numpy)."""
        return np.asarray(qpos)[self.qpos_of]

    @classmethod
    def from_model(
        cls,
        name: str,
        mj_model: mujoco.MjModel,
        coords: Sequence[str],
        n_base: int,
        points: Sequence[str],
        inputs: Sequence[str],
        *,
        coord_joints: Sequence[str] | None = None,
        file=None,
    ) -> Mechanism:
        """Index a compiled model.  ``coord_joints`` are the MJCF joint names of the coordinates
        (defaults to ``coords``)."""
        m = mj_model
        if m.nq != m.nv:
            raise InputError(
                file, "joints", None, "only slide and hinge joints are supported (nq != nv)"
            )
        for field in ("dof_dampingpoly", "jnt_stiffnesspoly"):
            poly = getattr(m, field, None)
            if poly is not None and np.any(poly != 0):
                raise InputError(
                    file,
                    field,
                    np.flatnonzero(np.any(poly != 0, axis=-1)).tolist(),
                    "nonlinear joint damping/stiffness (polynomial terms) is not supported by "
                    "MJX 3.17, so qdz's dynamics would not match MuJoCo's: use linear terms",
                )
        coord_joints = list(coords if coord_joints is None else coord_joints)
        if len(coord_joints) != m.njnt:
            raise InputError(
                file,
                "joints",
                m.njnt,
                f"the model has {m.njnt} joints, expected {len(coord_joints)}",
            )
        qpos_of = np.array(
            [m.jnt_qposadr[_id(m, mujoco.mjtObj.mjOBJ_JOINT, j, file)] for j in coord_joints]
        )
        if not np.array_equal(qpos_of, [m.jnt_dofadr[m.joint(j).id] for j in coord_joints]):
            raise InputError(file, "joints", None, "qpos and dof addresses differ")
        point_sites = np.array(
            [_id(m, mujoco.mjtObj.mjOBJ_SITE, s, file) for s in points], dtype=int
        )
        B = np.zeros((len(coords), len(inputs)))
        actuator_of = np.zeros(len(inputs), dtype=int)
        gear = np.ones(len(inputs))
        for k, joint in enumerate(inputs):
            jid = _id(m, mujoco.mjtObj.mjOBJ_JOINT, joint, file)
            acts = [
                a
                for a in range(m.nu)
                if m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT
                and m.actuator_trnid[a, 0] == jid
            ]
            if len(acts) != 1:
                raise InputError(
                    file,
                    f"actuators of joint {joint}",
                    len(acts),
                    "each leg joint needs exactly one actuator with a joint transmission",
                )
            actuator_of[k] = acts[0]
            gear[k] = m.actuator_gear[acts[0], 0]
            B[coord_joints.index(joint), k] = 1.0
        return cls(
            name,
            m,
            tuple(coords),
            qpos_of,
            n_base,
            tuple(points),
            point_sites,
            tuple(inputs),
            B,
            actuator_of,
            gear,
        )


def _id(m: mujoco.MjModel, kind, name: str, file) -> int:
    i = mujoco.mj_name2id(m, kind, name)
    if i < 0:
        raise InputError(file, str(kind).split("_")[-1].lower(), name, "not found in the model")
    return i


# --------------------------------------------------------------------------------------------
# MJCF handling


def load_spec(asset: str | os.PathLike, config_file=None) -> mujoco.MjSpec:
    """Parse an MJCF file into an ``MjSpec``; MuJoCo's parse errors become one :class:`InputError`."""
    try:
        return mujoco.MjSpec.from_file(os.fspath(asset))
    except Exception as exc:  # MuJoCo raises ValueError with its own multi-line text
        raise InputError(
            asset, None, None, "MuJoCo cannot parse this MJCF: " + _one_line(exc)
        ) from None


def compile_spec(spec: mujoco.MjSpec, file=None) -> mujoco.MjModel:
    try:
        return spec.compile()
    except Exception as exc:
        raise InputError(
            file, None, None, "MuJoCo cannot compile this model: " + _one_line(exc)
        ) from None


def _one_line(exc: Exception) -> str:
    return " ".join(str(exc).split())


def _find_trunk(spec: mujoco.MjSpec, name: str | None, file) -> mujoco.MjsBody:
    if name is not None:
        body = spec.body(name)
        if body is None:
            raise InputError(file, "trunk", name, "no body of this name in the asset")
        return body
    roots = spec.worldbody.bodies
    if len(roots) != 1:
        names = [b.name for b in roots]
        raise InputError(
            file, "trunk", names, "the world has several child bodies: name the trunk with 'trunk:'"
        )
    return roots[0]


def normalize_base(spec: mujoco.MjSpec, trunk: mujoco.MjsBody, file=None) -> list[str]:
    """Give the trunk qdz's base joints, in place, and return their names.

    A free joint is replaced by slides along x, y, z and hinges about z, y, x (intrinsic Z-Y-X
    Euler angles); keyframes, whose qpos would no longer fit, are removed.  Six existing base
    joints must already be exactly that.  The trunk's ``pos`` is set to zero so that q[:3] is the
    trunk frame's world position.
    """
    if not np.allclose(_quat(trunk.quat), [1, 0, 0, 0], atol=GEOMETRY_TOL):
        raise InputError(
            file,
            f"body {trunk.name}.quat",
            list(trunk.quat),
            "the trunk frame must not be rotated in the MJCF (rotate its children instead)",
        )
    joints = list(trunk.joints)
    if len(joints) == 1 and joints[0].type == mujoco.mjtJoint.mjJNT_FREE:
        stem = joints[0].name or trunk.name or "base"
        spec.delete(joints[0])
        for key in list(spec.keys):
            spec.delete(key)
        for coord, (jtype, axis) in zip(BASE_COORDS, _BASE_SPEC):
            trunk.add_joint(name=f"{stem}_{coord}", type=jtype, axis=list(axis))
        joints = list(trunk.joints)
    if len(joints) != 6:
        raise InputError(
            file,
            f"body {trunk.name} joints",
            [j.name for j in joints],
            "the trunk needs a free joint or six base joints (slide x, y, z; hinge z, y, x)",
        )
    for coord, joint, (jtype, axis) in zip(BASE_COORDS, joints, _BASE_SPEC):
        a = np.asarray(joint.axis, float)
        if (
            joint.type != jtype
            or not np.allclose(a / np.linalg.norm(a), axis, atol=GEOMETRY_TOL)
            or not np.allclose(joint.pos, 0, atol=GEOMETRY_TOL)
        ):
            raise InputError(
                file,
                f"joint {joint.name}",
                coord,
                "base joints must be slide x, y, z then hinge z, y, x, at the trunk origin",
            )
    trunk.pos = [0.0, 0.0, 0.0]
    return [j.name for j in joints]


def _quat(q) -> np.ndarray:
    q = np.asarray(q, float)
    return q / np.linalg.norm(q) * np.sign(q[0] if q[0] != 0 else 1)


def _subtree_names(body: mujoco.MjsBody) -> tuple[set[str], set[str], set[str]]:
    """Names of the bodies, joints and sites in a body's subtree (the body included)."""
    bodies, joints, sites = set(), set(), set()
    stack = [body]
    while stack:
        b = stack.pop()
        bodies.add(b.name)
        joints.update(j.name for j in b.joints)
        sites.update(s.name for s in b.sites)
        stack.extend(b.bodies)
    return bodies, joints, sites


def masked_submodel(
    spec: mujoco.MjSpec,
    model: mujoco.MjModel,
    trunk: str,
    keep: Sequence[str],
    fraction: float = 0.5,
    file=None,
) -> mujoco.MjModel:
    """A sub-model of ``model``: the trunk with ``fraction`` of its inertia plus the trunk's child
    subtrees named in ``keep`` (paper Sec. II-B, DESIGN.md section 2).

    Every body's inertial is first frozen to the compiled model's values (so that inertia computed
    from geoms cannot change when bodies are removed), then the trunk's mass and rotational inertia
    are scaled by ``fraction``, and so are the armature, damping, stiffness and friction loss of
    the trunk's own (base) joints.  Actuators, sensors, exclusions and contact pairs that refer to
    removed elements are removed with them.  Since kinetic and potential energy are linear in the
    inertial parameters, the sub-models' terms sum exactly to the full model's (Proposition 1).
    """
    sub = spec.copy()
    for body in sub.bodies:
        if body.name == "world" or body is sub.worldbody:
            continue
        b = model.body(body.name)
        body.explicitinertial = True
        body.mass = float(model.body_mass[b.id])
        body.ipos = model.body_ipos[b.id].copy()
        body.iquat = model.body_iquat[b.id].copy()
        body.inertia = model.body_inertia[b.id].copy()
        body.fullinertia = [np.nan] * 6
    tb = sub.body(trunk)
    tb.mass = tb.mass * fraction
    tb.inertia = np.asarray(tb.inertia) * fraction
    for joint in tb.joints:
        joint.armature *= fraction
        joint.damping *= fraction
        joint.stiffness *= fraction
        joint.frictionloss *= fraction
    removed_bodies, removed_joints, removed_sites = set(), set(), set()
    for child in list(tb.bodies):
        if child.name in keep:
            continue
        b, j, s = _subtree_names(child)
        removed_bodies |= b
        removed_joints |= j
        removed_sites |= s
        for act in list(sub.actuators):
            if act.target in j | s:
                sub.delete(act)
        for sensor in list(sub.sensors):
            if sensor.objname in b | j | s:
                sub.delete(sensor)
        for exclude in list(sub.excludes):
            if exclude.bodyname1 in b or exclude.bodyname2 in b:
                sub.delete(exclude)
        sub.delete(child)
    return compile_spec(sub, file)


# --------------------------------------------------------------------------------------------
# The quadruped


@dataclasses.dataclass(frozen=True, eq=False)
class Robot:
    """A quadruped loaded from a robot config, with its two bipeds.

    Attributes:
      config: the validated :class:`~qdz.config.RobotConfig`.
      spec: the normalized ``MjSpec`` (qdz's base joints).
      quad: the quadruped :class:`Mechanism`: 18 coordinates, toe sites of legs 0..3, 12 inputs.
      front, rear: the biped Mechanisms: 12 coordinates (base, then the biped's two legs in paper
        order: legs 0, 2 for the front, 1, 3 for the rear), its two toes, its six inputs.
      front_coords, rear_coords: (12,) int, the quadruped coordinates each biped owns (E_i of
        Proposition 1 as index arrays).
      mirror: (3,) signs of S per joint type (hip roll, hip pitch, knee), derived from the model.
      relabel: (18, 18) the relabeling R (end of a step -> start of the next).
      joint_relabel: (12, 12) the joint block of R.
      ansatz: (12, 12) A of eq. (13): q_r = A q_f for the diagonally symmetric gait.
      joint_names, actuator_names: (12,) MJCF names in the paper's order.
      torque_limit: (12,) actuator limits in joint torque (ctrl or force range times gear).
      joint_range: (12, 2) joint limits (rad); -inf/inf where a joint has none.
      velocity_limit: (12,) joint speed limits |theta'| (rad/s), from the config's
        ``velocity_limits``; inf where none is given.
      asset_hash: sha256 of the asset file.
    """

    config: RobotConfig
    spec: mujoco.MjSpec
    quad: Mechanism
    front: Mechanism
    rear: Mechanism
    front_coords: np.ndarray
    rear_coords: np.ndarray
    mirror: np.ndarray
    relabel: np.ndarray
    joint_relabel: np.ndarray
    ansatz: np.ndarray
    joint_names: tuple[str, ...]
    actuator_names: tuple[str, ...]
    torque_limit: np.ndarray
    joint_range: np.ndarray
    velocity_limit: np.ndarray
    asset_hash: str

    @property
    def name(self) -> str:
        return self.config.name

    @property
    def mass(self) -> float:
        return float(self.quad.mj_model.body_subtreemass[0])

    def biped(self, which: str) -> Mechanism:
        return {"front": self.front, "rear": self.rear}[which]

    def leg_slice(self, leg: int) -> slice:
        """Slice of q (18,) holding the three joints of ``leg``."""
        return slice(6 + 3 * leg, 9 + 3 * leg)


def load_robot(config: str | os.PathLike | RobotConfig) -> Robot:
    """Load a quadruped from a robot config (a path or a parsed :class:`RobotConfig`)."""
    cfg = config if isinstance(config, RobotConfig) else load_robot_config(config)
    file = cfg.file
    spec = load_spec(cfg.asset)
    trunk = _find_trunk(spec, cfg.trunk, file)
    base_joints = normalize_base(spec, trunk, cfg.asset)

    # Every leg joint and toe must exist, and the legs must be chains hanging off the trunk.
    leg_roots = []
    trunk_children = list(trunk.bodies)
    for leg in cfg.legs:
        key = f"legs.{leg.label}"
        chain = []
        for kind, jname in zip(LEG_JOINTS, leg.joints):
            joint = spec.joint(jname)
            if joint is None:
                raise InputError(
                    file, f"{key}.joints", jname, f"no joint of this name in {cfg.asset.name}"
                )
            if joint.type != _HINGE:
                raise InputError(file, f"{key}.joints", jname, f"the {kind} joint must be a hinge")
            chain.append(joint.parent)
        site = spec.site(leg.toe)
        if site is None:
            raise InputError(
                file, f"{key}.toe", leg.toe, f"no site of this name in {cfg.asset.name}"
            )
        root = next((c for c in trunk_children if chain[0].name in _subtree_names(c)[0]), None)
        if root is None:
            raise InputError(
                file,
                f"{key}.joints",
                leg.joints[0],
                f"not on a body under the trunk '{trunk.name}'",
            )
        for upper, lower, jname in zip(chain, chain[1:], leg.joints[1:]):
            if lower.name not in _subtree_names(upper)[0]:
                raise InputError(
                    file,
                    f"{key}.joints",
                    jname,
                    "leg joints must be listed from the trunk outwards",
                )
        if leg.toe not in _subtree_names(chain[-1])[2]:
            raise InputError(
                file, f"{key}.toe", leg.toe, "the toe site must be on the knee's body or below it"
            )
        if root.name in [r.name for r in leg_roots]:
            raise InputError(
                file, f"{key}.joints", leg.joints[0], "two legs share one body under the trunk"
            )
        leg_roots.append(root)

    model = compile_spec(spec, cfg.asset)
    leg_joint_names = [j for leg in cfg.legs for j in leg.joints]
    others = [
        model.joint(i).name
        for i in range(model.njnt)
        if model.joint(i).name not in set(base_joints) | set(leg_joint_names)
    ]
    if others:
        raise InputError(
            cfg.asset,
            "joints",
            others,
            "not a 12-joint quadruped: these joints are in no leg of the leg map",
        )
    if model.nu != 12:
        raise InputError(
            cfg.asset,
            "actuators",
            model.nu,
            "a 12-joint quadruped needs 12 actuators, one per leg joint",
        )

    coords = list(BASE_COORDS) + [
        f"{LEG_NAMES[leg.index]}_{kind}" for leg in cfg.legs for kind in LEG_JOINTS
    ]
    toes = [leg.toe for leg in cfg.legs]
    quad = Mechanism.from_model(
        "quadruped",
        model,
        coords,
        6,
        toes,
        leg_joint_names,
        coord_joints=base_joints + leg_joint_names,
        file=cfg.asset,
    )

    bipeds, idx = {}, {}
    for which, legs in (("front", FRONT_LEGS), ("rear", REAR_LEGS)):
        sub = masked_submodel(
            spec, model, trunk.name, [leg_roots[i].name for i in legs], 0.5, cfg.asset
        )
        joints = [j for i in legs for j in cfg.legs[i].joints]
        idx[which] = np.r_[np.arange(6), [6 + 3 * i + k for i in legs for k in range(3)]]
        bipeds[which] = Mechanism.from_model(
            f"{which} biped",
            sub,
            [coords[i] for i in idx[which]],
            6,
            [toes[i] for i in legs],
            joints,
            coord_joints=base_joints + joints,
            file=cfg.asset,
        )

    mirror = derive_mirror(model, quad, cfg)
    relabel = relabel_matrix(mirror)
    S = np.diag(mirror)
    Z = np.zeros((3, 3))
    ansatz = np.block(
        [[np.eye(6), np.zeros((6, 6))], [np.zeros((6, 6)), np.block([[Z, S], [S, Z]])]]
    )  # (theta_1, theta_3) = (S theta_2, S theta_0)

    act_names = tuple(model.actuator(a).name for a in quad.actuator_of)
    limits = []
    for k, a in enumerate(quad.actuator_of):
        lim = np.inf
        if model.actuator_ctrllimited[a]:
            lim = min(lim, np.max(np.abs(model.actuator_ctrlrange[a])) * abs(quad.gear[k]))
        if model.actuator_forcelimited[a]:
            lim = min(lim, np.max(np.abs(model.actuator_forcerange[a])) * abs(quad.gear[k]))
        limits.append(lim)
    jrange = np.array(
        [
            model.jnt_range[model.joint(j).id]
            if model.jnt_limited[model.joint(j).id]
            else (-np.inf, np.inf)
            for j in leg_joint_names
        ]
    )
    return Robot(
        cfg,
        spec,
        quad,
        bipeds["front"],
        bipeds["rear"],
        idx["front"],
        idx["rear"],
        mirror,
        relabel,
        relabel[6:, 6:].copy(),
        ansatz,
        tuple(leg_joint_names),
        act_names,
        np.array(limits),
        jrange,
        np.tile(np.asarray(cfg.velocity_limits, float), 4),
        file_hash(cfg.asset),
    )


def derive_mirror(model: mujoco.MjModel, quad: Mechanism, cfg: RobotConfig) -> np.ndarray:
    """The mirror map S (one sign per joint type), derived from the model at q = 0.

    Reflection y -> -y maps a rotation by angle a about axis n to a rotation by -a about M n
    (M = diag(1, -1, 1)), i.e. by +a about -M n.  So for a left joint with world axis n_L and its
    right counterpart with axis n_R, S = +1 if n_R = -M n_L and S = -1 if n_R = M n_L; the joint
    anchors must be mirror images too.  Both the front pair (legs 0, 2) and the rear pair (1, 3)
    must give the same S, which the diagonal ansatz (eq. 12-13) relies on.
    """
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    M = np.diag([1.0, -1.0, 1.0])
    signs = []
    for left, right in ((0, 2), (1, 3)):
        pair = []
        for k, kind in enumerate(LEG_JOINTS):
            jl = model.joint(cfg.legs[left].joints[k]).id
            jr = model.joint(cfg.legs[right].joints[k]).id
            nl, nr = data.xaxis[jl], data.xaxis[jr]
            if not np.allclose(data.xanchor[jr], M @ data.xanchor[jl], atol=GEOMETRY_TOL):
                raise InputError(
                    cfg.asset,
                    f"joint {cfg.legs[right].joints[k]}",
                    data.xanchor[jr].round(6).tolist(),
                    f"not the mirror image of {cfg.legs[left].joints[k]}: the legs must be left/right symmetric",
                )
            if np.allclose(nr, -M @ nl, atol=GEOMETRY_TOL):
                pair.append(1.0)
            elif np.allclose(nr, M @ nl, atol=GEOMETRY_TOL):
                pair.append(-1.0)
            else:
                raise InputError(
                    cfg.asset,
                    f"joint {cfg.legs[right].joints[k]}",
                    nr.round(6).tolist(),
                    f"axis is not the mirror image of {cfg.legs[left].joints[k]}'s",
                )
        signs.append(pair)
    if signs[0] != signs[1]:
        raise InputError(cfg.asset, "joints", signs, "front and rear legs mirror differently")
    return np.array(signs[0])


def relabel_matrix(mirror: np.ndarray) -> np.ndarray:
    """R (18, 18): base (x, y, z, yaw, pitch, roll) -> (x, -y, z, -yaw, pitch, -roll); leg 0 <-> 2,
    leg 1 <-> 3, each with S applied (DESIGN.md section 1).  R @ R = I."""
    R = np.zeros((18, 18))
    R[:6, :6] = np.diag([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
    S = np.diag(mirror)
    for a, b in ((0, 2), (2, 0), (1, 3), (3, 1)):
        R[6 + 3 * a : 9 + 3 * a, 6 + 3 * b : 9 + 3 * b] = S
    return R
