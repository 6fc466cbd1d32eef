"""Gait specs: the paper's Table I configs, and strict validation of bad ones."""

from __future__ import annotations

import pytest
from conftest import ROOT

import qdz
from qdz.gait.spec import load_spec

PAPER = ROOT / "configs" / "paper"
#: Table I of the paper: gait-cycle frequency (Hz), swing clearance (m), speed (m/s).
TABLE_I = {
    "gait1": (2.5, 0.11, 0.0),
    "gait2": (2.3, 0.12, 0.0),
    "gait3": (2.2, 0.15, 0.0),
    "gait4": (2.6, 0.13, 0.0),
    "amble": (2.83, 0.13, 0.35),
}


@pytest.mark.parametrize("name", sorted(TABLE_I))
def test_paper_specs_hold_table_one(name):
    spec = load_spec(PAPER / f"{name}.yaml")
    f, c, v = TABLE_I[name]
    assert spec.frequency == pytest.approx((f, f), rel=1e-15)
    # A cycle is two steps (qdz.gait.spec): the step duration is T = 1 / (2 f).
    assert (spec.period_min, spec.period_max) == pytest.approx(
        (1 / (2 * f), 1 / (2 * f)), rel=1e-15
    )
    assert (spec.clearance_min, spec.clearance_max, spec.speed) == (c, c, v)
    assert (spec.nodes, spec.torque_limit, spec.friction, spec.bezier_degree, spec.formulation) == (
        11,
        50.0,
        0.6,
        5,
        "decomposed",
    )
    assert spec.robot == (ROOT / "configs" / "robots" / "vision60.yaml").resolve()
    # not in Table I: the amble's lateral foot placement (qdz.gait.spec, "stance_width"); the
    # stepping gaits leave it to the robot
    assert spec.stance_width == (0.14 if name == "amble" else None)


BASE = "robot: {robot}\nfrequency: 2.5\nclearance: 0.1\n"


def _spec(tmp_path, extra="", base=BASE):
    path = tmp_path / "spec.yaml"
    path.write_text(base.format(robot=ROOT / "configs" / "robots" / "vision60.yaml") + extra)
    return path


def test_defaults_and_ranges(tmp_path):
    spec = load_spec(_spec(tmp_path))
    plain = spec.options()  # the gait defaults, no solver: section
    assert (spec.nodes, spec.speed, spec.torque_limit, spec.friction, spec.bezier_degree) == (
        11,
        0.0,
        50.0,
        0.6,
        5,
    )
    assert spec.stance_width is None  # the robot's: test_default_stance_width_is_the_robots
    for text, want in (("stance_width: 0.12\n", 0.12), ("stance_width: 0\n", 0.0)):
        explicit = load_spec(_spec(tmp_path, text))
        assert explicit.stance_width == want and float(explicit.params().stance_width) == want
    spec = load_spec(
        _spec(
            tmp_path,
            "nodes: 21\nspeed: 0.2\nsolver: {max_iter: 50, tol_violation: 1.0e-9}\n",
            base="robot: {robot}\nperiod: {{min: 0.3, max: 0.5}}\n"
            "clearance: {{min: 0.05, max: 0.2}}\n",
        )
    )
    assert (spec.period_min, spec.period_max, spec.clearance_min, spec.clearance_max) == (
        0.3,
        0.5,
        0.05,
        0.2,
    )
    # The file's solver keys override those two fields; every other field keeps the gait default.
    assert spec.options() == plain.replace(max_iter=50, tol_violation=1e-9)
    assert plain.max_iter != 50 and plain.tol_violation != 1e-9  # so the overrides are seen
    assert not spec.options().geodesic
    assert load_spec(_spec(tmp_path, "solver: {geodesic: true}\n")).options().geodesic
    assert load_spec(_spec(tmp_path, "solver: {retry: next-step}\n")).options().retry == "next-step"
    assert (
        spec.standing_height is None
        and load_spec(_spec(tmp_path, "standing_height: 0.6\n")).standing_height == 0.6
    )
    p = spec.params()
    assert float(p.period_max) == 0.5 and float(p.speed) == 0.2
    # base_height: absent = no bound; a number fixes it; a mapping may leave either end open
    assert (spec.base_height_min, spec.base_height_max) == (None, None)
    assert (float(p.base_height_min), float(p.base_height_max)) == (-float("inf"), float("inf"))
    for text, want in (
        ("base_height: 0.3\n", (0.3, 0.3)),
        ("base_height: {max: 0.25}\n", (None, 0.25)),
        ("base_height: {min: 0.2, max: 0.25}\n", (0.2, 0.25)),
    ):
        s = load_spec(_spec(tmp_path, text))
        assert (s.base_height_min, s.base_height_max) == want, text
        assert float(s.params().base_height_max) == want[1]


#: The Vision 60's hip-roll anchors stand 0.1575 m either side of the trunk's centreline (its
#: MJCF's hip bodies, ``pos="+-0.325 +-0.1575 0"``), and its legs have no lateral offset below them.
VISION60_HIP_Y = 0.1575


def test_default_stance_width_is_the_robots(tmp_path, robot):
    """A spec without ``stance_width`` gets STANCE_WIDTH_FRACTION of the toes' lateral distance
    at hip roll 0, which on the Vision 60 is its hip-roll anchors' |y|, in every pose of the hip
    pitches and knees; the resolved number is what gait.json records (``to_dict``)."""
    import mujoco
    import numpy as np

    from qdz.gait.spec import STANCE_WIDTH_FRACTION, default_stance_width, toe_width

    model, data = robot.quad.mj_model, mujoco.MjData(robot.quad.mj_model)
    mujoco.mj_kinematics(model, data)
    anchors = [data.xanchor[model.joint(robot.joint_names[3 * leg]).id] for leg in range(4)]
    assert np.abs(np.array(anchors)[:, 1]) == pytest.approx([VISION60_HIP_Y] * 4, abs=1e-12)
    assert toe_width(robot) == pytest.approx(VISION60_HIP_Y, abs=1e-12)
    # hip pitch and knee turn about lateral axes: a bent pose leaves the toes' |y| unchanged
    q = np.zeros(18)
    q[[7, 8, 10, 11, 13, 14, 16, 17]] = [-0.7, 1.4, 0.3, 0.9, -0.2, 2.0, 0.5, 0.4]
    data.qpos[:] = robot.quad.to_qpos(q)
    mujoco.mj_kinematics(model, data)
    toes_y = np.abs(data.site_xpos[robot.quad.point_sites, 1])
    assert toes_y == pytest.approx([VISION60_HIP_Y] * 4, abs=1e-12)
    want = STANCE_WIDTH_FRACTION * VISION60_HIP_Y
    assert default_stance_width(robot) == pytest.approx(want, abs=1e-12)
    spec = load_spec(_spec(tmp_path))
    assert float(spec.params().stance_width) == pytest.approx(want, abs=1e-12)
    assert float(spec.params(robot).stance_width) == pytest.approx(want, abs=1e-12)
    assert spec.to_dict()["stance_width"] == pytest.approx(want, abs=1e-12)
    assert spec.replace(stance_width=0.05).to_dict()["stance_width"] == 0.05


@pytest.mark.parametrize(
    "extra, base, key, words",
    [
        ("colour: red\n", BASE, "colour", "unknown key"),
        ("nodes: 10\n", BASE, "nodes", "odd"),
        ("nodes: 11.0\n", BASE, "nodes", "integer"),
        ("friction: 0\n", BASE, "friction", "positive"),
        ("friction: -0.5\n", BASE, "friction", "positive"),
        ("torque_limit: '50'\n", BASE, "torque_limit", "number"),
        ("formulation: hybrid\n", BASE, "formulation", "one of"),
        ("bezier_degree: 2\n", BASE, "bezier_degree", "at least 3"),
        ("standing_height: 1.2\n", BASE, "standing_height", "below 1"),
        ("standing_height: 0\n", BASE, "standing_height", "positive"),
        ("solver: {max_iters: 5}\n", BASE, "solver.max_iters", "unknown key"),
        ("solver: {max_iter: 0}\n", BASE, "solver.max_iter", "at least 1"),
        ("solver: {geodesic: 1}\n", BASE, "solver.geodesic", "true or false"),
        ("solver: {retry: later}\n", BASE, "solver.retry", "must be one of in-step, next-step"),
        (
            "solver: {curvature: 1.0}\n",
            BASE,
            "solver.curvature",
            "must be one of gauss-newton, exact",
        ),
        ("speed: .nan\n", BASE, "speed", "finite"),
        ("stance_width: -0.1\n", BASE, "stance_width", "negative"),
        ("stance_width: .inf\n", BASE, "stance_width", "finite"),
        ("base_height: -0.2\n", BASE, "base_height", "positive"),
        ("base_height: {max: 0}\n", BASE, "base_height.max", "positive"),
        ("base_height: {min: 0.3, max: 0.2}\n", BASE, "base_height.min", "greater"),
        ("base_height: {top: 0.2}\n", BASE, "base_height.top", "unknown key"),
        ("base_height: {}\n", BASE, "base_height", "give min, max"),
        ("base_height: {min: null}\n", BASE, "base_height", "give min, max"),
        ("base_height: high\n", BASE, "base_height", "number"),
        ("", "robot: {robot}\nclearance: -0.1\nfrequency: 2\n", "clearance", "negative"),
        (
            "",
            "robot: {robot}\nclearance: {{min: 0.2, max: 0.1}}\nfrequency: 2\n",
            "clearance.min",
            "greater",
        ),
        (
            "",
            "robot: {robot}\nclearance: 0.1\nperiod: {{min: 0.5, max: 0.3}}\n",
            "period.min",
            "greater",
        ),
        ("", "robot: {robot}\nclearance: 0.1\nperiod: {{min: 0.3}}\n", "period.max", "missing"),
        (
            "",
            "robot: {robot}\nclearance: 0.1\nfrequency: 2\nperiod: 0.5\n",
            "frequency",
            "exactly one",
        ),
        ("", "robot: {robot}\nclearance: 0.1\n", "frequency", "exactly one"),
        ("", "robot: {robot}\nfrequency: 2\n", "clearance", "missing"),
        ("", "robot: {robot}.missing\nfrequency: 2\nclearance: 0.1\n", "robot", "not found"),
        ("", "frequency: 2\nclearance: 0.1\n", "robot", "missing"),
    ],
)
def test_bad_specs_are_refused_naming_file_key_value(tmp_path, extra, base, key, words):
    path = _spec(tmp_path, extra, base)
    with pytest.raises(qdz.InputError) as info:
        load_spec(path)
    err = info.value
    assert str(path) in str(err) and words in str(err), str(err)
    assert err.key == key, str(err)
