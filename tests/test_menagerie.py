"""A robot MJCF as it ships, in the style of MuJoCo Menagerie, loads from a robot config alone.

The fixture (tests/fixtures/menagerie_quadruped) has a free-joint trunk, its own floor,
cylinder/box self-collision geoms, default classes that give every joint damping, armature and
friction loss, foot spheres whose sites sit off their centres, sensors, a keyframe and the
actuators in the maker's order.  These tests check qdz's dynamics model against the MJCF as
MuJoCo compiles it, free joint and all.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import N_STATES, ROOT, SEED, VISION60

import qdz
from qdz.cli import main
from qdz.robot import dynamics as dyn
from qdz.robot._mjx import mjx
from qdz.robot.reference import c_terms, random_states, rel_err, run_checks

FIXTURE = ROOT / "tests" / "fixtures" / "menagerie_quadruped"
CONFIG = FIXTURE / "quadruped.yaml"
ASSET = FIXTURE / "quadruped.xml"
#: The fixture's foot-sphere radius (m), from its "foot" default class.
FOOT_RADIUS = 0.022
#: The converted model against the free-joint model after the change of coordinates: the same
#: rigid bodies in two parametrizations, each term computed by MuJoCo C in float64 and then
#: multiplied by the change of coordinates G (3x3 Euler-rate block): round-off of a few
#: operations (measured: 2e-17 in D, 2e-16 in H and J at 20 states), while the default class's
#: damping 2 and armature 0.01 on the base joints show as 7e-4 in D and 2e-2 in H.
#: (:func:`test_conversion_check_sees_default_class_base_joints` keeps that margin measured.)
CONVERSION_RTOL = 1e-12


@pytest.fixture(scope="module")
def menagerie():
    return qdz.load_robot(CONFIG)


@pytest.fixture(scope="module")
def original():
    """The MJCF as MuJoCo compiles it: free joint, floor, collision geoms, keyframe."""
    return mujoco.MjModel.from_xml_path(str(ASSET))


def test_fixture_has_what_it_claims(original):
    """The fixture holds every feature the loader must handle (else the tests prove nothing)."""
    m = original
    assert m.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE and m.nq == 19 and m.nkey == 1
    types = {mujoco.mjtGeom(t) for t in m.geom_type[m.geom_contype > 0]}
    assert {mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_BOX} <= types
    assert np.any(m.geom_bodyid == 0), "its own floor"
    legs = m.jnt_dofadr[1:]
    assert np.all(m.dof_damping[legs] == 2.0) and np.all(m.dof_armature[legs] == 0.01)
    assert [m.actuator(i).name for i in range(3)] == ["FR_hip", "FR_thigh", "FR_calf"]
    site, foot = m.site("FL_foot"), m.geom("FL")
    assert np.linalg.norm(site.pos - foot.pos) > 0.01, "the foot site is off the sphere's centre"
    with pytest.raises(NotImplementedError, match="collisions not implemented"):
        mjx.put_model(m)


def test_loads_as_shipped(menagerie, original):
    r = menagerie
    assert r.freejoint and r.config.asset == ASSET
    assert r.asset_hash == qdz.robot.model.file_hash(ASSET)
    m = r.quad.mj_model
    assert (m.nq, m.nv, m.nu, m.ngeom, m.npair, m.nsensor, m.nkey) == (18, 18, 12, 0, 0, 0, 0)
    base = r.quad.qpos_of[:6]
    for field in ("dof_damping", "dof_armature", "dof_frictionloss"):
        np.testing.assert_array_equal(getattr(m, field)[base], 0.0, err_msg=field)
    np.testing.assert_array_equal(m.jnt_stiffness[m.dof_jntid[base]], 0.0)
    np.testing.assert_array_equal(m.dof_damping[r.quad.qpos_of[6:]], 2.0)
    np.testing.assert_array_equal(m.dof_armature[r.quad.qpos_of[6:]], 0.01)
    np.testing.assert_allclose(r.mass, original.body_subtreemass[0], rtol=1e-15)
    assert r.actuator_names[:3] == ("FL_hip", "FL_thigh", "FL_calf"), "paper order"
    r.quad.mjx, r.front.mjx, r.rear.mjx  # MJX takes every model: no collision pairs left
    notes = "\n".join(r.notes)
    assert "free joint of body base replaced" in notes and "1 keyframe(s) ignored" in notes
    assert "a floor" in notes and "frictionloss of 12 leg joints" in notes


def _euler_rate_map(a):
    """T (3, 3) with omega_body = T(a) a' for intrinsic Z-Y-X Euler angles a = (yaw, pitch, roll)
    (hinges about z, then the new y, then the new x)."""
    _, p, r = a[0], a[1], a[2]
    cr, sr, cp, sp = jnp.cos(r), jnp.sin(r), jnp.cos(p), jnp.sin(p)
    rx_t = jnp.array([[1.0, 0.0, 0.0], [0.0, cr, sr], [0.0, -sr, cr]])  # Rx(roll)^T
    ry_t = jnp.array([[cp, 0.0, -sp], [0.0, 1.0, 0.0], [sp, 0.0, cp]])  # Ry(pitch)^T
    ez, ey, ex = jnp.eye(3)[2], jnp.eye(3)[1], jnp.eye(3)[0]
    return jnp.stack([rx_t @ ry_t @ ez, rx_t @ ey, ex], axis=1)


def _quat_zyx(a) -> np.ndarray:
    quat = np.array([1.0, 0.0, 0.0, 0.0])
    for angle, axis in zip(a, np.eye(3)[::-1]):  # z, y, x
        qa, out = np.zeros(4), np.zeros(4)
        mujoco.mju_axisAngle2Quat(qa, axis, angle)
        mujoco.mju_mulQuat(out, quat, qa)
        quat = out
    return quat


def _original_terms(robot, model, q, dq):
    """D, H, p, J of the free-joint MJCF (MuJoCo C) in qdz's coordinates q, dq (18,): with the
    free joint's qvel v = G(q) dq (linear velocity in the world, angular in the trunk frame),
    D = G^T M G, H = G^T (M G' dq + bias - passive), J = J_free G at the foot-sphere centres."""
    data = mujoco.MjData(model)
    legs_q = [model.joint(j).qposadr[0] for j in robot.joint_names]
    legs_v = [model.joint(j).dofadr[0] for j in robot.joint_names]
    data.qpos[:3] = q[:3]
    data.qpos[3:7] = _quat_zyx(q[3:6])
    data.qpos[legs_q] = q[6:]
    G = np.zeros((model.nv, 18))
    G[:3, :3] = np.eye(3)
    G[3:6, 3:6] = _euler_rate_map(jnp.asarray(q[3:6]))
    G[legs_v, np.arange(6, 18)] = 1.0
    _, Gdot_dq = jax.jvp(
        lambda a: _euler_rate_map(a) @ jnp.asarray(dq[3:6]),
        (jnp.asarray(q[3:6]),),
        (jnp.asarray(dq[3:6]),),
    )
    data.qvel[:] = G @ dq
    mujoco.mj_forward(model, data)
    M = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, M)
    acc = np.zeros(model.nv)
    acc[3:6] = Gdot_dq
    H = G.T @ (M @ acc + data.qfrc_bias - data.qfrc_passive)
    p, J = [], []
    for geom in robot.contact_geom:
        g = model.geom(geom).id
        jp = np.zeros((3, model.nv))
        mujoco.mj_jac(model, data, jp, None, data.geom_xpos[g], model.geom_bodyid[g])
        p.append(data.geom_xpos[g].copy())
        J.append(jp @ G)
    return {"D": G.T @ M @ G, "H": H, "p": np.array(p), "J": np.array(J)}


def test_free_joint_conversion_is_exact(menagerie, original):
    """qdz's converted model (MuJoCo C and MJX) has the free-joint model's D, H, contact points and
    contact Jacobians after the change of coordinates, at N_STATES random states."""
    q, dq, _ = random_states(menagerie, N_STATES, SEED)
    mjx_terms = jax.device_get(
        jax.jit(jax.vmap(lambda a, b: dyn.terms(menagerie.quad, a, b)))(q, dq)
    )
    for i in range(N_STATES):
        ref = _original_terms(menagerie, original, q[i], dq[i])
        conv = c_terms(menagerie.quad, q[i], dq[i])
        for key in ref:
            err = rel_err(conv[key], ref[key])
            assert err <= CONVERSION_RTOL, f"{key} at state {i}: converted vs free joint {err:.1e}"
            err = rel_err(getattr(mjx_terms, key)[i], ref[key])
            assert err <= CONVERSION_RTOL, f"{key} at state {i}: MJX vs free joint {err:.1e}"


def test_conversion_check_sees_default_class_base_joints(menagerie, original):
    """The comparison above is sensitive: base joints with the fixture's default-class damping 2
    and armature 0.01 (what MjSpec gives a new joint) differ from the free joint by far more than
    CONVERSION_RTOL."""
    spec = menagerie.spec.copy()
    m = menagerie.quad.mj_model
    joints = [m.joint(int(m.dof_jntid[a])).name for a in menagerie.quad.qpos_of]
    for name in joints[:6]:
        spec.joint(name).damping = [2.0, 0.0, 0.0]
        spec.joint(name).armature = 0.01
    model = spec.compile()
    q, dq, _ = random_states(menagerie, 3, SEED)
    damped = qdz.Mechanism.from_model(
        "damped base",
        model,
        menagerie.quad.coords,
        6,
        menagerie.quad.points,
        menagerie.quad.inputs,
        coord_joints=joints,
    )
    for i in range(3):
        ref = _original_terms(menagerie, original, q[i], dq[i])
        wrong = c_terms(damped, q[i], dq[i])
        assert rel_err(wrong["D"], ref["D"]) > 100 * CONVERSION_RTOL, "armature must show in D"
        assert rel_err(wrong["H"], ref["H"]) > 100 * CONVERSION_RTOL, "damping must show in H"


def test_contact_points_are_the_foot_sphere_centres(menagerie, original):
    r = menagerie
    np.testing.assert_array_equal(r.contact_radius, FOOT_RADIUS)
    assert r.contact_geom == ("FL", "RL", "FR", "RR") and r.quad.points[3] == "RR"
    for leg, body, offset in zip(r.config.legs, r.contact_body, r.contact_offset):
        foot = original.geom(r.contact_geom[leg.index])
        assert original.body(body).name == f"{leg.label}_calf"
        assert r.contact_body_names[leg.index] == f"{leg.label}_calf"
        np.testing.assert_array_equal(offset, foot.pos)
        corrected = [n for n in r.notes if n.startswith(f"legs.{leg.label}.toe")]
        if leg.toe.endswith("_foot"):
            (note,) = corrected
            assert f"site {leg.toe} is 12.6 mm from the centre of its foot sphere" in note
            assert "corrected" in note
        else:
            assert not corrected, "a foot geom named as the toe needs no correction"


def test_sites_at_the_sphere_centres_need_no_correction(tmp_path):
    text = ASSET.read_text().replace('pos="-0.006 0 -0.225"', 'pos="-0.002 0 -0.213"')
    cfg = _variant(tmp_path, text)
    robot = qdz.load_robot(cfg)
    assert not any("corrected" in n for n in robot.notes)
    np.testing.assert_array_equal(robot.contact_radius, FOOT_RADIUS)


def test_vision60_contact_points_unchanged(robot):
    """The Vision 60's toe sites are its foot spheres' centres: radius 0.02, sites unchanged."""
    np.testing.assert_array_equal(robot.contact_radius, 0.02)
    assert not robot.freejoint and not any("corrected" in n for n in robot.notes)
    shipped = mujoco.MjModel.from_xml_path(str(robot.config.asset))
    for leg, offset in zip(robot.config.legs, robot.contact_offset):
        np.testing.assert_array_equal(offset, shipped.site(leg.toe).pos)
        np.testing.assert_array_equal(
            robot.quad.mj_model.site(leg.toe).pos, shipped.site(leg.toe).pos
        )
    assert qdz.load_robot(VISION60).quad.points == ("toe0", "toe1", "toe2", "toe3")


def test_check_model_on_the_fixture(menagerie):
    """check-model's comparisons (MJX against MuJoCo C, the decomposition) pass on the fixture."""
    failed = [c for c in run_checks(menagerie, count=2, seed=1) if not c.passed]
    assert not failed, failed


# --------------------------------------------------------------------------------------------
# What qdz does not model: one message naming the file and the element, exit status 2.


def _variant(tmp_path, text):
    (tmp_path / "quadruped.xml").write_text(text)
    cfg = tmp_path / "quadruped.yaml"
    cfg.write_text(CONFIG.read_text())
    return cfg


def _edit(old, new):
    text = ASSET.read_text()
    assert text.count(old) >= 1, old
    return text.replace(old, new, 1)


_TAIL = '<body name="tail" pos="-0.25 0 0"><joint name="tail_ball" type="ball"/><geom size="0.02"/>'
UNSUPPORTED = {
    "tendon": (
        _edit(
            "  <sensor>",
            '  <tendon><fixed name="coupling"><joint joint="FL_hip_joint" coef="1"/>'
            '<joint joint="FR_hip_joint" coef="1"/></fixed></tendon>\n  <sensor>',
        ),
        "tendon coupling",
    ),
    "equality": (
        _edit(
            "  <sensor>",
            '  <equality><joint name="lock" joint1="FL_hip_joint" joint2="FR_hip_joint"/>'
            "</equality>\n  <sensor>",
        ),
        "equality lock",
    ),
    "ball joint": (
        _edit('<site name="imu"', _TAIL + '</body>\n      <site name="imu"'),
        "tail_ball",
    ),
    "slide joint in a leg": (
        _edit('name="FL_calf_joint"/>', 'name="FL_calf_joint" type="slide"/>'),
        "slide joint",
    ),
    "polynomial damping": (
        _edit('name="RL_thigh_joint"/>', 'name="RL_thigh_joint" damping="2 0.5"/>'),
        "joint RL_thigh_joint.damping",
    ),
    "position servo": (
        _edit(
            '<motor class="knee" name="FL_calf" joint="FL_calf_joint"/>',
            '<position class="knee" name="FL_calf" joint="FL_calf_joint" kp="50"/>',
        ),
        "actuator FL_calf",
    ),
    "damped free joint": (
        _edit("<freejoint/>", '<joint name="root" type="free"/>'),
        "joint root.damping",
    ),
    "gravity compensation": (
        _edit('childclass="quad">', 'childclass="quad" gravcomp="1">'),
        "body base.gravcomp",
    ),
    "fluid forces": (_edit('impratio="100"', 'impratio="100" density="1.2"'), "density"),
    "tilted gravity": (_edit('impratio="100"', 'impratio="100" gravity="1 0 -9.81"'), "gravity"),
    "foot geom not a sphere": (ASSET.read_text(), "geom floor is a plane"),
    "foot spheres of different radii": (
        _edit('<geom name="RR" class="foot"', '<geom name="RR" class="foot" size="0.03"'),
        "contact radius 0.03 m differs",
    ),
}


@pytest.mark.parametrize("case", list(UNSUPPORTED))
def test_unsupported_features_are_refused_by_name(tmp_path, capsys, case):
    text, words = UNSUPPORTED[case]
    cfg = _variant(tmp_path, text)
    if case == "foot geom not a sphere":  # the config names the floor as a foot
        cfg.write_text(CONFIG.read_text().replace("toe: RR,", "toe: floor,"))
    with pytest.raises(qdz.InputError) as info:
        qdz.load_robot(cfg)
    assert words in str(info.value), str(info.value)
    assert info.value.file in (str(cfg), str(tmp_path / "quadruped.xml")), str(info.value)
    assert main(["check-model", str(cfg), "--no-cache"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and words in err, err


def test_simulation_options_mjx_lacks_do_not_matter(tmp_path):
    """An implicit integrator and the PGS solver (which MJX 3.17 refuses) are simulation settings:
    qdz's dynamics model takes MuJoCo's defaults instead and MJX accepts it."""
    text = _edit('impratio="100"', 'impratio="100" integrator="implicit" solver="PGS"')
    robot = qdz.load_robot(_variant(tmp_path, text))
    assert int(robot.quad.mjx.opt.solver) == int(mujoco.mjtSolver.mjSOL_NEWTON)


def test_mjx_refusal_is_an_input_error(tmp_path):
    """Should MJX refuse a model qdz builds, the user gets an InputError naming the file, not
    MJX's traceback (a cylinder and a box that may collide: MJX 3.17 has no such collision)."""
    xml = """<mujoco><worldbody>
      <body><joint name="a" type="slide" axis="1 0 0"/><geom type="cylinder" size="0.1 0.1"/></body>
      <body><joint name="b" type="slide" axis="0 1 0"/><geom type="box" size="0.1 0.1 0.1"/></body>
      </worldbody><actuator><motor joint="a"/><motor joint="b"/></actuator></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    mech = qdz.Mechanism.from_model("pair", model, ["a", "b"], 0, [], ["a", "b"], file="pair.xml")
    with pytest.raises(qdz.InputError, match=r"pair\.xml: MJX cannot model pair"):
        mech.mjx
