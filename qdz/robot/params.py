"""Robot parameters as traced inputs: the inertial and geometric fields of qdz's dynamics model.

By default the gait NLP's programs bake the robot in as constants (``Mechanism.mjx``).  A
:class:`RobotParams` in :attr:`qdz.gait.spec.GaitParams.robot` makes the fields below traced
inputs instead: every rigid-body term is then a function of them, so that the implicit derivatives
of a solved gait (:mod:`qdz.solver.implicit`) extend to the robot (co-design, sensitivities), and a
sweep over a robot's mass or leg length compiles one program.

The parameters are the quadruped's (``robot.quad``, its body and site ids); each biped sees them
through its own ids, matched by name, with the trunk's mass and rotational inertia scaled as
:func:`qdz.robot.model.masked_submodel` scaled them (half the trunk each), so that the bipeds'
terms still sum to the quadruped's (Proposition 1) at any parameters.

MJX reads these fields at run time (``kinematics``, ``com_pos``, ``crb``, ``rne``); the compile-time
statistics MuJoCo derives from them (``body_subtreemass``, ``*_invweight0``) are not recomputed:
the rigid-body terms qdz evaluates do not read them.

Named parameters (:func:`parameter_direction`), in the robot config's vocabulary:

* ``trunk_mass`` (kg); ``trunk_com_x``, ``trunk_com_z`` (m, the trunk's centre of mass in the
  trunk's frame, forward and up): the config's ``trunk`` body;
* ``lower_leg_length`` (m): every leg's contact point moved along the line from its knee axis to
  the contact point (the lower leg's inertial unchanged);
* ``mass[BODY]``, ``com_x[BODY]`` .. ``com_z[BODY]``, ``inertia_x[BODY]`` .. ``inertia_z[BODY]``,
  ``pos_x[BODY]`` .. ``pos_z[BODY]`` (a body's position in its parent's frame): any body of the
  MJCF by name.

The named parameters keep the robot left/right symmetric, as the gaits' relabeling and a robot
config require (:func:`qdz.robot.model.derive_mirror`); a lateral move (``com_y[...]``, one leg's
``pos_y[...]``) has derivatives, but the symmetric gait NLP is then no longer the robot's.
"""

from __future__ import annotations

import copy
import re

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from qdz.errors import InputError

#: The MJX model fields a :class:`RobotParams` carries, in its field order.
FIELDS = ("body_mass", "body_ipos", "body_inertia", "body_pos", "site_pos")
#: The named parameters of the trunk and the legs (module docstring), in table order.
NAMED = ("trunk_mass", "trunk_com_x", "trunk_com_z", "lower_leg_length")
#: Per-body parameters: name -> (field, component or None).
_PER_BODY = {
    "mass": ("body_mass", None),
    **{f"com_{a}": ("body_ipos", i) for i, a in enumerate("xyz")},
    **{f"inertia_{a}": ("body_inertia", i) for i, a in enumerate("xyz")},
    **{f"pos_{a}": ("body_pos", i) for i, a in enumerate("xyz")},
}
_BODY_PARAMETER = re.compile(r"^(\w+)\[(.+)\]$")


@struct.dataclass
class RobotParams:
    """The traced fields of the quadruped's dynamics model (nbody bodies, nsite sites of
    ``robot.quad.mj_model``; a batch adds a leading axis).

    Attributes:
      body_mass: (nbody,) each body's mass (kg).
      body_ipos: (nbody, 3) each body's centre of mass in its own frame (m).
      body_inertia: (nbody, 3) principal moments of inertia (kg m^2), about axes ``body_iquat``.
      body_pos: (nbody, 3) each body's position in its parent's frame (m): the link lengths.
      site_pos: (nsite, 3) each site's position in its body's frame (m): the contact points.
    """

    body_mass: jax.Array
    body_ipos: jax.Array
    body_inertia: jax.Array
    body_pos: jax.Array
    site_pos: jax.Array


def nominal(robot) -> RobotParams:
    """The robot's own values (float64 arrays): the point every derivative is taken at unless a
    caller moves it."""
    m = robot.quad.mj_model
    return RobotParams(**{f: jnp.asarray(np.array(getattr(m, f)), float) for f in FIELDS})


def _maps(quad, mech) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(body ids in quad of mech's bodies, site ids in quad of mech's sites, mech's inertia scale
    per body: its mass over the quadruped's, 1 where the quadruped's is 0)."""
    key = (id(quad), id(mech))
    if key not in _MAPS:
        q, m = quad.mj_model, mech.mj_model
        body = np.array([q.body(m.body(b).name).id if b else 0 for b in range(m.nbody)])
        site = np.array([q.site(m.site(s).name).id for s in range(m.nsite)], int)
        qm = q.body_mass[body]
        scale = np.where(qm > 0, m.body_mass / np.where(qm > 0, qm, 1.0), 1.0)
        _MAPS[key] = (body, site, scale, quad, mech)  # mechanisms kept alive: their ids stay
    return _MAPS[key][:3]


_MAPS: dict = {}


def fields_of(quad, mech, rp: RobotParams) -> dict[str, jax.Array]:
    """The MJX fields of ``mech`` (the quadruped or one of its bipeds) at the quadruped's
    parameters ``rp``: gathered by name, the masked trunk's inertia scaled."""
    body, site, scale = _maps(quad, mech)
    return {
        "body_mass": rp.body_mass[body] * scale,
        "body_ipos": rp.body_ipos[body],
        "body_inertia": rp.body_inertia[body] * scale[:, None],
        "body_pos": rp.body_pos[body],
        "site_pos": rp.site_pos[site],
    }


def model_of(quad, mech, rp: RobotParams | None):
    """``mech``'s MJX model with the fields of ``rp`` (None: ``mech.mjx`` itself)."""
    if rp is None:
        return mech.mjx
    return mech.mjx.replace(**fields_of(quad, mech, rp))


def zeros(robot) -> RobotParams:
    """A zero tangent of the robot's parameters."""
    return jax.tree.map(jnp.zeros_like, nominal(robot))


def parameter_direction(robot, name: str, file=None, key: str = "parameters") -> RobotParams:
    """The tangent of :class:`RobotParams` that a unit change of the named parameter ``name``
    makes (module docstring); an unknown name is an :class:`InputError` naming ``file`` and
    ``key``."""
    m = robot.quad.mj_model
    d = {f: np.zeros(np.shape(getattr(m, f))) for f in FIELDS}
    trunk = robot.config.trunk
    per_body = {"trunk_mass": ("mass", trunk)}
    per_body.update({f"trunk_com_{a}": (f"com_{a}", trunk) for a in "xz"})
    match = _BODY_PARAMETER.match(name)
    if name in per_body or (match and match.group(1) in _PER_BODY):
        kind, body = per_body[name] if name in per_body else match.groups()
        b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body)
        if b <= 0:
            raise InputError(file, key, name, f"the robot {robot.name} has no body {body!r}")
        field, axis = _PER_BODY[kind]
        d[field][b] = 1.0 if axis is None else np.eye(3)[axis]
    elif name == "lower_leg_length":
        for leg in range(4):
            field, row, unit = _leg_extension(robot, leg)
            d[field][row] = unit
    else:
        raise InputError(
            file,
            key,
            name,
            "not a robot parameter: one of " + ", ".join(NAMED) + ", or mass[BODY], com_x[BODY]"
            " (y, z), inertia_x[BODY] (y, z), pos_x[BODY] (y, z)",
        )
    return RobotParams(**{f: jnp.asarray(v, float) for f, v in d.items()})


def _leg_extension(robot, leg: int) -> tuple[str, int, np.ndarray]:
    """(field, row, unit vector): what moves a leg's contact point 1 m farther from its knee axis,
    along the line from the axis to the point, in the knee body's frame.  The contact point's
    site when it is on the knee's body, else the position of the knee body's child on the path
    to it (a foot body), which carries the point along."""
    m = robot.quad.mj_model
    knee = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, robot.joint_names[3 * leg + 2])
    knee_body = int(m.jnt_bodyid[knee])
    site = int(robot.quad.point_sites[leg])
    chain = [int(m.site_bodyid[site])]
    offset = m.site_pos[site].copy()  # the contact point in the knee body's frame, walked up
    while chain[-1] != knee_body:
        b = chain[-1]
        offset = m.body_pos[b] + _rotate(m.body_quat[b], offset)
        chain.append(int(m.body_parentid[b]))
    # The knee axis' point nearest the contact point, in the knee body's frame.
    anchor, axis = m.jnt_pos[knee], m.jnt_axis[knee] / np.linalg.norm(m.jnt_axis[knee])
    r = offset - anchor
    r = r - axis * (axis @ r)
    unit = r / np.linalg.norm(r)
    if len(chain) == 1:
        return "site_pos", site, unit
    return "body_pos", chain[-2], unit


def _rotate(quat: np.ndarray, v: np.ndarray) -> np.ndarray:
    out = np.zeros(3)
    mujoco.mju_rotVecQuat(out, np.asarray(v, float), np.asarray(quat, float))
    return out


def lower_leg_length(robot, model: mujoco.MjModel | None = None) -> np.ndarray:
    """(4,) each leg's distance from its knee axis to its contact point (m), in ``model`` (default:
    the quadruped's own; a model of the same tree with other parameters, e.g.
    :func:`c_model`)."""
    m = robot.quad.mj_model if model is None else model
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    out = []
    for leg in range(4):
        knee = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, robot.joint_names[3 * leg + 2])
        r = d.site_xpos[int(robot.quad.point_sites[leg])] - d.xanchor[knee]
        out.append(np.linalg.norm(np.cross(r, d.xaxis[knee])))
    return np.asarray(out)


def c_model(mech, fields: dict) -> mujoco.MjModel:
    """A copy of ``mech``'s MuJoCo model with the MJX ``fields`` (:func:`fields_of`) written in:
    the C engine's model at those parameters, the reference the MJX terms are tested against.

    The compiler's ``*_sameframe`` flags are cleared: MuJoCo C skips a body's inertial offset (and
    a site's) where the compiled model had none, so a centre of mass moved off a body's origin
    would otherwise be ignored (1 % of the mass matrix at a 2 cm shift of the Vision 60's trunk).
    MJX does not read them."""
    m = copy.copy(mech.mj_model)
    for name, value in fields.items():
        getattr(m, name)[:] = np.asarray(value)
    m.body_sameframe[:] = 0
    m.site_sameframe[:] = 0
    return m


def write_robot(robot, rp: RobotParams, directory, name: str | None = None):
    """Write the robot at the parameters ``rp`` as a robot config and its MJCF into ``directory``
    (created; an existing file is refused): the user's MJCF with each changed body's inertial
    written explicitly (mass, centre of mass, principal inertia), each moved body's ``pos`` and
    each moved contact point's site and foot sphere shifted by the change, and the robot config
    with ``asset:`` pointing at it (no ``scene:``: the replay builds one on the new MJCF, and
    ``paper:`` is dropped).  Returns the config's path.  Meshes and textures stay where the
    original MJCF's directories are.  ``MjSpec.to_xml`` prints 6 significant digits, so the
    written robot has ``rp``'s values to 5e-6 of each (load it back for its exact ones)."""
    from pathlib import Path

    import yaml

    name = name or f"{robot.name}_moved"
    out = Path(directory)
    cfg_path, xml_path = out / f"{name}.yaml", out / f"{name}.xml"
    for f in (cfg_path, xml_path):
        if f.exists():
            raise InputError(f, None, None, "exists: give another directory or name")
    asset = Path(robot.config.asset)
    spec = mujoco.MjSpec.from_file(str(asset))
    for attr in ("meshdir", "texturedir"):
        setattr(spec.compiler, attr, str(asset.parent / (getattr(spec.compiler, attr) or "")))
    _write_bodies(robot, spec, rp)
    _write_contacts(robot, spec, rp)
    data = yaml.safe_load(Path(robot.config.file).read_text())
    data.update(name=name, asset=xml_path.name)
    for key in ("scene", "paper"):
        data.pop(key, None)
    out.mkdir(parents=True, exist_ok=True)
    xml_path.write_text(spec.to_xml())
    cfg_path.write_text(yaml.safe_dump(data, sort_keys=False))
    return cfg_path


def _write_bodies(robot, spec, rp: RobotParams) -> None:
    """The inertials and positions of the bodies ``rp`` changes, into the user's ``spec``."""
    m, p0 = robot.quad.mj_model, nominal(robot)
    new = {f: np.asarray(getattr(rp, f)) for f in FIELDS}
    old = {f: np.asarray(getattr(p0, f)) for f in FIELDS}
    for b in range(1, m.nbody):
        body = spec.body(m.body(b).name)
        inertial = ("body_mass", "body_ipos", "body_inertia")
        if any(not np.array_equal(new[f][b], old[f][b]) for f in inertial):
            body.explicitinertial = True
            body.mass = float(new["body_mass"][b])
            body.ipos = new["body_ipos"][b].copy()
            body.iquat = m.body_iquat[b].copy()
            body.inertia = new["body_inertia"][b].copy()
            body.fullinertia = [np.nan] * 6
        moved = new["body_pos"][b] - old["body_pos"][b]
        if np.any(moved):
            body.pos = np.asarray(body.pos) + moved


def _write_contacts(robot, spec, rp: RobotParams) -> None:
    """Each moved contact point's site (and its foot sphere, which the point is the centre of)
    shifted by the change, in the user's ``spec``."""
    m = robot.quad.mj_model
    moved = np.asarray(rp.site_pos) - np.asarray(nominal(robot).site_pos)
    for leg in range(4):
        s = int(robot.quad.point_sites[leg])
        if not np.any(moved[s]):
            continue
        site = spec.site(m.site(s).name)
        if site is not None:
            site.pos = np.asarray(site.pos) + moved[s]
        if robot.contact_geom[leg] is not None:
            geom = spec.geom(robot.contact_geom[leg])
            geom.pos = np.asarray(geom.pos) + moved[s]
