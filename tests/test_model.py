"""Robot configs and MJCF loading: any 12-joint quadruped loads from its config alone."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import jax
import numpy as np
import pytest
from conftest import ROOT, VISION60

import qdz
from qdz.robot import dynamics as dyn
from qdz.robot.reference import MJX_VS_C_RTOL, c_terms, rel_err

ASSET = ROOT / "assets" / "vision60" / "vision60.xml"


def test_vision60_asset(robot):
    m = robot.quad.mj_model
    assert (m.nq, m.nv, m.nu) == (18, 18, 12)
    np.testing.assert_allclose(robot.mass, 26.3, rtol=1e-12)
    assert robot.joint_names == tuple(robot.quad.mj_model.joint(i).name for i in range(6, 18)), (
        "the Vision 60 asset declares its joints in the paper's order, so qpos is q"
    )
    assert robot.actuator_names == tuple(m.actuator(i).name for i in range(12)), (
        "actuators in paper order"
    )
    np.testing.assert_array_equal(robot.quad.qpos_of, np.arange(18))
    np.testing.assert_allclose(robot.torque_limit, 87.5)
    np.testing.assert_allclose(robot.joint_range[0::3], [[-0.43, 0.43]] * 4)
    np.testing.assert_allclose(robot.joint_range[2::3], [[0.0, np.pi]] * 4)
    np.testing.assert_array_equal(
        robot.velocity_limit, np.tile([8.6, 30.0, 30.0], 4)
    )  # the config's, per leg
    for leg, (end, side) in enumerate(
        [("front", "left"), ("rear", "left"), ("front", "right"), ("rear", "right")]
    ):
        assert (robot.config.legs[leg].end, robot.config.legs[leg].side) == (end, side)


def test_scene_loads_with_floor_below_toe_sites():
    import mujoco

    m = mujoco.MjModel.from_xml_path(str(ROOT / "assets" / "vision60" / "scene.xml"))
    floor = m.geom("floor")
    toe = m.geom("fl_toe")
    assert m.nq == 18
    np.testing.assert_allclose(
        floor.pos[2], -toe.size[0], err_msg="toe site height 0 = sphere touching the floor"
    )


#: The friction force's magnitude and direction on a sliding contact, against Coulomb's law:
#: MuJoCo's solver meets its cone to its tolerance (1e-8), so 1e-3 is loose yet 300 times
#: smaller than what a pyramidal cone gives at 45 degrees (|f_t| = mu f_n / sqrt 2).
COULOMB_RTOL = 1e-3


def test_scene_friction_is_isotropic_coulomb(robot):
    """A point sliding on the replay scene's floor, in its contact settings (cone, impratio,
    timestep), feels |f_t| = mu f_n against its velocity in every direction: the stance toes'
    friction does not depend on which way they skid (docs/decisions.md#elliptic-cones)."""
    import mujoco

    from qdz.sim.replay import scene_model

    scene = scene_model(robot)
    mu = float(scene.geom("floor").friction[0])
    cone = mujoco.mjtCone(scene.opt.cone).name.removeprefix("mjCONE_").lower()
    xml = f"""<mujoco><option timestep="{scene.opt.timestep}" cone="{cone}"
      impratio="{scene.opt.impratio}"/><worldbody>
      <geom type="plane" size="0 0 1" friction="{mu} 0 0"/>
      <body pos="0 0 0.02"><joint type="slide" axis="1 0 0"/><joint type="slide" axis="0 1 0"/>
      <joint type="slide" axis="0 0 1"/>
      <geom type="sphere" size="0.02" mass="2" friction="{mu} 0 0"/></body>
      </worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    f6 = np.zeros(6)
    for angle in (0.0, np.pi / 8, np.pi / 4):
        data = mujoco.MjData(model)
        for _ in range(400):  # settle on the floor
            mujoco.mj_step(model, data)
        slide = np.array([np.cos(angle), np.sin(angle)])
        data.qvel[:2] = slide
        mujoco.mj_step(model, data)
        mujoco.mj_step(model, data)
        assert data.ncon == 1 and np.linalg.norm(data.qvel[:2]) > 0.5, "still sliding"
        mujoco.mj_contactForce(model, data, 0, f6)
        frame = data.contact[0].frame.reshape(3, 3)
        f_world = frame.T @ f6[:3]  # on the sphere (geom 2) by the floor
        f_t = f_world[:2]
        np.testing.assert_allclose(np.linalg.norm(f_t) / f_world[2], mu, rtol=COULOMB_RTOL)
        np.testing.assert_allclose(f_t / np.linalg.norm(f_t), -slide, atol=COULOMB_RTOL)


def test_no_robot_names_hard_coded_in_the_package(robot):
    """No joint, body, site or actuator name of the Vision 60 asset appears in qdz/'s code."""
    m = robot.quad.mj_model
    names = {m.joint(i).name for i in range(m.njnt)} | {m.body(i).name for i in range(1, m.nbody)}
    names |= {m.site(i).name for i in range(m.nsite)} | {m.actuator(i).name for i in range(m.nu)}
    names |= {"vision60"}
    # The Vision 60's trunk is named "body", which is also an MJCF element kind that qdz's
    # messages name ("body X.gravcomp"): element kinds are words of MuJoCo's, not the robot's.
    names -= {"body", "joint", "site", "geom", "actuator"}
    pkg = Path(qdz.__file__).parent
    for path in sorted(pkg.rglob("*.py")):
        code = path.read_text()
        for name in names:
            assert not re.search(rf"['\"]{re.escape(name)}['\"]", code), (
                f"{path.relative_to(pkg)} hard-codes {name!r}"
            )


# --------------------------------------------------------------------------------------------
# A foreign quadruped: free-joint trunk, legs declared in another order, actuators shuffled,
# everything renamed.


def _foreign_asset(tmp_path: Path) -> Path:
    tree = ET.parse(ASSET)
    root = tree.getroot()
    trunk = root.find("worldbody/body")
    for j in trunk.findall("joint"):
        trunk.remove(j)
    trunk.insert(0, ET.Element("freejoint", name="root"))
    trunk.set("pos", "0 0 0.45")
    legs = trunk.findall("body")
    for b in legs:
        trunk.remove(b)
    for b in legs[::-1]:  # RR, FR, RL, FL
        trunk.append(b)
    act = root.find("actuator")
    motors = act.findall("motor")
    for mtr in motors:
        act.remove(mtr)
    order = np.random.default_rng(3).permutation(len(motors))
    for k in order:
        act.append(motors[k])
    text = ET.tostring(root, encoding="unicode")
    text = re.sub(r'(name|joint)="([a-z]{2})_', r'\1="leg_\2_', text)
    text = re.sub(r'name="toe(\d)"', r'name="foot_\1"', text)
    out = tmp_path / "foreign.xml"
    out.write_text(text)
    return out


def _foreign_config(tmp_path: Path, asset: Path) -> Path:
    legs = {
        "front_left": ("fl", 0, "front", "left"),
        "hind_left": ("rl", 1, "rear", "left"),
        "front_right": ("fr", 2, "front", "right"),
        "hind_right": ("rr", 3, "rear", "right"),
    }
    lines = [f"asset: {asset.name}", "legs:"]
    for label, (p, i, end, side) in reversed(list(legs.items())):
        lines.append(
            f"  {label}: {{joints: [leg_{p}_hip_roll, leg_{p}_hip_pitch, leg_{p}_knee], "
            f"toe: foot_{i}, end: {end}, side: {side}}}"
        )
    path = tmp_path / "foreign.yaml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_foreign_quadruped_loads_and_matches(tmp_path, robot):
    """Free joint converted, qpos order differs from q, actuators out of order: same dynamics."""
    foreign = qdz.load_robot(_foreign_config(tmp_path, _foreign_asset(tmp_path)))
    m = foreign.quad.mj_model
    assert m.nq == 18 and m.njnt == 18
    assert not np.array_equal(foreign.quad.qpos_of, np.arange(18)), (
        "the legs are declared in another order"
    )
    assert foreign.actuator_names != tuple(m.actuator(i).name for i in range(12))
    assert (
        foreign.joint_names[0] == "leg_fl_hip_roll"
        and foreign.actuator_names[0] == "leg_fl_hip_roll"
    )
    np.testing.assert_array_equal(foreign.mirror, robot.mirror)
    np.testing.assert_array_equal(foreign.relabel, robot.relabel)
    rng = np.random.default_rng(11)
    q, dq = rng.uniform(-0.5, 0.5, 18), rng.uniform(-1, 1, 18)
    for mech_a, mech_b in (
        (foreign.quad, robot.quad),
        (foreign.front, robot.front),
        (foreign.rear, robot.rear),
    ):
        idx = (
            slice(None)
            if mech_a is foreign.quad
            else getattr(robot, f"{mech_b.name.split()[0]}_coords")
        )
        a, b = c_terms(mech_a, q[idx], dq[idx]), c_terms(mech_b, q[idx], dq[idx])
        for key in a:
            assert rel_err(a[key], b[key]) <= MJX_VS_C_RTOL, f"{mech_a.name} {key} (C engine)"
    D, H = jax.jit(lambda x, v: dyn.inertia_and_bias(foreign.quad, x, v))(q, dq)
    ref = c_terms(robot.quad, q, dq)
    assert rel_err(D, ref["D"]) <= MJX_VS_C_RTOL and rel_err(H, ref["H"]) <= MJX_VS_C_RTOL, (
        "MJX, permuted"
    )
    # u in paper order drives the same joints, whatever the actuator order.
    import mujoco

    d = mujoco.MjData(m)
    u = np.arange(1.0, 13.0)
    d.ctrl[foreign.quad.actuator_of] = u / foreign.quad.gear
    d.qpos[:] = foreign.quad.to_qpos(q)
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(
        foreign.quad.from_qpos(d.qfrc_actuator), foreign.quad.B @ u, atol=1e-12
    )


# --------------------------------------------------------------------------------------------
# Bad input: one InputError naming the file, key and value.


def _write(tmp_path, text, name="robot.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def _vision60_text(**replace) -> str:
    text = VISION60.read_text().replace("../../assets/", str(ROOT / "assets") + "/")
    for old, new in replace.items():
        text = text.replace(old, new)
    return text


@pytest.mark.parametrize(
    "text, key, words",
    [
        ("asset: [unclosed\n", None, "does not parse"),
        (_vision60_text(**{"trunk: body": "trunk: body\ncolour: red"}), "colour", "unknown key"),
        (_vision60_text(**{"toe: toe2,": "toe: toe9,"}), "legs.FR.toe", "no site"),
        (_vision60_text(**{"fl_knee]": "fl_kneee]"}), "legs.FL.joints", "no joint"),
        (_vision60_text(**{"vision60/vision60.xml": "vision60/missing.xml"}), "asset", "not found"),
        (
            _vision60_text(**{"end: rear, side: right": "end: back, side: right"}),
            "legs.RR.end",
            "front",
        ),
        (
            _vision60_text(**{"end: rear, side: right": "end: rear, side: left"}),
            "legs.RR.end",
            "two legs",
        ),
        ("- a\n- b\n", None, "mapping"),
        (_vision60_text(**{"knee: 30.0}": "knee: -30.0}"}), "velocity_limits.knee", "positive"),
        (_vision60_text(**{"knee: 30.0}": "knee: .inf}"}), "velocity_limits.knee", "finite"),
        (_vision60_text(**{"knee: 30.0}": "knee: fast}"}), "velocity_limits.knee", "a number"),
        (_vision60_text(**{"knee: 30.0}": "ankle: 30.0}"}), "velocity_limits.ankle", "unknown key"),
        (_vision60_text(**{"paper: true": "paper: 1"}), "paper", "true or false"),
        (
            _vision60_text(
                **{
                    "velocity_limits: {hip_roll: 8.6, hip_pitch: 30.0, knee: 30.0}": (
                        "velocity_limits: 30"
                    )
                }
            ),
            "velocity_limits",
            "joint types",
        ),
    ],
)
def test_bad_robot_configs(tmp_path, text, key, words):
    path = _write(tmp_path, text)
    with pytest.raises(qdz.InputError) as info:
        qdz.load_robot(path)
    err = info.value
    assert str(path) in str(err) and words in str(err), str(err)
    assert err.key == key, str(err)


def test_velocity_limits_optional(tmp_path):
    """A joint type left out of ``velocity_limits``, or the key itself, has no speed limit."""
    text = _vision60_text(**{"hip_pitch: 30.0, ": ""})
    np.testing.assert_array_equal(
        qdz.load_robot(_write(tmp_path, text)).velocity_limit, np.tile([8.6, np.inf, 30.0], 4)
    )
    lines = [ln for ln in _vision60_text().splitlines() if not ln.startswith("velocity_limits")]
    assert np.all(
        np.isinf(
            qdz.load_robot(_write(tmp_path, "\n".join(lines) + "\n", "free.yaml")).velocity_limit
        )
    )


def test_mjcf_that_is_not_a_quadruped(tmp_path):
    xml = ASSET.read_text()
    extra = (
        '<body name="tail" pos="-0.5 0 0"><joint name="tail_joint" axis="0 1 0"/>'
        '<geom type="sphere" size="0.02" mass="0.1"/></body>\n    </body>\n  </worldbody>'
    )
    tree_end = xml.rindex("    </body>\n  </worldbody>")
    asset = _write(
        tmp_path,
        xml[:tree_end] + extra + xml[tree_end + len("    </body>\n  </worldbody>") :],
        "tail.xml",
    )
    cfg = _write(
        tmp_path, _vision60_text(**{str(ROOT / "assets") + "/vision60/vision60.xml": str(asset)})
    )
    with pytest.raises(qdz.InputError, match=r"tail\.xml.*tail_joint.*not a 12-joint quadruped"):
        qdz.load_robot(cfg)


def test_mjcf_that_does_not_parse(tmp_path):
    asset = _write(tmp_path, "<mujoco><worldbody><body></mujoco>", "broken.xml")
    cfg = _write(
        tmp_path, _vision60_text(**{str(ROOT / "assets") + "/vision60/vision60.xml": str(asset)})
    )
    with pytest.raises(qdz.InputError, match=r"broken\.xml.*MuJoCo cannot parse"):
        qdz.load_robot(cfg)
