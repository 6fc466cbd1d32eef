"""qd12, the second robot (assets/qd12/qd12.xml): a 12 kg quadruped of the Unitree Go1 class.

Fast checks, MuJoCo C only (no JAX compile): the asset loads through its robot config, its mass and
leg geometry are the numbers its header documents, it is written the way MuJoCo Menagerie writes
its models (free joint, foot spheres, its own floor, a `home` keyframe, actuators in Unitree's
order), it stands on its floor under gravity, and every gait spec in configs/qd12/ parses.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from conftest import ROOT

import qdz
from qdz.gait.spec import load_spec

CONFIG = ROOT / "configs" / "robots" / "qd12.yaml"
ASSET = ROOT / "assets" / "qd12" / "qd12.xml"
SPECS = sorted((ROOT / "configs" / "qd12").glob("*.yaml"))
#: The header's numbers (unitree_ros go1_description/urdf/go1.urdf; Unitree's Go1 specification).
TRUNK_MASS = 5.204
LEG_MASS = 0.591 + 0.92 + 0.131 + 0.06  # hip, thigh, calf, foot
HIP = (0.1881, 0.04675)  # abduction joints at (+-x, +-y) in the trunk frame, m
THIGH_OFFSET = 0.08  # hip-pitch joint this far out (y) from the abduction joint, m
THIGH = CALF = 0.213  # hip pitch to knee, knee to foot centre, m
FOOT_RADIUS = 0.02
TORQUE = {"hip": 23.7, "thigh": 23.7, "calf": 35.55}  # N m
#: Unitree's actuator order: legs FR, FL, RR, RL; each hip (abduction), thigh, calf.
UNITREE_ORDER = [f"{leg}_{j}" for leg in ("FR", "FL", "RR", "RL") for j in ("hip", "thigh", "calf")]


@pytest.fixture(scope="module")
def robot():
    return qdz.load_robot(CONFIG)


@pytest.fixture(scope="module")
def raw():
    """The MJCF as MuJoCo compiles it (free joint, floor, collision geoms)."""
    return mujoco.MjModel.from_xml_path(str(ASSET))


def test_mass(robot, raw):
    total = TRUNK_MASS + 4 * LEG_MASS
    assert total == pytest.approx(12.012, abs=1e-9)
    assert robot.mass == pytest.approx(total, abs=1e-9)
    assert raw.body_subtreemass[0] == pytest.approx(total, abs=1e-9)
    assert raw.body("trunk").mass[0] == pytest.approx(TRUNK_MASS, abs=1e-12)


def test_menagerie_style(robot, raw):
    trunk = raw.body("trunk").id
    free = [j for j in range(raw.njnt) if raw.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    assert free and raw.jnt_bodyid[free[0]] == trunk
    assert robot.freejoint
    assert [raw.actuator(a).name for a in range(raw.nu)] == UNITREE_ORDER
    assert raw.key("home").qpos.shape == (raw.nq,)
    floor = raw.geom("floor")
    assert raw.geom_type[floor.id] == mujoco.mjtGeom.mjGEOM_PLANE and raw.geom_bodyid[floor.id] == 0
    for leg in ("FL", "FR", "RL", "RR"):
        g = raw.geom(leg)
        assert raw.geom_type[g.id] == mujoco.mjtGeom.mjGEOM_SPHERE
        assert raw.geom_size[g.id, 0] == FOOT_RADIUS
        assert np.allclose(raw.site(f"{leg}_foot").pos, raw.geom_pos[g.id])  # site at the centre
        # default classes give every leg joint damping and armature
        for j in ("hip", "thigh", "calf"):
            dof = raw.jnt_dofadr[raw.joint(f"{leg}_{j}_joint").id]
            assert raw.dof_damping[dof] > 0 and raw.dof_armature[dof] > 0
    assert np.allclose(robot.contact_radius, FOOT_RADIUS)


def test_leg_geometry(robot, raw):
    data = mujoco.MjData(raw)
    mujoco.mj_resetData(raw, data)
    data.qpos[:3] = 0  # trunk frame at the origin, level, every joint angle 0
    mujoco.mj_kinematics(raw, data)
    for leg in ("FL", "FR", "RL", "RR"):
        sx = 1 if leg[0] == "F" else -1
        sy = 1 if leg[1] == "L" else -1
        hip = data.xanchor[raw.joint(f"{leg}_hip_joint").id]
        pitch = data.xanchor[raw.joint(f"{leg}_thigh_joint").id]
        knee = data.xanchor[raw.joint(f"{leg}_calf_joint").id]
        foot = data.site_xpos[raw.site(f"{leg}_foot").id]
        assert np.allclose(hip, [sx * HIP[0], sy * HIP[1], 0], atol=1e-12)
        assert np.allclose(pitch - hip, [0, sy * THIGH_OFFSET, 0], atol=1e-12)
        assert np.allclose(knee - pitch, [0, 0, -THIGH], atol=1e-12)
        assert np.allclose(foot - knee, [0, 0, -CALF], atol=1e-12)
    for k, kind in enumerate(("hip", "thigh", "calf")):
        assert robot.torque_limit[k::3] == pytest.approx([TORQUE[kind]] * 4)
    # knees bend the same way on all four legs (calf angle negative), mirror map as the Vision 60's
    assert np.all(robot.joint_range[2::3, 1] < 0)
    assert robot.mirror.tolist() == [-1.0, 1.0, 1.0]
    assert robot.velocity_limit[:3].tolist() == [30.1, 30.1, 20.1]


def test_home_keyframe_stands():
    """From `home`, a PD hold of the keyframe's joint angles keeps the trunk up and level on the
    MJCF's own floor for 2 s, touching the floor with the four feet only."""
    m = mujoco.MjModel.from_xml_path(str(ASSET))
    m.opt.timestep = 0.0005
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    joints = m.actuator_trnid[:, 0]
    qa, va = m.jnt_qposadr[joints], m.jnt_dofadr[joints]
    ref, lim = d.qpos[qa].copy(), m.actuator_ctrlrange[:, 1]
    for _ in range(4000):
        d.ctrl[:] = np.clip(-60.0 * (d.qpos[qa] - ref) - 2.0 * d.qvel[va], -lim, lim)
        mujoco.mj_step(m, d)
    assert 0.25 < d.qpos[2] < 0.29
    assert np.allclose(d.qpos[3:7], [1, 0, 0, 0], atol=0.01)
    feet = {m.geom(leg).id for leg in ("FL", "FR", "RL", "RR")}
    floor = m.geom("floor").id
    touching = {(c.geom1, c.geom2) for c in d.contact[: d.ncon]}
    assert touching == {(floor, f) for f in feet}


@pytest.mark.parametrize("path", SPECS, ids=[p.stem for p in SPECS])
def test_specs_parse(path):
    spec = load_spec(path)
    assert spec.robot == CONFIG.resolve()
    assert spec.formulation == "decomposed"


def test_specs_cover_the_gaits():
    """Stepping in place, trots at 0.3 and 0.6 m/s, and an amble that is not a trot's copy."""
    specs = {p.stem: load_spec(p) for p in SPECS}
    assert set(specs) == {"step", "trot_03", "trot_06", "amble"}
    assert [specs[n].speed for n in ("step", "trot_03", "trot_06")] == [0.0, 0.3, 0.6]
    amble, trot = specs["amble"], specs["trot_03"]
    assert amble.speed > 0
    assert (amble.clearance_min, amble.period_min) != (trot.clearance_min, trot.period_min)
