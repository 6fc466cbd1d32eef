"""The replay scene and its coordinates (qdz.sim.scene), the replay's PD gains (robot config,
``--kp``/``--kd``), and validate's per-actuator torque check, on a hand-made gait (no solve).

The free-joint robot here is the Vision 60's own MJCF with its six base joints replaced by a free
joint (MjSpec), given a floor plane of its own as MuJoCo Menagerie's models have, and a robot
config without ``scene:``: qdz must replay it on a scene it builds itself."""

from __future__ import annotations

import dataclasses
import json
import math
import re

import mujoco
import numpy as np
import pytest
from conftest import ROOT, VISION60

import qdz
from qdz.cli import main
from qdz.config import load_robot_config
from qdz.gait.files import Gait, save_gait
from qdz.gait.guess import standing_pose
from qdz.gait.nlp import leg_reach
from qdz.sim.controllers import K_PLACE
from qdz.sim.replay import replay
from qdz.sim.scene import (
    FLOOR,
    OPTIONS,
    base_state,
    body_rates,
    euler_quat,
    euler_rates,
    free_state,
    quat_euler,
    scene_of,
)
from qdz.sim.validation import actuator_check, validate

#: Maps between Euler angles and quaternions / angular velocities, against MuJoCo's kinematics of
#: the same state: a few trigonometric evaluations on O(1) numbers, so float64 round-off (1e-16)
#: times the few tens of operations; 1e-12 leaves room and still catches any sign or axis error.
MAP_TOL = 1e-12
#: Random states for the maps (the foundation's comparisons with MuJoCo C use 20 or more).
N_STATES = 25
SEED = 4120
#: The same gait replayed 0.5 s in the Vision 60's scene.xml (six base joints: Euler angles) and in
#: the scene qdz builds from the free-joint MJCF (a quaternion), positions (m or rad) and rates (m/s
#: or rad/s) of base and joints.  In flight the two differ by the step's first-order error in
#: different coordinates (7e-6 m in 0.3 s, halving with the step).  In contact MuJoCo's constraint
#: solver, given the same state (equal contact positions, velocities, R and reference
#: accelerations), returns stance forces that differ by ~1e-5 of their size between the two
#: parametrizations (2e-3 N of 171 N), its Newton iteration stopping after one step at any
#: tolerance; the PD law carries that on, the same with the Euler, RK4 and implicit integrators and
#: at half the step.  Measured over 0.5 s: 2.2e-4 and 3.7e-3; with the free joint's angular velocity
#: given in the world frame instead of the body frame (a wrong map): 5.7e-3 and 0.11.  The bounds
#: sit between, about 5x from each.
SCENE_TOL_Q = 1e-3
SCENE_TOL_DQ = 2e-2
SECONDS = 0.5
#: The hand-made gait: step duration (s) and nodes.
T = 0.2
K = 11


@pytest.fixture(scope="module")
def free_robot(tmp_path_factory):
    """The Vision 60 with a free joint and its own floor at z = 0, no ``scene:`` in its config."""
    tmp = tmp_path_factory.mktemp("free")
    cfg = load_robot_config(VISION60)
    # The MJCF's text edited (MjSpec.to_xml writes 6 significant digits, which would change the
    # inertias): the six base joints become one free joint, and the world gets a floor.
    text = cfg.asset.read_text()
    base = re.compile(r'\s*<joint name="base_(x|y|z|yaw|pitch|roll)"[^>]*/>')
    assert len(base.findall(text)) == 6
    text = base.sub("", text, count=5)
    text = base.sub('\n      <freejoint name="root"/>', text, count=1)
    text = text.replace('<body name="body" pos="0 0 0">', '<body name="body" pos="0 0 0.45">')
    text = text.replace(
        "<worldbody>", '<worldbody>\n    <geom name="ground" type="plane" size="0 0 0.05"/>'
    )
    asset = tmp / "vision60_free.xml"
    asset.write_text(text)
    text = VISION60.read_text()
    text = text.replace("asset: ../../assets/vision60/vision60.xml", f"asset: {asset}")
    text = "\n".join(line for line in text.splitlines() if not line.startswith("scene:"))
    config = tmp / "vision60_free.yaml"
    config.write_text(text + "\n")
    return qdz.load_robot(config)


def hand_made_gait(robot) -> Gait:
    """A gait that is no NLP solution: the standing pose, diagonal legs FL and RR swinging (knee and
    hip pitch Bezier bumps), an initial base velocity and turn rates that exercise every
    coordinate of the base."""
    q0 = standing_pose(robot, leg_reach(robot))
    coeffs = np.repeat(q0[6:, None], 6, axis=1)
    for leg in (0, 3):
        coeffs[3 * leg + 1, 2:4] -= 0.35
        coeffs[3 * leg + 2, 2:4] += 0.7
    q = np.repeat(q0[None], K, axis=0)
    dq = np.zeros((K, 18))
    q[0, 3:6] = (0.2, 0.02, -0.03)
    dq[0, :6] = (0.1, -0.05, 0.0, 0.3, -0.2, 0.4)
    u = np.zeros((K, 12))
    u[:, 4] = 30.0  # RL hip pitch: validate's torque checks
    return Gait(
        t=np.linspace(0.0, T, K),
        q=q,
        dq=dq,
        ddq=np.zeros((K, 18)),
        u=u,
        grf=np.zeros((K, 4, 3)),
        stance=np.array([False, True, True, False]),
        dq_post=np.zeros(18),
        impulse=np.zeros((4, 3)),
        bezier=coeffs,
        joint_relabel=np.asarray(robot.joint_relabel),
        metadata={
            "qdz_version": qdz.__version__,
            "joint_names": list(robot.joint_names),
            "actuator_names": list(robot.actuator_names),
            "robot": {
                "name": robot.name,
                "config": str(robot.config.file),
                "asset": str(robot.config.asset),
                "asset_sha256": robot.asset_hash,
            },
            "spec": {"name": "hand-made", "torque_limit": 50.0},
        },
    )


def random_base(rng, n):
    """n random base states (6,) and rates (6,) away from pitch +-pi/2."""
    q = np.column_stack(
        [
            rng.uniform(-1, 1, (n, 3)),
            rng.uniform(-np.pi, np.pi, n),
            rng.uniform(-1.2, 1.2, n),
            rng.uniform(-np.pi, np.pi, n),
        ]
    )
    return q, rng.uniform(-2, 2, (n, 6))


def test_euler_quaternion_and_rates_against_mujocos_base_joints(robot):
    """euler_quat and body_rates against MuJoCo's kinematics of the six base joints (hinges z, y,
    x): the trunk's quaternion (up to sign) and its body-frame angular velocity; and both maps
    back at random states."""
    rng = np.random.default_rng(SEED)
    model = robot.quad.mj_model
    data = mujoco.MjData(model)
    trunk = int(model.jnt_bodyid[model.dof_jntid[robot.quad.qpos_of[3]]])
    vel = np.zeros(6)
    for qb, dqb in zip(*random_base(rng, N_STATES)):
        q, dq = np.zeros(18), np.zeros(18)
        q[:6], dq[:6] = qb, dqb
        data.qpos[:], data.qvel[:] = robot.quad.to_qpos(q), robot.quad.to_qpos(dq)
        mujoco.mj_forward(model, data)
        quat = euler_quat(*qb[3:])
        assert (
            min(np.abs(quat - data.xquat[trunk]).max(), np.abs(quat + data.xquat[trunk]).max())
            < MAP_TOL
        )
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, trunk, vel, 1)
        assert np.abs(body_rates(qb[3:], dqb[3:]) - vel[:3]).max() < MAP_TOL
        assert np.abs(quat_euler(quat) - qb[3:]).max() < MAP_TOL
        assert np.abs(euler_rates(qb[3:], vel[:3]) - dqb[3:]).max() < MAP_TOL
        qpos, qvel = free_state(qb, dqb)
        back, dback = base_state(qpos, qvel)
        assert np.abs(back - qb).max() < MAP_TOL and np.abs(dback - dqb).max() < MAP_TOL


def test_free_joint_scene_state_is_the_six_joint_models(robot, free_robot):
    """The built free-joint scene, given qdz's state q, q': its toes and trunk are where qdz's
    (six-joint) model has them, the trunk moves as there (world-frame linear and angular velocity
    of the trunk origin), and the scene's state read back is q, q'."""
    scene = scene_of(free_robot)
    assert scene.free and "qdz's floor" in scene.source
    rng = np.random.default_rng(SEED + 1)
    quad = robot.quad.mj_model
    d6, df = mujoco.MjData(quad), mujoco.MjData(scene.model)
    v6, vf = np.zeros(6), np.zeros(6)
    trunk6 = int(quad.jnt_bodyid[quad.dof_jntid[robot.quad.qpos_of[0]]])
    for qb, dqb in zip(*random_base(rng, N_STATES)):
        q = np.concatenate([qb, rng.uniform(-0.4, 0.4, 12)])
        dq = np.concatenate([dqb, rng.uniform(-3, 3, 12)])
        d6.qpos[:], d6.qvel[:] = robot.quad.to_qpos(q), robot.quad.to_qpos(dq)
        scene.set_state(df, q, dq)
        mujoco.mj_forward(quad, d6)
        mujoco.mj_forward(scene.model, df)
        toes6 = d6.site_xpos[robot.quad.point_sites]
        toesf = np.array(
            [
                df.xpos[b] + df.xmat[b].reshape(3, 3) @ o
                for b, o in zip(scene.toe_bodies, free_robot.contact_offset)
            ]
        )
        assert np.abs(toes6 - toesf).max() < MAP_TOL
        mujoco.mj_objectVelocity(quad, d6, mujoco.mjtObj.mjOBJ_BODY, trunk6, v6, 0)
        mujoco.mj_objectVelocity(scene.model, df, mujoco.mjtObj.mjOBJ_BODY, scene.trunk, vf, 0)
        assert np.abs(v6 - vf).max() < MAP_TOL
        back, dback = scene.state(df)
        assert np.abs(back - q).max() < MAP_TOL and np.abs(dback - dq).max() < MAP_TOL


def test_built_scene_replaces_the_mjcf_floor_with_qdzs(free_robot):
    """The MJCF's own floor (a plane at z = 0) is gone; qdz's is one toe radius below z = 0 with
    the Vision 60 scene's friction, contact and integration settings (which scene.xml states)."""
    built = scene_of(free_robot).model
    ref = mujoco.MjModel.from_xml_path(str(ROOT / "assets" / "vision60" / "scene.xml"))
    planes = [g for g in range(built.ngeom) if built.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE]
    assert [built.geom(g).name for g in planes] == ["floor"]
    assert built.geom("floor").pos[2] == -free_robot.contact_radius[0] == ref.geom("floor").pos[2]
    for key in ("friction", "condim", "contype", "conaffinity", "size"):
        assert np.all(getattr(built.geom("floor"), key) == getattr(ref.geom("floor"), key)), key
        assert np.all(getattr(ref.geom("floor"), key) == np.asarray(FLOOR[key])), key
    for key in OPTIONS:
        assert getattr(built.opt, key) == getattr(ref.opt, key) == OPTIONS[key], key


def test_free_joint_replay_is_the_six_joint_replay(robot, free_robot):
    """One gait, 0.5 s, in the Vision 60's scene.xml (six base joints) and in the scene qdz builds
    from the free-joint MJCF: the same trajectory, base and joints, to SCENE_TOL_Q and
    SCENE_TOL_DQ."""
    gait = hand_made_gait(robot)
    six = replay(gait, robot, SECONDS)
    free = replay(gait, free_robot, SECONDS)
    assert six.scene.endswith("scene.xml") and "qdz's floor" in free.scene
    assert not six.fell and not free.fell
    for key, tol in (
        ("base", SCENE_TOL_Q),
        ("theta", SCENE_TOL_Q),
        ("dbase", SCENE_TOL_DQ),
        ("dtheta", SCENE_TOL_DQ),
    ):
        assert six.series[key].shape == free.series[key].shape
        diff = np.abs(six.series[key] - free.series[key]).max()
        assert diff < tol, (key, diff)
    # the run moved: the base turned and the swing legs followed their references
    assert np.ptp(six.series["base"][:, 3]) > 0.02 and np.ptp(six.series["theta"][:, 2]) > 0.3


def test_replay_gains_from_the_robot_config_and_the_cli(robot, tmp_path, capsys):
    """``replay:`` in the robot config sets the PD gains (the paper's where it is silent);
    ``--kp``/``--kd`` override them; the law uses what it reports."""
    text = VISION60.read_text().replace("../../", f"{ROOT}/")
    config = tmp_path / "robot.yaml"
    config.write_text(text + "replay: {kp: {knee: 250}, kd: {hip_roll: 3}}\n")
    tuned = qdz.load_robot(config)
    assert (tuned.config.replay_kp, tuned.config.replay_kd) == ((230, 230, 250), (3, 5, 5))
    gait = hand_made_gait(robot)
    a = replay(gait, tuned, 0.1)
    b = replay(gait, robot, 0.1, kp=(230, 230, 250), kd=(3, 5, 5))
    c = replay(gait, robot, 0.1)
    assert (a.kp, a.kd, c.kp, c.kd) == ((230, 230, 250), (3, 5, 5), (230, 230, 300), (5, 5, 5))
    assert np.array_equal(a.series["theta"], b.series["theta"])
    assert np.abs(a.series["theta"] - c.series["theta"]).max() > 1e-4
    out = tmp_path / "gait"
    save_gait(out, gait)
    args = ["replay", str(out), "--seconds", "0.1", "--no-plots", "--json"]
    assert main(args + ["--kp", "230,230,250", "--kd", "3,5,5"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["gains"] == {"kp": [230, 230, 250], "kd": [3, 5, 5]}
    assert report["height_band"] == list(b.height_band)


def test_foot_placement_gains_from_the_robot_config(robot, tmp_path):
    """``replay.placement`` sets the hzd controller's foot-placement gains; where absent they
    are K_PLACE; the ``placement`` argument overrides both; the other controllers have none."""
    text = VISION60.read_text().replace("../../", f"{ROOT}/")
    config = tmp_path / "robot.yaml"
    config.write_text(text + "replay: {placement: [-0.2, 0.15]}\n")
    tuned = qdz.load_robot(config)
    assert tuned.config.replay_placement == (-0.2, 0.15) and robot.config.replay_placement is None
    gait = hand_made_gait(robot)
    a = replay(gait, tuned, 0.3, controller="hzd")
    b = replay(gait, robot, 0.3, controller="hzd", placement=(-0.2, 0.15))
    c = replay(gait, robot, 0.3, controller="hzd")
    d = replay(gait, robot, 0.3, controller="hzd", placement=tuple(K_PLACE))
    assert a.placement == (-0.2, 0.15) and c.placement == tuple(K_PLACE)
    assert np.array_equal(a.series["theta"], b.series["theta"])
    assert np.array_equal(c.series["theta"], d.series["theta"])
    # the gains act: the swing legs' references moved (the hand-made gait's trunk sways)
    assert np.abs(a.series["ref"] - c.series["ref"]).max() > 1e-6
    assert replay(gait, tuned, 0.05).placement is None
    with pytest.raises(qdz.InputError, match="placement"):
        replay(gait, robot, 0.05, controller="hzd", placement=(0.1, math.inf))


@pytest.mark.parametrize(
    "flag, value, words",
    [
        ("--kp", "230,230", "three numbers"),
        ("--kp", "a,b,c", "three numbers"),
        ("--kp", "230,0,300", "positive"),
        ("--kd", "5,-1,5", "not negative"),
        ("--kd", "5,nan,5", "finite"),
    ],
)
def test_bad_gain_flags_are_one_line(robot, tmp_path, capsys, flag, value, words):
    out = tmp_path / "gait"
    save_gait(out, hand_made_gait(robot))
    assert main(["replay", str(out), "--seconds", "0.1", "--no-plots", flag, value]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and flag in err and words in err, err


@pytest.mark.parametrize(
    "entry, key, words",
    [
        ("replay: 5", "replay", "mapping"),
        ("replay: {gain: 1}", "replay.gain", "unknown key"),
        ("replay: {kp: [1, 2, 3]}", "replay.kp", "joint types"),
        ("replay: {kp: {elbow: 1}}", "replay.kp.elbow", "unknown key"),
        ("replay: {kp: {knee: 0}}", "replay.kp.knee", "positive"),
        ("replay: {kd: {knee: -1}}", "replay.kd.knee", "not negative"),
        ("replay: {kd: {knee: fast}}", "replay.kd.knee", "a number"),
        ("replay: {placement: 0.3}", "replay.placement", "two finite numbers"),
        ("replay: {placement: [0.3]}", "replay.placement", "two finite numbers"),
        ("replay: {placement: [-0.4, .nan]}", "replay.placement", "two finite numbers"),
        ("replay: {placement: [-0.4, wide]}", "replay.placement", "two finite numbers"),
        ("replay: {placement: [true, 0.3]}", "replay.placement", "two finite numbers"),
    ],
)
def test_bad_replay_gains_in_the_robot_config(tmp_path, entry, key, words):
    config = tmp_path / "robot.yaml"
    config.write_text(VISION60.read_text().replace("../../", f"{ROOT}/") + entry + "\n")
    with pytest.raises(qdz.InputError) as info:
        load_robot_config(config)
    assert info.value.key == key and words in str(info.value) and str(config) in str(info.value)


def test_validate_checks_each_actuators_limit(robot):
    """The spec's bound (50 N m) and each actuator's own (87.5 N m on the Vision 60) are both
    checked and named; an actuator limit below a joint's planned peak fails that check alone."""
    gait = hand_made_gait(robot)
    checks = {c.name: c for c in validate(gait, robot).checks}
    assert checks["torque"].passed and checks["actuator_torque"].passed
    assert "50 N m" in checks["torque"].bound and "knee 87.5" in checks["actuator_torque"].bound
    limits = np.asarray(robot.torque_limit, float).copy()
    limits[4] = 25.0  # RL hip pitch, planned at 30 N m
    weak = dataclasses.replace(robot, torque_limit=limits)
    checks = {c.name: c for c in validate(gait, weak).checks}
    assert checks["torque"].passed and not checks["actuator_torque"].passed
    assert checks["actuator_torque"].value == pytest.approx(5.0, abs=1e-12)
    assert robot.joint_names[4] in checks["actuator_torque"].where
    assert "rl_hip_pitch 25" in checks["actuator_torque"].bound
    name, value, where = actuator_check(np.abs(gait.u), weak)
    assert (name, value) == ("actuator_torque", checks["actuator_torque"].value)


#: A contact force read off efc_force and rotated by the contact frame in plain Python against
#: mj_contactForce and NumPy's 3 x 3 product: the same products summed in another order, so float64
#: round-off of forces of ~100 N, 1e-13 N far above it and far below any threshold (2.6 N).
FORCE_TOL = 1e-9


def test_contacts_forces_and_trunk_test_are_mujocos(robot, free_robot):
    """The replay's per-step contact reading (_Contacts) against MuJoCo's own: each toe's
    world-frame force is the sum of mj_contactForce over its contacts, with elliptic cones (the
    scenes') and pyramidal ones; the trunk test fires when the trunk lies on the floor."""
    from qdz.sim.replay import _Contacts

    gait = hand_made_gait(robot)
    for rob, cone in ((robot, None), (free_robot, mujoco.mjtCone.mjCONE_PYRAMIDAL)):
        scene = scene_of(rob)
        model = scene.model
        if cone is not None:
            model.opt.cone = cone
        data = mujoco.MjData(model)
        scene.set_state(data, gait.q[0], np.zeros(18))
        mujoco.mj_forward(model, data)
        contacts = _Contacts(scene)
        for _ in range(2000):  # up to 1 s unactuated: the robot drops onto its toes
            mujoco.mj_step(model, data)
            want = _mujoco_toe_forces(model, data, scene.toe_bodies)
            if want[:, 2].max() > 10.0:  # a loaded toe, not only empty rows
                break
        assert want[:, 2].max() > 10.0
        contacts.read(data)
        got = contacts.forces()
        assert np.allclose(got, want, rtol=0, atol=FORCE_TOL), (got, want)
        assert not contacts.trunk_on_floor()
        z = scene.floor_height + 0.02  # the trunk laid on the floor
        q = np.array(gait.q[0], float)
        q[2] = z
        scene.set_state(data, q, np.zeros(18))
        mujoco.mj_forward(model, data)
        contacts.read(data)
        assert contacts.trunk_on_floor()


def _mujoco_toe_forces(model, data, toe_bodies) -> np.ndarray:
    """(4, 3) world-frame force on each toe body: mj_contactForce over its contacts."""
    want = np.zeros((4, 3))
    f6 = np.zeros(6)
    for c in range(data.ncon):
        con = data.contact[c]
        b1, b2 = model.geom_bodyid[con.geom1], model.geom_bodyid[con.geom2]
        for leg, body in enumerate(toe_bodies):
            if body in (b1, b2):
                mujoco.mj_contactForce(model, data, c, f6)
                fw = con.frame.reshape(3, 3).T @ f6[:3]  # geom1 on geom2
                want[leg] += fw if body == b2 else -fw
    return want


def test_scene_is_compiled_once_and_copied(robot):
    """scene_of hands out a model of its own every call (a replay's perturbation changes it), the
    same as a freshly compiled one."""
    import qdz.sim.scene as sc

    a, b = scene_of(robot), scene_of(robot)
    assert a.model is not b.model and robot in sc._SCENES
    a.model.geom_friction[:, 0] = 0.1
    assert b.model.geom_friction[0, 0] != 0.1
    fresh = sc._compile_scene(robot, None).model
    for field in ("body_mass", "geom_friction", "geom_pos", "jnt_qposadr", "actuator_gear"):
        assert np.array_equal(getattr(b.model, field), getattr(fresh, field)), field
