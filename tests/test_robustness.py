"""The perturbation generators (qdz.sim.perturb: seeded, reproducible, of the size asked) and the
robustness study's machinery and output files (qdz.workflows.robustness, ``qdz robustness``), on
the hand-made gait of test_replay (no solve)."""

from __future__ import annotations

import json
import math

import mujoco
import numpy as np
import pytest
from test_replay import hand_made_gait

from qdz.cli import main
from qdz.errors import InputError
from qdz.gait.files import save_gait
from qdz.sim.perturb import KINDS, NOISE_RATE_SCALE, PUSH_DURATION, STEP_WIDTH, make
from qdz.sim.replay import replay
from qdz.sim.scene import scene_of
from qdz.workflows.robustness import jobs, load_study

#: Levels of each kind away from nominal, for the generator tests.
LEVELS = {
    "push": 5.0,
    "payload": 4.0,
    "strength": 0.7,
    "friction": 0.3,
    "rough": 0.01,
    "step": 0.05,
    "slope": 10.0,
    "noise": 0.01,
    "delay": 5.0,
}
#: Arithmetic on O(1) numbers (a rotation, a mass-weighted mean): float64 round-off, 1e-12.
EXACT = 1e-12
#: A sample RMS of n = 20,000 normal draws is within 4 standard errors, 4 / sqrt(2 n) = 2 %, of
#: the level with probability 1 - 6e-5 (and the seed is fixed: the draw is the same every run).
RMS_REL = 0.02


@pytest.fixture(scope="module")
def gait(robot):
    return hand_made_gait(robot)


def _same(a, b) -> bool:
    return json.dumps(a.to_dict()) == json.dumps(b.to_dict()) and (
        a.terrain is None or np.array_equal(a.terrain.heights, b.terrain.heights)
    )


@pytest.mark.parametrize("kind", KINDS)
def test_generators_are_seeded_and_reproducible(kind, gait, robot):
    """The same seed draws the same perturbation; the random kinds draw another with another
    seed; the nominal level is no perturbation."""
    a, b = (make(kind, LEVELS[kind], 7, gait, robot) for _ in range(2))
    assert _same(a, b)
    if kind in ("push", "payload", "rough", "step", "slope"):
        assert not _same(a, make(kind, LEVELS[kind], 8, gait, robot))
    nominal = make(kind, 1.0 if kind == "strength" else 0.0, 7, gait, robot)
    assert nominal.push is None and nominal.terrain is None and nominal.strength == 1.0
    assert nominal.gravity is None and nominal.noise == 0.0 and nominal.delay == 0


def test_push_impulse_and_window(gait, robot):
    p = make("push", 5.0, 3, gait, robot, {"direction": 90.0, "start": 0.5})
    t0, force = p.push
    assert np.linalg.norm(force) * PUSH_DURATION == pytest.approx(5.0, rel=EXACT)
    assert abs(force[0]) < EXACT * 100 and force[1] > 0 and force[2] == 0
    assert 0.5 <= t0 <= 0.5 + 2 * gait.period
    scene = scene_of(robot)
    data = mujoco.MjData(scene.model)
    p.step(scene.model, data, scene, t0)
    assert np.array_equal(data.xfrc_applied[scene.trunk, :3], force)
    p.step(scene.model, data, scene, t0 + PUSH_DURATION)
    assert not data.xfrc_applied.any()


def test_payload_mass_and_centre_of_mass(gait, robot):
    p = make("payload", 4.0, 3, gait, robot, {"com_box": [0.1, 0.05, 0.05]})
    scene = scene_of(robot)
    model = scene.model
    m0, c0 = float(model.body_mass[scene.trunk]), model.body_ipos[scene.trunk].copy()
    p.apply_model(model, scene)
    mass, offset = p.payload
    assert np.all(np.abs(offset) <= [0.1, 0.05, 0.05])
    assert model.body_mass[scene.trunk] == pytest.approx(m0 + 4.0, rel=EXACT)
    want = c0 + 4.0 * offset / (m0 + 4.0)
    assert np.allclose(model.body_ipos[scene.trunk], want, atol=EXACT)


def test_terrain_rough_rms_and_step_band(gait, robot):
    rough = make("rough", 0.01, 3, gait, robot)
    h = rough.terrain.heights
    assert h.size > 20_000
    assert math.sqrt(np.mean(h**2)) == pytest.approx(0.01, rel=RMS_REL)
    assert 0 < rough.lift <= h.max()
    step = make("step", 0.05, 3, gait, robot)
    row = step.terrain.heights[0]
    assert set(np.unique(row)) == {0.0, 0.05} and step.lift == 0.0
    cell = 2 * step.terrain.half[0] / (row.size - 1)
    assert abs(np.count_nonzero(row) * cell - STEP_WIDTH) <= cell
    rep = replay(gait, robot, 0.05, perturbation=step)  # the scene takes the height field
    assert rep.perturbation["kind"] == "step"


def test_slope_tilts_gravity_by_the_level(gait, robot):
    p = make("slope", 10.0, 3, gait, robot)
    g = scene_of(robot).model.opt.gravity
    assert np.linalg.norm(p.gravity) == pytest.approx(np.linalg.norm(g), rel=EXACT)
    cos = p.gravity @ g / np.linalg.norm(g) ** 2
    assert math.degrees(math.acos(cos)) == pytest.approx(10.0, rel=1e-9)


def test_sensor_noise_and_delay(gait, robot):
    p = make("noise", 0.01, 3, gait, robot)
    theta, dtheta = np.zeros(12), np.zeros(12)
    seen = np.array([np.concatenate(p.sense(theta, dtheta)) for _ in range(2000)])
    assert math.sqrt(np.mean(seen[:, :12] ** 2)) == pytest.approx(0.01, rel=4 * RMS_REL)
    assert math.sqrt(np.mean(seen[:, 12:] ** 2)) == pytest.approx(
        0.01 * NOISE_RATE_SCALE, rel=4 * RMS_REL
    )
    d = make("delay", 5.0, 3, gait, robot)
    assert d.delay == 10  # 5 ms of 0.5 ms steps
    out = [d.sense(np.full(12, float(i)), np.zeros(12))[0][0] for i in range(15)]
    assert out[:11] == [0.0] * 11 and out[14] == 4.0


def _config(tmp_path, text: str):
    path = tmp_path / "study.yaml"
    path.write_text(text)
    return path


STUDY = """seconds: 0.1
seeds: 2
controllers: [pd, hzd]
perturbations:
  push: {levels: [1.0, 100.0], direction: random, start: 0.0}
  friction: {levels: [0.3]}
"""


def test_study_config_errors_name_the_key(tmp_path):
    bad = _config(tmp_path, STUDY.replace("friction", "gravity"))
    with pytest.raises(InputError, match="perturbations.gravity"):
        load_study(bad)
    bad = _config(tmp_path, STUDY.replace("[0.3]", "[.nan]"))
    with pytest.raises(InputError, match=r"perturbations.friction.levels\[0\]"):
        load_study(bad)
    bad = _config(tmp_path, STUDY.replace("[pd, hzd]", "[pd, mpc]"))
    with pytest.raises(InputError, match=r"controllers\[1\]"):
        load_study(bad)
    study = load_study(_config(tmp_path, STUDY))
    todo = jobs(["a", "b"], study)
    assert len(todo) == 2 * 2 * (1 + 3 * 2)


def test_default_config_loads():
    from conftest import ROOT

    study = load_study(ROOT / "configs" / "experiments" / "robustness.yaml")
    assert study["seeds"] == 20 and set(study["controllers"]) == {"pd", "pd-feedforward", "hzd"}
    assert set(study["perturbations"]) == set(KINDS)


#: The tiny study's rollouts: pushes start in [0, 2 T] = [0, 0.4] s, so 0.4 s are left after the
#: latest for the pushed robot to fall.
STUDY_SECONDS = 0.8


def test_study_writes_its_files_and_refuses_an_existing_directory(gait, robot, tmp_path, capsys):
    """A tiny study through the CLI (two workers): rollouts.json holds every rollout, the
    survival table one row per gait x controller x kind x level, plots and report.md exist; a
    100 N s push (2,000 N for 50 ms, 4 m/s on the ~26 kg robot) is never survived; a second run
    into the same directory is refused (exit 2) unless --force, and reruns the same rollouts."""
    gdir = tmp_path / "hand"
    save_gait(gdir, gait)
    config = _config(tmp_path, STUDY.replace("seconds: 0.1", f"seconds: {STUDY_SECONDS}"))
    out = tmp_path / "study"
    args = [
        "robustness",
        str(gdir),
        "--config",
        str(config),
        "--out",
        str(out),
        "--workers",
        "2",
        "--no-progress",
    ]
    assert main(args) == 0
    rollouts = json.loads((out / "rollouts.json").read_text())["results"]
    assert len(rollouts) == 2 * (1 + 3 * 2)
    table = json.loads((out / "survival.json").read_text())["table"]
    assert len(table) == 2 * 4
    big = [r for r in table if r["kind"] == "push" and r["level"] == 100.0]
    assert all(r["rate"] == 0.0 for r in big)
    assert (out / "report.md").read_text().startswith("# Robustness study")
    assert (out / "plots" / "survival_push.png").is_file()
    again = [r for r in rollouts if r["kind"] == "push" and r["seed"] == 1]
    assert len({json.dumps(r["perturbation"]) for r in again}) == 2  # two levels
    capsys.readouterr()
    assert main(args) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(args + ["--force"]) == 0
    reran = json.loads((out / "rollouts.json").read_text())["results"]
    key = [(r["kind"], r["level"], r["seed"], r["controller"], r["survived"]) for r in reran]
    assert key == [
        (r["kind"], r["level"], r["seed"], r["controller"], r["survived"]) for r in rollouts
    ]
