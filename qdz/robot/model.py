"""Robot models: MJCF loading, the leg map, coordinates, mirror and relabeling, biped sub-models.

Conventions (paper Sec. II-A):

* ``q`` in R^18: base position (x, y, z), base orientation as intrinsic Z-Y-X Euler angles
  (yaw, pitch, roll), then hip roll, hip pitch, knee of legs 0 (FL), 1 (RL), 2 (FR), 3 (RR).  In
  MJCF the base is three slide joints and three hinge joints (axes z, y, x, in that order) on the
  trunk; a trunk with a free joint is converted with :class:`mujoco.MjSpec` into base joints with
  the free joint's zero damping, armature and stiffness.  qdz puts the trunk
  frame at the world origin at ``q = 0`` (it zeroes the trunk's ``pos``), so ``q[:3]`` is the
  trunk frame's world position.
* ``u`` in R^12: joint torques, in the paper's leg order; an actuator's control is ``u / gear``.
* Contact points: a leg's ``toe:`` names a site or a foot sphere; the contact point is the
  sphere's centre, the floor one radius below it (:func:`resolve_contact`).
* qdz's dynamics model is the MJCF with its inertials frozen and its geoms removed (MJX needs no
  collision); features qdz does not model are refused by name (:func:`check_supported`).
  docs/robots.md says what qdz does to an MJCF and why.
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

#: Base coordinate names, in the order of q.
BASE_COORDS = ("x", "y", "z", "yaw", "pitch", "roll")
#: The joint types of one leg, in the order of q (the robot config's names for them).
LEG_JOINTS = JOINT_TYPES
#: Paper leg names, by index.
LEG_NAMES = ("FL", "RL", "FR", "RR")
#: Legs of the front biped and of the rear biped (paper Sec. II-B).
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
      source: the MJCF file it comes from, for messages (None when unknown).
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
    source: str | None = None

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
            try:
                return mjx.put_model(self.mj_model)
            except (NotImplementedError, ValueError) as exc:
                raise InputError(
                    self.source, None, None, f"MJX cannot model {self.name}: " + _one_line(exc)
                ) from None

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
            None if file is None else os.fspath(file),
        )


def _id(m: mujoco.MjModel, kind, name: str, file) -> int:
    i = mujoco.mj_name2id(m, kind, name)
    if i < 0:
        raise InputError(file, str(kind).split("_")[-1].lower(), name, "not found in the model")
    return i


# --------------------------------------------------------------------------------------------
# MJCF handling


def load_mjcf(asset: str | os.PathLike) -> mujoco.MjSpec:
    """Parse an MJCF file into an ``MjSpec``; a parse error is one :class:`InputError`."""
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


#: Joint parameters that a free joint's replacement base joints take from it: qdz refuses a free
#: joint with any of them non-zero (:func:`check_supported`), so the six base joints get exactly
#: zero, whatever the MJCF's default classes give a new joint (Menagerie's give damping and
#: armature to every joint, e.g. damping 2 and armature 0.01).
_PASSIVE_ZERO = {"damping": [0.0, 0.0, 0.0], "stiffness": [0.0, 0.0, 0.0], "armature": 0.0}


def normalize_base(spec: mujoco.MjSpec, trunk: mujoco.MjsBody, file=None) -> list[str]:
    """Give the trunk qdz's base joints, in place, and return their names.

    A free joint is replaced by slides along x, y, z and hinges about z, y, x (intrinsic Z-Y-X
    Euler angles), each with no damping, stiffness, armature, friction loss or limit, like the free
    joint (a new joint would otherwise take the MJCF's default-class values); keyframes, whose qpos
    would no longer fit, are removed.  Six existing base joints must already be exactly that.  The
    trunk's ``pos`` is set to zero so that q[:3] is the trunk frame's world position.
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
        group = joints[0].group
        spec.delete(joints[0])
        for key in list(spec.keys):
            spec.delete(key)
        for coord, (jtype, axis) in zip(BASE_COORDS, _BASE_SPEC):
            trunk.add_joint(
                name=f"{stem}_{coord}",
                type=jtype,
                axis=list(axis),
                pos=[0.0, 0.0, 0.0],
                ref=0.0,
                springref=0.0,
                frictionloss=0.0,
                limited=mujoco.mjtLimited.mjLIMITED_FALSE,
                actfrclimited=mujoco.mjtLimited.mjLIMITED_FALSE,
                group=group,
                **_PASSIVE_ZERO,
            )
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


def _element(m: mujoco.MjModel, kind: str, i: int) -> str:
    """'kind name' (or 'kind #i' for an unnamed element), for messages."""
    accessor = getattr(m, kind, None)
    name = accessor(i).name if accessor is not None else ""
    return f"{kind} {name}" if name else f"{kind} #{i}"


#: Actuator settings under which MuJoCo's joint torque is ``gear * ctrl`` (a ``<motor>``): no
#: activation dynamics, a fixed gain of 1, no bias.  qdz's inputs u are joint torques and its
#: controls ``u / gear``, so any other actuator (a position servo, a filtered motor) is refused.
_MOTOR = (mujoco.mjtDyn.mjDYN_NONE, mujoco.mjtGain.mjGAIN_FIXED, mujoco.mjtBias.mjBIAS_NONE)


def check_supported(model: mujoco.MjModel, trunk: int, file) -> None:
    """Refuse, with one :class:`InputError` naming ``file`` and the element, every MJCF feature
    that qdz's dynamics do not model (``model`` is the MJCF as compiled by MuJoCo; ``trunk`` its
    trunk body id).  qdz models rigid bodies, hinge leg joints with linear springs, dampers and
    armature, and joint-torque actuators; see docs/robots.md."""
    counts = (
        ("ntendon", "tendon", "tendons (their lengths, springs and limits) are not modelled"),
        ("neq", "equality", "equality constraints (closed chains, welds) are not modelled"),
        ("nflex", "flex", "deformable bodies (flex) are not modelled"),
        ("nplugin", "plugin", "engine plugins (their forces) are not modelled"),
    )
    for attr, kind, problem in counts:
        if getattr(model, attr):
            raise InputError(file, _element(model, kind, 0), None, problem + ": remove it")
    opt = model.opt
    if np.any(opt.gravity[:2]) or not opt.gravity[2] < 0:
        raise InputError(
            file,
            "option gravity",
            opt.gravity.tolist(),
            "gravity must point down the world's z axis: the floor is the plane z = const",
        )
    if opt.density or opt.viscosity:
        raise InputError(
            file,
            "option density/viscosity",
            [opt.density, opt.viscosity],
            "fluid forces are not modelled: qdz's robot moves in vacuum (set both to 0)",
        )
    for b in np.flatnonzero(model.body_gravcomp):
        raise InputError(
            file,
            f"{_element(model, 'body', b)}.gravcomp",
            float(model.body_gravcomp[b]),
            "gravity compensation is not modelled (set it to 0)",
        )
    for j in range(model.njnt):
        _check_joint(model, j, trunk, file)
    for a in range(model.nu):
        kind = (model.actuator_dyntype[a], model.actuator_gaintype[a], model.actuator_biastype[a])
        gain = model.actuator_gainprm[a, 0]
        if model.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT:
            problem = "drives no joint (a tendon, site or slider-crank transmission)"
        elif kind != _MOTOR or gain != 1.0:
            problem = "is not a torque motor (joint torque = gear * ctrl)"
        else:
            continue
        raise InputError(
            file,
            _element(model, "actuator", a),
            None,
            problem + ": qdz's inputs are joint torques, declare it as <motor joint=...>",
        )


def _check_joint(model: mujoco.MjModel, j: int, trunk: int, file) -> None:
    """One joint of :func:`check_supported`."""
    where = _element(model, "joint", j)
    jtype = mujoco.mjtJoint(model.jnt_type[j])
    if jtype == mujoco.mjtJoint.mjJNT_FREE:
        if model.jnt_bodyid[j] != trunk:
            raise InputError(file, where, "free", "only the trunk may have a free joint")
        dofs = slice(model.jnt_dofadr[j], model.jnt_dofadr[j] + 6)
        passive = {
            "damping": model.dof_damping[dofs].max(),
            "armature": model.dof_armature[dofs].max(),
            "frictionloss": model.dof_frictionloss[dofs].max(),
            "stiffness": model.jnt_stiffness[j],
        }
        for attr, value in passive.items():
            if value:
                raise InputError(
                    file,
                    f"{where}.{attr}",
                    float(value),
                    "the trunk's free joint must have none: qdz replaces it by six base joints "
                    "(Euler angles), which cannot reproduce a free joint's damping, armature, "
                    "friction or spring",
                )
        return
    if jtype == mujoco.mjtJoint.mjJNT_BALL:
        raise InputError(file, where, "ball", "ball joints are not modelled: use hinges")
    dof = model.jnt_dofadr[j]
    nonlinear = {
        "damping (polynomial terms)": model.dof_dampingpoly[dof],
        "stiffness (polynomial terms)": model.jnt_stiffnesspoly[j],
        "springyield": model.jnt_springyield[j],
        "actuatorgravcomp": model.jnt_actgravcomp[j],
    }
    for attr, value in nonlinear.items():
        if np.any(value):
            raise InputError(
                file,
                f"{where}.{attr.split()[0]}",
                np.asarray(value).tolist(),
                f"{attr} is not modelled: MJX 3.17 and qdz know linear springs and dampers only",
            )


# --------------------------------------------------------------------------------------------
# Contact points


@dataclasses.dataclass(frozen=True)
class Contact:
    """Where one leg touches the floor, resolved from its ``toe:`` (a site or a foot geom).

    Attributes:
      point: the name of the site at the contact point in qdz's model (the leg's ``toe:`` name).
      body: id of the body that carries it (the same id in the MJCF as compiled by MuJoCo).
      offset: (3,) its position in that body's frame (m).
      radius: the foot sphere's radius (m); 0.0 for a bare site.
      geom: name of the foot sphere, or None for a bare site.
      note: what qdz did about it, or None when it took the site as it stands.
    """

    point: str
    body: int
    offset: np.ndarray
    radius: float
    geom: str | None
    note: str | None


def _collides(m: mujoco.MjModel, g: int) -> bool:
    return bool(m.geom_contype[g] or m.geom_conaffinity[g])


def resolve_contact(model: mujoco.MjModel, toe: str, key: str, file) -> Contact:
    """The contact point of a leg whose ``toe:`` names ``toe`` (key ``key`` of ``file``).

    A foot geom must be a sphere: the contact point is its centre and the floor touches it one
    radius below.  A site that lies inside a colliding sphere of its own body is that sphere's
    foot site: the contact point is the sphere's centre, and a site away from the centre (by more
    than :data:`GEOMETRY_TOL`) is corrected to it, with a note saying so.  A site in no sphere is a
    bare contact point (radius 0).
    """
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, toe)
    gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, toe)
    if sid < 0 and gid < 0:
        raise InputError(file, key, toe, "no site or geom of this name in the asset")
    if sid < 0:
        if model.geom_type[gid] != mujoco.mjtGeom.mjGEOM_SPHERE:
            raise InputError(
                file,
                key,
                toe,
                f"geom {toe} is a {mujoco.mjtGeom(model.geom_type[gid]).name[7:].lower()}: a foot "
                "geom must be a sphere (or name a site at the contact point)",
            )
        body = int(model.geom_bodyid[gid])
        radius = float(model.geom_size[gid, 0])
        return Contact(toe, body, model.geom_pos[gid].copy(), radius, toe, None)
    body = int(model.site_bodyid[sid])
    site = model.site_pos[sid]
    spheres = [
        g
        for g in range(model.ngeom)
        if model.geom_bodyid[g] == body
        and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE
        and _collides(model, g)
        and np.linalg.norm(model.geom_pos[g] - site) <= model.geom_size[g, 0] + GEOMETRY_TOL
    ]
    if not spheres:
        return Contact(toe, body, site.copy(), 0.0, None, None)
    g = min(spheres, key=lambda g: np.linalg.norm(model.geom_pos[g] - site))
    centre, radius = model.geom_pos[g].copy(), float(model.geom_size[g, 0])
    name = model.geom(g).name or f"#{g}"
    off = float(np.linalg.norm(centre - site))
    note = None
    if off > GEOMETRY_TOL:
        note = (
            f"{key}: site {toe} is {1e3 * off:.1f} mm from the centre of its foot sphere "
            f"{name} (radius {1e3 * radius:.1f} mm): corrected, the contact point is the "
            "sphere's centre and the floor touches it one radius below"
        )
    return Contact(toe, body, centre, radius, model.geom(g).name or None, note)


def _check_radii(contacts: Sequence[Contact], cfg: RobotConfig) -> None:
    """The gait puts every stance contact point one radius above one flat floor: all four legs
    must have the same radius."""
    radii = [c.radius for c in contacts]
    for leg, c in zip(cfg.legs, contacts):
        if abs(c.radius - radii[0]) > GEOMETRY_TOL:
            raise InputError(
                cfg.file,
                f"legs.{leg.label}.toe",
                leg.toe,
                f"contact radius {c.radius:g} m differs from leg {cfg.legs[0].label}'s "
                f"{radii[0]:g} m (foot-sphere radii, 0 for a bare site): the four contact points "
                "must sit at one height above a flat floor",
            )


# --------------------------------------------------------------------------------------------
# qdz's dynamics model


def dynamics_spec(
    spec: mujoco.MjSpec, model: mujoco.MjModel, contacts: Sequence[Contact], leg_joints, file
) -> list[str]:
    """Turn ``spec`` (the user's MJCF, compiled as ``model``) into qdz's dynamics model, in place;
    return notes on what changed that the user may not expect.

    * Every body's inertial is frozen to MuJoCo's compiled values, then every geom is removed (and
      the meshes, height fields and skins that only geoms use): qdz's dynamics need no collision,
      and MJX implements collisions for some geom pairs only (not cylinder-box).  The world's
      geoms (a floor) go with them.
    * Contact pairs, exclusions and sensors are removed (qdz uses none).
    * Each leg gets a site at its contact point under its ``toe:`` name (:func:`resolve_contact`).
    * Leg joints' ``frictionloss`` (dry friction, a constraint force in MuJoCo) is set to 0:
      qdz's dynamics are smooth.
    * The simulation options (integrator, friction cone, solver, enable flags) are MuJoCo's
      defaults: qdz simulates nothing with this model, and MJX 3.17 refuses some of them (the
      implicit integrator, the PGS solver).  Gravity and the disable flags stay.
    """
    notes = []
    opt = spec.option
    opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    opt.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
    opt.jacobian = mujoco.mjtJacobian.mjJAC_AUTO
    opt.enableflags = 0
    by_id = {b.id: b for b in spec.bodies}
    for bid, body in by_id.items():
        if bid == 0:
            continue
        if not body.name:
            body.name = f"qdz_body_{bid}"  # masked_submodel finds bodies by name
        body.explicitinertial = True
        body.mass = float(model.body_mass[bid])
        body.ipos = model.body_ipos[bid].copy()
        body.iquat = model.body_iquat[bid].copy()
        body.inertia = model.body_inertia[bid].copy()
        body.fullinertia = [np.nan] * 6
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    spec.compiler.settotalmass = -1.0  # the frozen masses already carry it; a sub-model must not
    n_world = sum(model.geom_bodyid == 0)
    removed = {
        "geoms": list(spec.geoms),
        "pairs": list(spec.pairs),
        "excludes": list(spec.excludes),
        "sensors": list(spec.sensors),
    }
    for items in removed.values():
        for item in items:
            spec.delete(item)
    for item in list(spec.meshes) + list(spec.hfields) + list(spec.skins):
        spec.delete(item)
    counts = [f"{len(v)} {k}" for k, v in removed.items() if v]
    if n_world and counts:
        counts[0] += f" ({n_world} of them the world's: a floor, ignored)"
    notes.append(
        "removed from qdz's dynamics model (inertials frozen first; MJX gets no collision): "
        + ", ".join(counts)
    )
    for c in contacts:
        old = spec.site(c.point)
        if old is not None:
            spec.delete(old)
        by_id[c.body].add_site(name=c.point, pos=c.offset.tolist())
        if c.note:
            notes.append(c.note)
    rubbing = [j for j in leg_joints if np.any(spec.joint(j).frictionloss)]
    for j in rubbing:
        spec.joint(j).frictionloss = 0.0
    if rubbing:
        notes.append(
            f"frictionloss of {len(rubbing)} leg joints (dry friction, e.g. "
            f"{rubbing[0]}: {model.dof_frictionloss[model.joint(rubbing[0]).dofadr[0]]:g} N m) "
            "is not modelled: qdz's dynamics are smooth (MuJoCo replay keeps it)"
        )
    return notes


def masked_submodel(
    spec: mujoco.MjSpec,
    model: mujoco.MjModel,
    trunk: str,
    keep: Sequence[str],
    fraction: float = 0.5,
    file=None,
) -> mujoco.MjModel:
    """A sub-model of ``model``: the trunk with ``fraction`` of its inertia plus the trunk's child
    subtrees named in ``keep`` (paper Sec. II-B: each biped carries half of the trunk).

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
    sub.compiler.settotalmass = -1.0  # a settotalmass would rescale the half trunk
    tb = sub.body(trunk)
    tb.mass = tb.mass * fraction
    tb.inertia = np.asarray(tb.inertia) * fraction
    for joint in tb.joints:
        joint.armature *= fraction
        joint.damping *= fraction
        joint.stiffness *= fraction
        joint.frictionloss *= fraction
    for child in list(tb.bodies):
        if child.name in keep:
            continue
        b, j, s = _subtree_names(child)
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
      config: the validated :class:`~qdz.config.RobotConfig`; ``config.asset`` is the user's MJCF
        as it ships (free joint, geoms and all).
      spec: qdz's dynamics model as an ``MjSpec``: base joints, frozen inertials, no geoms, a site
        at each contact point (:func:`dynamics_spec`).
      quad: the quadruped :class:`Mechanism`: 18 coordinates, contact points of legs 0..3, 12
        inputs.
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
      contact_radius: (4,) the foot-sphere radius of each leg (m), 0.0 for a bare site.  The
        contact point (the quad Mechanism's point) is the sphere's centre; the floor is one radius
        below it.
      contact_body: (4,) int, the body carrying each contact point (its id is the same in the
        user's MJCF as compiled by MuJoCo, free joint and all).
      contact_offset: (4, 3) each contact point in its body's frame (m).
      contact_geom: (4,) the foot sphere's geom name, or None for a bare site.
      freejoint: True when the asset's trunk had a free joint that qdz converted.
      notes: what qdz changed in the MJCF that a user may not expect (printed by check-model).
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
    contact_radius: np.ndarray
    contact_body: np.ndarray
    contact_offset: np.ndarray
    contact_geom: tuple[str | None, ...]
    freejoint: bool
    notes: tuple[str, ...]

    @property
    def name(self) -> str:
        return self.config.name

    @property
    def mass(self) -> float:
        return float(self.quad.mj_model.body_subtreemass[0])

    def biped(self, which: str) -> Mechanism:
        return {"front": self.front, "rear": self.rear}[which]

    @property
    def contact_body_names(self) -> tuple[str, ...]:
        """(4,) names of the bodies carrying the contact points, to find them in a scene that
        includes the robot's MJCF (body ids there may differ)."""
        return tuple(self.quad.mj_model.body(int(b)).name for b in self.contact_body)

    def leg_slice(self, leg: int) -> slice:
        """Slice of q (18,) holding the three joints of ``leg``."""
        return slice(6 + 3 * leg, 9 + 3 * leg)


def _prepare(spec: mujoco.MjSpec) -> None:
    """Compiler settings that change body frames or the body tree but not the physics, off: qdz
    addresses bodies by the ids MuJoCo gives the MJCF, and a free joint it converts must keep the
    trunk frame the MJCF declares (``alignfree`` would move it onto the principal axes)."""
    spec.compiler.alignfree = False
    spec.compiler.fusestatic = False


def _check_legs(spec, trunk, cfg: RobotConfig, model: mujoco.MjModel):
    """Every leg joint must exist and be a hinge, and each leg must be a chain hanging off the
    trunk with its toe on the knee's body or below; returns each leg's root body (a child of the
    trunk) and its :class:`Contact`, in paper order."""
    file = cfg.file
    leg_roots, contacts = [], []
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
                raise InputError(
                    file,
                    f"{key}.joints",
                    jname,
                    f"the {kind} joint must be a hinge, not a "
                    f"{mujoco.mjtJoint(joint.type).name[6:].lower()} joint",
                )
            chain.append(joint.parent)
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
        contact = resolve_contact(model, leg.toe, f"{key}.toe", file)
        contacts.append(contact)
        if model.body(contact.body).name not in _subtree_names(chain[-1])[0]:
            raise InputError(
                file, f"{key}.toe", leg.toe, "the toe must be on the knee's body or below it"
            )
        if root.name in [r.name for r in leg_roots]:
            raise InputError(
                file, f"{key}.joints", leg.joints[0], "two legs share one body under the trunk"
            )
        leg_roots.append(root)
    return leg_roots, contacts


def load_robot(config: str | os.PathLike | RobotConfig) -> Robot:
    """Load a quadruped from a robot config (a path or a parsed :class:`RobotConfig`).

    The user's MJCF is compiled as it ships, checked (:func:`check_supported`), and turned into
    qdz's dynamics model (:func:`dynamics_spec`, :func:`normalize_base`); see docs/robots.md."""
    cfg = config if isinstance(config, RobotConfig) else load_robot_config(config)
    spec = load_mjcf(cfg.asset)
    _prepare(spec)
    original = compile_spec(spec, cfg.asset)
    trunk = _find_trunk(spec, cfg.trunk, cfg.file)
    check_supported(original, trunk.id, cfg.asset)
    leg_roots, contacts = _check_legs(spec, trunk, cfg, original)
    _check_radii(contacts, cfg)
    leg_joint_names = [j for leg in cfg.legs for j in leg.joints]
    freejoint = any(j.type == mujoco.mjtJoint.mjJNT_FREE for j in trunk.joints)
    notes = dynamics_spec(spec, original, contacts, leg_joint_names, cfg.asset)
    n_keys = original.nkey
    base_joints = normalize_base(spec, trunk, cfg.asset)
    if freejoint:
        notes.insert(
            0,
            f"free joint of body {trunk.name} replaced by base joints {', '.join(base_joints)} "
            "(no damping, armature or stiffness, as the free joint)"
            + (f"; {n_keys} keyframe(s) ignored" if n_keys else ""),
        )

    model = compile_spec(spec, cfg.asset)
    _check_joint_set(model, base_joints, leg_joint_names, cfg.asset)
    coords = list(BASE_COORDS) + [
        f"{LEG_NAMES[leg.index]}_{kind}" for leg in cfg.legs for kind in LEG_JOINTS
    ]
    toes = [c.point for c in contacts]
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
    return _assemble(cfg, spec, quad, bipeds, idx, contacts, freejoint, notes)


def _check_joint_set(model, base_joints, leg_joint_names, asset) -> None:
    others = [
        model.joint(i).name
        for i in range(model.njnt)
        if model.joint(i).name not in set(base_joints) | set(leg_joint_names)
    ]
    if others:
        raise InputError(
            asset,
            "joints",
            others,
            "not a 12-joint quadruped: these joints are in no leg of the leg map",
        )
    if model.nu != 12:
        raise InputError(
            asset,
            "actuators",
            model.nu,
            "a 12-joint quadruped needs 12 actuators, one per leg joint",
        )


def _assemble(cfg, spec, quad, bipeds, idx, contacts, freejoint, notes) -> Robot:
    """The :class:`Robot` from its mechanisms: mirror map, relabeling, limits."""
    model = quad.mj_model
    leg_joint_names = list(quad.inputs)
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
        np.array([c.radius for c in contacts]),
        np.array([c.body for c in contacts]),
        np.array([c.offset for c in contacts]),
        tuple(c.geom for c in contacts),
        freejoint,
        tuple(notes),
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
                    f"not the mirror image of {cfg.legs[left].joints[k]}: the legs must be "
                    "left/right symmetric",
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
    leg 1 <-> 3, each with S applied.  R @ R = I."""
    R = np.zeros((18, 18))
    R[:6, :6] = np.diag([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
    S = np.diag(mirror)
    for a, b in ((0, 2), (2, 0), (1, 3), (3, 1)):
        R[6 + 3 * a : 9 + 3 * a, 6 + 3 * b : 9 + 3 * b] = S
    return R
