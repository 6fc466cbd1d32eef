"""The replay controllers (qdz.sim.controllers) on short replays of a solved paper gait (gait 1,
stepping in place), and on the hand-made gait of test_replay for what needs no plan: the
controller names, the deprecated ``feedforward=True``, the CLI's ``--controller``."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import ROOT
from test_replay import hand_made_gait

from qdz.cli import main
from qdz.errors import InputError
from qdz.gait.files import load_gait, save_gait
from qdz.sim.controllers import (
    CONTROLLERS,
    DEBOUNCE_STEPS,
    STEP_TIMEOUT,
    PhaseTable,
    StatePhase,
)
from qdz.sim.replay import replay

GAIT1 = ROOT / "configs" / "paper" / "gait1.yaml"
#: A short replay: 1 s is five steps of gait 1 (T = 0.2 s), four touchdowns of the hzd
#: controller's phase; the PD law's backward drift (0.12 m/s) is already 0.1 m.
SECONDS = 1.0


@pytest.fixture(scope="module")
def gait1(tmp_path_factory):
    """Gait 1 solved (the JAX compilation cache makes a second solve about a minute)."""
    out = tmp_path_factory.mktemp("controllers") / "gait1"
    assert main(["solve", str(GAIT1), "--out", str(out), "--no-cache"]) in (0, 1)
    return load_gait(out), out


@pytest.fixture(scope="module")
def replays(gait1, robot):
    gait, _ = gait1
    return {c: replay(gait, robot, SECONDS, controller=c) for c in CONTROLLERS}


def test_every_controller_replays_gait1_without_a_fall(replays):
    for name, rep in replays.items():
        assert not rep.fell, (name, rep.reason)
        assert rep.controller == name
    assert replays["pd"].phase == replays["pd-feedforward"].phase == "clock"
    assert not replays["pd"].feedforward and replays["pd-feedforward"].feedforward


def test_hzd_tracks_the_plan_no_worse_than_the_pd_law(replays):
    """The hzd controller's output error y = theta - B(s) (RMS over joints and time) is no larger
    than the PD law's theta - B(t): the feedforward carries the stance torque the PD law must make
    from an error of torque / k_p."""
    rms = {n: float(np.sqrt(np.mean(r.tracking_rms**2))) for n, r in replays.items()}
    assert rms["hzd"] <= rms["pd"], rms


def test_hzd_resets_its_phase_at_each_touchdown(replays, gait1):
    """Gait 1 steps in place (the trunk does not travel): the phase is the time since the last
    touchdown; each of the five steps ends by a detected touchdown, none by the timeout."""
    gait, _ = gait1
    rep = replays["hzd"]
    assert rep.phase == "time"
    planned = SECONDS / gait.period
    assert planned - 1 <= rep.resets <= planned / (1 - 0.2) + 1, rep.resets
    assert rep.timeouts == 0


def test_state_phase_detects_a_debounced_touchdown_and_times_out(gait1, robot):
    """StatePhase alone with made-up contact forces: a swing toe's load for fewer than
    DEBOUNCE_STEPS steps is no touchdown; DEBOUNCE_STEPS steps are; a step without one ends at
    STEP_TIMEOUT."""
    from qdz.sim.scene import scene_of

    gait, _ = gait1
    scene = scene_of(robot)
    dt = scene.model.opt.timestep
    phase = StatePhase(gait, scene, weight=100.0, dt=dt, offsets=robot.contact_offset)
    swing = ~np.asarray(gait.stance)
    loaded, free = np.zeros((4, 3)), np.zeros((4, 3))
    loaded[swing, 2] = 50.0
    t = 0.6 * gait.period
    for i in range(DEBOUNCE_STEPS - 1):
        phase.time(t + i * dt, None, loaded)
    phase.time(t + DEBOUNCE_STEPS * dt, None, free)
    assert phase.resets == 0
    for i in range(DEBOUNCE_STEPS):
        tau, _ = phase.time(t + (DEBOUNCE_STEPS + 1 + i) * dt, None, loaded)
    assert phase.resets == 1 and phase.timeouts == 0
    assert tau == pytest.approx(gait.period)  # step 1 at s = 0
    t_k = phase.t_k
    phase.time(t_k + STEP_TIMEOUT * gait.period * 0.99, None, free)
    assert phase.resets == 1
    phase.time(t_k + STEP_TIMEOUT * gait.period * 1.01, None, free)
    assert phase.resets == 2 and phase.timeouts == 1


def test_feedforward_flag_is_the_pd_feedforward_controller(robot):
    gait = hand_made_gait(robot)
    a = replay(gait, robot, 0.1, feedforward=True)
    b = replay(gait, robot, 0.1, controller="pd-feedforward")
    assert a.controller == "pd-feedforward" and a.speed == b.speed
    assert np.array_equal(a.tracking_rms, b.tracking_rms)
    with pytest.raises(InputError, match="controller"):
        replay(gait, robot, 0.1, controller="lqr")
    with pytest.raises(InputError, match="contradicts"):
        replay(gait, robot, 0.1, controller="hzd", feedforward=True)


def test_replay_cli_controller(robot, tmp_path, capsys):
    """``qdz replay --controller hzd`` is ``replay(controller='hzd')``; an unknown name is one
    line and exit 2; ``--feedforward`` still works, with a deprecation note."""
    gait = hand_made_gait(robot)
    out = tmp_path / "hand"
    save_gait(out, gait)
    args = ["replay", str(out), "--seconds", "0.1", "--json", "--no-plots"]
    assert main(args + ["--controller", "hzd"]) == 0
    report = json.loads(capsys.readouterr().out)
    rep = replay(gait, robot, 0.1, controller="hzd")
    assert report["controller"] == "hzd" and report["speed"] == rep.speed
    assert main(args + ["--controller", "lqr"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--controller" in err[0] and "lqr" in err[0]
    assert main(args + ["--feedforward"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["controller"] == "pd-feedforward"
    assert "deprecated" in captured.err


#: The phase table against Gait.reference: at the grid's phases the same Bezier evaluation on the
#: same times (round-off, 1e-12); between them the linear interpolation's error, |B''| / (8 N^2)
#: with N = 400 grid intervals, below 1e-5 rad for the hand-made gait's bumps (|B''| < 100 rad).
TABLE_EXACT = 1e-12
TABLE_BETWEEN = 1e-5


def test_phase_table_is_the_gaits_reference(robot):
    gait = hand_made_gait(robot)
    table = PhaseTable(gait, 0.0005)
    T = gait.period
    for k in (0, 1):
        for j in (0, 57, 399):
            b, db, u = table.at(k, j / table.n)
            rb, rdb = gait.reference(k * T + j / table.n * T)
            assert np.allclose(b, rb, atol=TABLE_EXACT) and np.allclose(db, rdb, atol=TABLE_EXACT)
            assert np.allclose(u, gait.planned_torque(k * T + j / table.n * T), atol=TABLE_EXACT)
        b, _, _ = table.at(k, 0.3337)
        assert np.allclose(b, gait.reference(k * T + 0.3337 * T)[0], atol=TABLE_BETWEEN)


def test_unrecorded_replay_is_the_recorded_one(replays, gait1, robot):
    """``record=False`` (the robustness study's replays) leaves the simulation as it is: the same
    survival, speed, tracking and phase resets to the bit, only no series and no touchdown
    timing; its bands, from every step, hold the recorded ones' 500 Hz samples but the first
    (the initial state, before any step)."""
    gait, _ = gait1
    for name, rec in replays.items():
        bare = replay(gait, robot, SECONDS, controller=name, record=False)
        assert (bare.survived, bare.speed, bare.resets) == (rec.survived, rec.speed, rec.resets)
        assert np.array_equal(bare.tracking_rms, rec.tracking_rms)
        assert np.array_equal(bare.torque_mean, rec.torque_mean)
        assert bare.series["t"].size == 0 and bare.touchdown.shape == (0, 2)
        base = rec.series["base"][1:]
        for band, col in ((bare.height_band, 2), (bare.pitch_band, 4), (bare.roll_band, 5)):
            assert band[0] <= base[:, col].min() and band[1] >= base[:, col].max(), name


def test_replay_cli_placement(robot, tmp_path, capsys):
    """``qdz replay --placement=KX,KY`` is ``replay(placement=(KX, KY))`` (the ``=`` keeps
    argparse from reading a leading minus as a flag); a malformed value is one line naming the
    flag, exit 2."""
    gait = hand_made_gait(robot)
    out = tmp_path / "hand"
    save_gait(out, gait)
    args = ["replay", str(out), "--seconds", "0.1", "--json", "--no-plots", "--controller", "hzd"]
    assert main(args + ["--placement=-0.2,0.1"]) == 0
    report = json.loads(capsys.readouterr().out)
    rep = replay(gait, robot, 0.1, controller="hzd", placement=(-0.2, 0.1))
    assert report["placement"] == [-0.2, 0.1] and report["speed"] == rep.speed
    for bad in ("0.1", "0.1,inf", "a,b"):
        assert main(args + [f"--placement={bad}"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--placement" in err[0] and bad in err[0], err
