"""End to end on the CPU: solve a paper gait, validate it against the full quadruped with MuJoCo C,
replay it under the PD law (22), and solve it again to the identical arrays.

One compiled solve program serves the whole module (the same formulation and node count), so the
compile is paid once; ``--no-cache`` keeps the user's compilation cache out of the tests."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT

import qdz
from qdz.cli import main
from qdz.gait.files import ARRAYS, load_gait
from qdz.sim.replay import TOUCHDOWN_FORCE, replay, scene_model
from qdz.sim.validation import validate
from qdz.workflows.pipeline import solve_spec

GAIT = ROOT / "configs" / "paper" / "gait1.yaml"
#: Replay length of the CI test (the reproduction itself replays 20 s).
SECONDS = 5.0
#: With feed-forward torques added, the replay must follow the plan over the first step to this
#: RMS (rad): the plan is a solution of the quadruped's dynamics, and what is left is MuJoCo's
#: soft contact and the gains' residual tracking error (measured ~2e-3 rad).
FEEDFORWARD_RMS = 1e-2


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    out = tmp_path_factory.mktemp("e2e") / "gait4"
    code = main(["solve", str(GAIT), "--out", str(out), "--no-cache"])
    return code, out


def test_solve_writes_a_gait_and_reports_its_status(solved, capsys):
    """The gait directory is complete and its status is the solver's; the exit status says whether
    it converged (0) or not (1: the qdz solver reaches feasibility on the paper gaits but not
    always its stationarity tolerance within its iteration cap)."""
    code, out = solved
    meta = json.loads((out / "gait.json").read_text())
    assert code == (0 if meta["solver"]["status"] == "SUCCESS" else 1)
    assert meta["solver"]["converged"] == (code == 0)
    assert meta["joint_names"][:3] == ["fl_hip_roll", "fl_hip_pitch", "fl_knee"]
    assert (
        meta["robot"]["asset_sha256"]
        == qdz.load_robot(ROOT / "configs/robots/vision60.yaml").asset_hash
    )
    assert set(meta["timings"]) == {"compile_s", "solve_s", "total_s", "program"}
    assert (
        meta["timings"]["program"] == "compiled"
    )  # --no-cache: no program kept for the next process
    if "QDZ_BLAS_THREADS" not in os.environ:
        assert meta["machine"]["blas_threads"] == 1, (
            "the solves' BLAS thread count is recorded (default 1)"
        )
    gait = load_gait(out)
    # T is a decision variable pinned by its bounds T_min = T_max = 1 / (2 f), met by the solver
    # to its tol_violation (absolute, in s here).
    tol = meta["solver"]["options"]["tol_violation"]
    assert gait.period == pytest.approx(1 / (2 * 2.5), abs=tol), "Table I: 2.5 Hz, T = 1 / (2 f)"
    diag = json.loads((out / "diagnostics.json").read_text())
    assert (
        diag["converged"] == (code == 0)
        and diag["max_violation"] == meta["solver"]["max_violation"]
    )
    assert set(diag["blocks"]) >= {"dynamics", "impact", "friction", "clearance", "bounds"}


def test_existing_output_is_refused(solved, capsys):
    _, out = solved
    before = (out / "gait.npz").read_bytes()
    assert main(["solve", str(GAIT), "--out", str(out), "--no-cache"]) == 2
    assert "already exists" in capsys.readouterr().err
    assert (out / "gait.npz").read_bytes() == before


def test_validate_against_the_full_quadruped(solved, capsys):
    _, out = solved
    assert main(["validate", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    checks = {c["name"]: c for c in report["checks"]}
    assert report["passed"]
    assert checks["dynamics"]["value"] <= 1e-4 and checks["torque"]["value"] <= 50.0 + 1e-6
    assert (
        checks["friction_use"]["value"] <= 1.0 + 1e-6 and checks["stance_height"]["value"] <= 1e-3
    )
    assert set(report["impact_map"]) >= {
        "dq_plus",
        "impulse",
        "dq_plus_error",
        "impulse_error",
        "off_ansatz",
    }


def test_replay_does_not_fall(solved, capsys, tmp_path):
    _, out = solved
    assert (
        main(["replay", str(out), "--seconds", str(SECONDS), "--json", "--plots", str(tmp_path)])
        == 0
    )
    report = json.loads(capsys.readouterr().out)
    assert not report["fell"] and report["survived"] == SECONDS
    lo, hi = report["height_band"]
    assert lo >= 0.75 * report["nominal_height"] and hi <= 1.25 * report["nominal_height"]
    for name in ("joints", "grf", "phase"):
        assert (tmp_path / f"{name}.png").stat().st_size > 10_000
    # Every strike whose half-step window ends inside the run is timed, and none misses the floor:
    # strikes k T for k = 1 .. floor(seconds / T - 1/2), two toes each.
    td = report["touchdown"]
    T = load_gait(out).period
    assert td["strikes"] == 2 * int(np.floor(SECONDS / T - 0.5)) and td["missed"] == 0
    assert -T / 2 <= td["earliest_ms"] / 1e3 <= td["mean_ms"] / 1e3 <= td["latest_ms"] / 1e3 < T / 2


def test_touchdown_timing_matches_the_recorded_contact_forces(solved, robot):
    """The replay's touchdown times, taken at every simulation step, against the contact forces it
    recorded at RECORD_RATE: each strike lies between the last recorded sample below the threshold
    and the first above it.  (A recorded sample at time s holds the contacts of the state at
    s - dt, the state the simulation step that ended at s started from.)"""
    _, out = solved
    gait = load_gait(out)
    rep = replay(gait, robot, 1.0)
    model = scene_model(robot)
    dt = model.opt.timestep
    threshold = (
        TOUCHDOWN_FORCE * float(np.sum(model.body_mass)) * float(np.linalg.norm(model.opt.gravity))
    )
    t, fz = rep.series["t"] - dt, rep.series["grf"][..., 2]
    T = gait.period
    strikers = (np.flatnonzero(~gait.stance), np.flatnonzero(gait.stance))
    assert rep.touchdown.shape == (int(np.floor(1.0 / T - 0.5)), 2) and np.all(
        np.isfinite(rep.touchdown)
    )
    for k in range(1, len(rep.touchdown) + 1):
        window = (t >= (k - 0.5) * T) & (t < (k + 0.5) * T)
        for j, leg in enumerate(strikers[(k - 1) % 2]):
            above = np.flatnonzero(window & (fz[:, leg] > threshold))
            assert above.size, (k, leg)
            first = above[0]
            strike = k * T + rep.touchdown[k - 1, j]
            assert t[first - 1] < strike <= t[first] + 1e-12, (
                k,
                leg,
                t[first - 1],
                strike,
                t[first],
            )
    # The summary counts a strike that found no floor (NaN) as missed, outside the times.
    partial = dataclasses.replace(rep, touchdown=np.array([[-0.010, np.nan], [0.002, -0.004]]))
    assert partial.touchdown_summary() == pytest.approx(
        {"strikes": 4, "missed": 1, "mean_ms": -4.0, "earliest_ms": -10.0, "latest_ms": 2.0},
        rel=1e-12,
    )
    none = dataclasses.replace(rep, touchdown=np.full((1, 2), np.nan)).touchdown_summary()
    assert none == {
        "strikes": 2,
        "missed": 2,
        "mean_ms": None,
        "earliest_ms": None,
        "latest_ms": None,
    }


def test_feedforward_replay_follows_the_plan(solved, robot):
    """The composed gait is a trajectory of the simulated quadruped: with the planned torques fed
    forward, MuJoCo (contacts and all) tracks it over the first step."""
    _, out = solved
    gait = load_gait(out)
    rep = replay(gait, robot, gait.period, feedforward=True)
    err = rep.series["theta"] - rep.series["ref"]
    assert float(np.sqrt(np.mean(err**2))) <= FEEDFORWARD_RMS


def test_replay_cli_feedforward(solved, robot, capsys):
    """``qdz replay --feedforward`` is ``replay(feedforward=True)``, and its report says so."""
    _, out = solved
    assert (
        main(["replay", str(out), "--seconds", "0.2", "--feedforward", "--json", "--no-plots"]) == 0
    )
    report = json.loads(capsys.readouterr().out)
    rep = replay(load_gait(out), robot, 0.2, feedforward=True)
    assert report["feedforward"] is True and report["speed"] == rep.speed
    assert report["tracking_rms"] == rep.tracking_rms.tolist()


def test_replay_contact_timeconst(solved, robot, capsys):
    """``contact_timeconst`` sets every contact's time constant: the scene's own value (0.02 s)
    replays bit for bit as the default; a stiffer contact lets the stance toes sink less, so the
    base rides higher; a constant below two simulation steps is refused (exit status 2 from the
    CLI, nothing written)."""
    _, out = solved
    gait = load_gait(out)
    default = replay(gait, robot, 0.5)
    assert default.contact_timeconst == 0.02
    same = replay(gait, robot, 0.5, contact_timeconst=0.02)
    np.testing.assert_array_equal(same.series["base"], default.series["base"])
    stiff = replay(gait, robot, 0.5, contact_timeconst=0.002)
    assert stiff.contact_timeconst == 0.002
    assert np.mean(stiff.series["base"][:, 2]) > np.mean(default.series["base"][:, 2])
    with pytest.raises(qdz.InputError, match="at least 0.001 s"):
        replay(gait, robot, 0.5, contact_timeconst=0.0009)
    assert (
        main(["replay", str(out), "--seconds", "0.1", "--contact-timeconst", "0", "--no-plots"])
        == 2
    )
    assert "contact_timeconst" in capsys.readouterr().err


def test_same_config_gives_identical_arrays(solved):
    """Reproducible: solving the same config again (the same compiled program, on the CPU) gives
    bit-identical arrays."""
    _, out = solved
    first = load_gait(out)
    again = solve_spec(qdz.load_spec(GAIT)).gait
    for key in ARRAYS:
        np.testing.assert_array_equal(getattr(again, key), getattr(first, key), err_msg=key)


#: The violation report from the solver's own constraint values against the constraints evaluated
#: again at the solution by another program (GaitNLP.blocks): the same function at the same z,
#: compiled apart, so they agree to round-off of the scaled rows, O(1) in size: 1e-10 leaves ~1e5
#: ulps for differently fused arithmetic through the dynamics and nothing for a wrong row.
REPORT_ATOL = 1e-10


def test_violation_report_is_the_solvers_own(solved):
    """The per-block violations of a qdz solve come from the constraint values the solver returns
    (no second program): they are the blocks of eq and ineq at the solution, and their worst is the
    solver's max_violation."""
    from qdz.workflows.pipeline import block_values, nlp_for

    spec = qdz.load_spec(GAIT)
    sol = solve_spec(spec)
    nlp = nlp_for(spec)
    again = nlp.violations(sol.z, spec.params(), block_values(nlp, sol.z, spec.params()))
    assert sol.violations.keys() == again.keys()
    for k in again:
        np.testing.assert_allclose(sol.violations[k], again[k], rtol=0, atol=REPORT_ATOL, err_msg=k)
    worst = max(float(np.max(v)) for v in sol.violations.values())
    assert worst == pytest.approx(sol.max_violation, rel=0, abs=REPORT_ATOL)


def test_failed_solve_exits_1_with_diagnostics(tmp_path, capsys):
    """A spec that cannot be met (1 N m cannot hold the robot up) ends unconverged: exit 1, and the
    gait directory still holds the diagnostics."""
    spec = tmp_path / "weak.yaml"
    spec.write_text(
        GAIT.read_text()
        .replace("torque_limit: 50.0", "torque_limit: 1.0")
        .replace("../robots/vision60.yaml", str(ROOT / "configs/robots/vision60.yaml"))
    )
    out = tmp_path / "weak"
    assert main(["solve", str(spec), "--out", str(out), "--no-cache"]) == 1
    diag = json.loads((out / "diagnostics.json").read_text())
    assert not diag["converged"] and diag["violated_blocks"]
    assert "violated blocks" in capsys.readouterr().out, "the summary names the violated blocks"


def test_decomposed_gait_is_feasible_for_the_full_body_nlp(solved):
    """The decomposition is exact: the decomposed solution, composed (``full_start``), satisfies the
    full-body NLP's constraints.  Each full-body row is one decomposed row or the sum of two (the
    base rows of eq. (1) and of the impact: front plus rear biped), each within tol_violation, so
    the bound is 2 tol_violation."""
    from qdz.workflows.pipeline import full_start, nlp_for

    _, out = solved
    gait = load_gait(out)
    spec = qdz.load_spec(GAIT).replace(formulation="full")
    nlp = nlp_for(spec)
    z = full_start(nlp, gait, out)
    tol = json.loads((out / "gait.json").read_text())["solver"]["options"]["tol_violation"]
    worst = {k: float(np.max(np.asarray(v))) for k, v in nlp.violations(z, spec.params()).items()}
    assert max(worst.values()) <= 2 * tol, worst


def test_init_from_refuses_a_decomposed_spec(solved, tmp_path, capsys):
    """--init-from starts full-body solves only; on a decomposed spec: exit 2, nothing written."""
    _, out = solved
    assert (
        main(
            [
                "solve",
                str(GAIT),
                "--out",
                str(tmp_path / "x"),
                "--init-from",
                str(out),
                "--no-cache",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "--init-from" in err and str(out) in err and "full-body" in err
    assert not (tmp_path / "x").exists()


def test_validate_detects_a_wrong_gait(solved, robot):
    """Validation is not a formality: torques off by 5 % break eq. (1) far beyond its tolerance."""
    gait = load_gait(solved[1])
    bad = validate(gait.replace(u=1.05 * gait.u), robot)
    assert not bad.passed and not next(c for c in bad.checks if c.name == "dynamics").passed


def test_validate_checks_the_joint_speed_limits(solved, robot):
    """A joint rate past the robot's speed limit, at a node or after the impact, fails
    ``joint_velocity`` by the excess and names where it is; the solved gait keeps within them."""
    gait = load_gait(solved[1])
    check = lambda g: next(c for c in validate(g, robot).checks if c.name == "joint_velocity")  # noqa: E731
    assert check(gait).passed and check(gait).value == 0.0
    dq = gait.dq.copy()
    dq[3, 6 + 5] = robot.velocity_limit[5] + 0.5  # leg 1's knee at node 3
    fast = check(gait.replace(dq=dq))
    assert not fast.passed and fast.value == pytest.approx(0.5) and fast.where == "node 3, joint 5"
    post = gait.dq_post.copy()
    post[6] = -(robot.velocity_limit[0] + 0.25)  # leg 0's hip roll after the impact (row K)
    after = check(gait.replace(dq_post=post))
    assert (
        not after.passed
        and after.value == pytest.approx(0.25)
        and after.where == f"node {gait.t.size}, joint 0"
    )


def test_validate_holds_the_liftoff_toes_as_stance_toes_and_airborne_toes_to_1e_6(solved, robot):
    """At t = 0 the swing toes are the previous step's stance toes: 3e-6 m below the floor there
    (the base lowered at node 0) passes ``liftoff_height`` (stance_height's 1e-3 m) and leaves
    ``swing_height`` alone; the same 3e-6 m below the floor at node 2, in the air, fails
    ``swing_height`` (1e-6 m) and names node 2."""
    gait = load_gait(solved[1])

    def checks(g):
        return {c.name: c for c in validate(g, robot).checks}

    before = checks(gait)
    assert before["liftoff_height"].passed
    assert before["swing_height"].passed
    swing = np.flatnonzero(~gait.stance)
    q = gait.q.copy()
    q[0, 2] -= before["liftoff_height"].value + 3e-6  # q[:, 2]: the base's height
    low0 = checks(gait.replace(q=q))
    assert low0["liftoff_height"].passed
    assert low0["liftoff_height"].value == pytest.approx(
        3e-6, abs=2 * before["liftoff_height"].value
    )
    assert low0["swing_height"].value == before["swing_height"].value
    toe_z = _toe_heights(gait, robot, node=2)[swing]
    q = gait.q.copy()
    q[2, 2] -= float(np.min(toe_z)) + 3e-6
    low2 = checks(gait.replace(q=q))
    assert not low2["swing_height"].passed
    assert low2["swing_height"].value == pytest.approx(3e-6, rel=1e-3)
    assert low2["swing_height"].where.startswith("node 2, ")


def _toe_heights(gait, robot, node: int) -> np.ndarray:
    """(4,) the toes' heights at one node of a gait, from MuJoCo C's kinematics."""
    import mujoco

    quad = robot.quad
    model = quad.mj_model
    data = mujoco.MjData(model)
    data.qpos[:] = quad.to_qpos(gait.q[node])
    mujoco.mj_kinematics(model, data)
    return np.array([data.site_xpos[quad.point_sites[i]][2] for i in range(4)])


def test_validate_holds_solver_bounds_to_the_gait_tolerance(solved, robot):
    """The checks of rows the solver imposes to its tol_violation (``SOLVER_BOUND``) are held to
    the gait's own tolerance where it is looser than the default 1e-6 (the amble's 1e-5), never
    looser than 1e-6, and the physical bounds do not move with it."""
    gait = load_gait(solved[1])
    dq = gait.dq.copy()
    dq[3, 6 + 5] = robot.velocity_limit[5] + 5e-6  # 5e-6 rad/s past the knee's limit
    fast = gait.replace(dq=dq)

    def with_tol(g, tol):
        meta = dict(g.metadata, solver=dict(g.metadata["solver"], options={"tol_violation": tol}))
        return {c.name: c for c in validate(g.replace(metadata=meta), robot).checks}

    for tol, passes in ((1e-8, False), (1e-6, False), (1e-5, True)):
        checks = with_tol(fast, tol)
        assert checks["joint_velocity"].passed is passes
        assert checks["joint_velocity"].tol == max(tol, 1e-6)
        assert checks["friction_use"].tol == 1.0 + max(tol, 1e-6)
        assert checks["dynamics"].tol == 1e-4 and checks["stance_height"].tol == 1e-3
        assert checks["joint_limits"].tol == 1e-9


#: The impact map is a float64 solve of the 24 x 24 KKT system of eq. (2); put back into the
#: gait, eq. (2)'s residuals (validate's own, independent evaluation) are round-off: measured
#: 7e-21 (gait 1) and 7e-17 (the amble, 0.9 N s of impulse), so 1e-12 leaves room for a condition
#: number 1e4 times worse.
IMPACT_ROUNDOFF = 1e-12
#: A converged gait's post-impact velocity against the map's (m/s or rad/s): the NLP holds eq. 20's
#: momentum rows to tol_violation = 1e-6 of m sqrt(g l) (58 N s), 5.8e-5 N s, which through the
#: mass matrix's smallest eigenvalue (3.7e-3 kg m^2, gait 1's impact pose) is at most 1.6e-2 rad/s;
#: gaits 1-4 measure 2e-4 to 1.5e-3.
IMPACT_MAP_CONVERGED = 1.6e-2


def test_impact_map_solves_eq2(solved, robot):
    """The quadruped's impact map (``Validation.impact``) put in place of the plan's post-impact
    state satisfies eq. (2) as ``validate`` evaluates it, and then agrees with the plan exactly;
    the converged gait's own post-impact state is near it (the NLP imposes eq. (20) to 1e-6)."""
    gait = load_gait(solved[1])
    im = validate(gait, robot).impact
    assert im.dq_plus.shape == (18,) and im.impulse.shape == (4, 3)
    assert np.all(im.impulse[gait.stance] == 0.0)
    assert im.dq_plus_error <= IMPACT_MAP_CONVERGED and np.isfinite(im.off_ansatz)
    exact = validate(gait.replace(dq_post=im.dq_plus, impulse=im.impulse), robot)
    value = {c.name: c.value for c in exact.checks}
    assert (
        value["impact_momentum"] <= IMPACT_ROUNDOFF and value["impact_velocity"] <= IMPACT_ROUNDOFF
    )
    assert (
        exact.impact.dq_plus_error <= IMPACT_ROUNDOFF
        and exact.impact.impulse_error <= IMPACT_ROUNDOFF
    )


def test_second_process_reads_the_solver_program_back(tmp_path):
    """With the compilation cache on (the CLI's default), the first process exports the compiled
    solver program next to JAX's cache (the only program a qdz solve compiles: the violation report
    comes from the constraint values the solver returns); a second process reads it back instead of
    tracing and lowering qdz's Python, and solves to the same arrays and the same per-block
    violations, bit for bit."""
    cache = tmp_path / "cache"
    metas, arrays, diagnostics = [], [], []
    for k in range(2):
        out = tmp_path / f"g{k}"
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "qdz.cli",
                "solve",
                str(GAIT),
                "--out",
                str(out),
                "--cache-dir",
                str(cache),
            ],
            capture_output=True,
            text=True,
            timeout=1500,
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
        metas.append(json.loads((out / "gait.json").read_text()))
        diagnostics.append(json.loads((out / "diagnostics.json").read_text()))
        with np.load(out / "gait.npz", allow_pickle=False) as npz:
            arrays.append({name: npz[name] for name in npz.files})
    assert [m["timings"]["program"] for m in metas] == ["stored", "read back"]
    assert len(list((cache / "qdz-programs").glob("*.jaxexport"))) == 1
    assert diagnostics[0] == diagnostics[1]
    for name in arrays[0]:
        np.testing.assert_array_equal(arrays[0][name], arrays[1][name], err_msg=name)


def _report_row(**change):
    """One gait's row of ``qdz reproduce``'s summary.json (a solved gait 4's), with changes."""
    row = {
        "name": "gait4",
        "label": "gait4",
        "formulation": "decomposed",
        "dir": "gait4",
        "start": "guess",
        "baseline": False,
        "frequency": 2.6,
        "period": 0.1923077,
        "clearance": 0.13,
        "speed": 0.0,
        "status": "SUCCESS",
        "converged": True,
        "iterations": 176,
        "max_violation": 9.99e-07,
        "stationarity": 7.5e-06,
        "objective": 1.11e-07,
        "compile_s": 0.0,
        "solve_s": 4.58,
        "total_s": 4.62,
        "validated": True,
        "failed_checks": [],
        "dynamics_residual": 3.2e-08,
        "impact_map_error": 1.7e-4,
        "off_ansatz": 7.2e-05,
        "planned_torque_mean": [2.23, 6.54, 7.84],
        "planned_torque_peak": 17.6,
        "survived": 20.0,
        "fell": False,
        "fall_reason": "",
        "replay_speed": -0.1196,
        "speed_ok": True,
        "height_band": [0.367, 0.388],
        "roll_band": [-0.0075, 0.0122],
        "pitch_band": [-0.0047, 0.0067],
        "replay_torque_mean": [0.92, 6.58, 7.69],
        "touchdown_ms": -22.07,
        "contact_timeconst": 0.02,
        "figures": {"joints": "gait4/replay/joints.png"},
    }
    return {**row, **change}


def test_report_markdown():
    """report.md: Table I beside the paper's numbers, the failed checks named, Table II's torques as
    qdz / paper's MuJoCo / paper's experiment, the replay's contact, and the overall verdict."""
    from qdz.workflows.reproduce import TABLE_I, report_markdown

    machine = {
        "platform": "Linux",
        "processor": "x86_64",
        "cpu_count": 2,
        "python": "3.11",
        "jax": "0.10.2",
        "backend": "cpu",
    }
    rows = [
        _report_row(tol_violation=1e-6),
        _report_row(
            name="amble",
            label="amble",
            speed=0.35,
            status="MAX_ITERATIONS",
            converged=False,
            validated=False,
            failed_checks=["impact_momentum"],
            replay_speed=0.333,
            max_violation=1.2e-5,
            tol_violation=1e-5,
        ),
    ]
    text = report_markdown(
        {
            "date": "2026-12-17",
            "machine": machine,
            "solver": "qdz",
            "seconds": 20.0,
            "passed": False,
            "gaits": rows,
        }
    )
    assert "Overall: **FAILED**" in text
    it, ipopt_s, nlp_s = TABLE_I["gait4"][2:5]
    assert (
        f"| SUCCESS | 1.0e-06 (1e-06) | 176 | 4.58 | 0.0 | {it} | {ipopt_s:.2f} | {nlp_s:.2f} |"
        in text
    )
    assert (
        "| MAX_ITERATIONS | 1.2e-05 (1e-05) | 176 |" in text and "failed: impact_momentum" in text
    )
    # a summary written before the tolerance was recorded still renders
    old = report_markdown(
        {
            "date": "2026-12-17",
            "machine": machine,
            "solver": "qdz",
            "seconds": 20.0,
            "passed": True,
            "gaits": [_report_row()],
        }
    )
    assert "| SUCCESS | 1.0e-06 | 176 |" in old
    assert (
        "| gait4 | decomposed | 20.0 | -0.120 | -22.1 |" in text
        and "| amble | decomposed | 20.0 | +0.333 |" in text
    )
    assert "Contact: the robot's scene (time constant 0.02 s)." in text
    assert "[joints](gait4/replay/joints.png)" in text


def test_report_sets_only_the_paper_robot_beside_the_paper():
    """Another robot's gait named like a paper gait gets no paper numbers; each row shows the gains
    it was replayed with (a robot config's own, not always the paper's)."""
    from qdz.workflows.reproduce import report_markdown

    gains = {"kp": [135.0, 135.0, 180.0], "kd": [5.0, 5.0, 5.0]}
    rows = [
        _report_row(name="amble", label="qd12 amble", robot="qd12", paper_robot=False, gains=gains),
        _report_row(robot="vision60", paper_robot=True),
    ]
    summary = {"date": "2026-12-21", "solver": "qdz", "seconds": 20.0, "passed": True}
    machine = {"platform": "Linux", "processor": "x86_64", "cpu_count": 2, "python": "3.11"}
    text = report_markdown(
        {**summary, "machine": {**machine, "jax": "0.10.2", "backend": "cpu"}, "gaits": rows}
    )
    qd12 = [line for line in text.splitlines() if line.startswith("| qd12 amble |")]
    assert len(qd12) == 3  # Tables I, validation, II
    assert qd12[0].endswith("| - | - | - |")
    assert "k_p 135/135/180, k_d 5/5/5" in qd12[2] and " / " not in qd12[2]
    vision = [line for line in text.splitlines() if line.startswith("| gait4 |")]
    assert vision[0].endswith("| 46 | 0.81 | 1.75 |") and " / 8.68 / 5.14" in vision[2]


def test_reproduce_overlapped_equals_serial(solved, tmp_path):
    """``reproduce`` on two gaits, each one's validation and replay overlapping the next one's solve
    (the default), writes what it writes one stage at a time: the same rows in the specs' order, the
    same numbers but the timings, the same gait arrays and replay reports; an existing output is
    refused unless forced."""
    from qdz.workflows.reproduce import reproduce

    specs = tmp_path / "specs"
    specs.mkdir()
    robot = (ROOT / "configs" / "robots" / "vision60.yaml").as_posix()
    for name in ("gait1", "gait2"):
        text = (ROOT / "configs" / "paper" / f"{name}.yaml").read_text()
        assert "robot: ../robots/vision60.yaml" in text
        (specs / f"{name}.yaml").write_text(
            text.replace("robot: ../robots/vision60.yaml", f"robot: {robot}")
        )
    timing = {"compile_s", "solve_s", "total_s"}
    summaries = {}
    for overlap in (True, False):
        out = tmp_path / f"overlap-{overlap}"
        reproduce(specs, out, seconds=0.3, overlap=overlap)
        summaries[overlap] = json.loads((out / "summary.json").read_text())
        assert [r["label"] for r in summaries[overlap]["gaits"]] == ["gait1", "gait2"]
    for a, b in zip(summaries[True]["gaits"], summaries[False]["gaits"]):
        assert {k: v for k, v in a.items() if k not in timing} == {
            k: v for k, v in b.items() if k not in timing
        }
        for file in ("gait.npz", "replay.json", "validation.json"):
            x, y = (tmp_path / f"overlap-{o}" / a["dir"] / file for o in (True, False))
            if file.endswith(".npz"):
                with np.load(x, allow_pickle=False) as p, np.load(y, allow_pickle=False) as q:
                    for k in p.files:
                        np.testing.assert_array_equal(p[k], q[k], err_msg=k)
            else:  # the figures' paths name their directories
                x, y = (
                    {k: v for k, v in json.loads(f.read_text()).items() if k != "figures"}
                    for f in (x, y)
                )
                assert x == y, file
    with pytest.raises(qdz.InputError, match="already exists"):
        reproduce(specs, tmp_path / "overlap-True", seconds=0.3)
