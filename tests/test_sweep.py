"""Gait sweeps (issue 7): config checks, the library's resumability, and that a vmapped, sharded
sweep solves each grid point exactly as a single solve does."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import qdz
from qdz.cli import main
from qdz.sweep import MANIFEST, PENDING, Z_FILE, load_sweep, open_library, read_manifest, sweep

from .conftest import ROOT

GAIT4 = ROOT / "configs" / "paper" / "gait4.yaml"
SMOKE = ROOT / "configs" / "sweeps" / "smoke.yaml"


def _config(tmp_path: Path, grid: str, extra: str = "", name: str = "sweep.yaml") -> Path:
    f = tmp_path / name
    f.write_text(f"base: {GAIT4}\ngrid:\n{grid}\n{extra}")
    return f


# ---------------------------------------------------------------------------------------------
# Config checks (no compute)
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("grid, key, problem", [
    ("  frequency: []", "grid.frequency", "empty"),
    ("  clearance: {start: 0.1, stop: 0.2, num: 0}", "grid.clearance.num", "empty"),
    ("  stride: [1.0, 2.0]", "grid.stride", "unknown axis"),
    ("  frequency: [0.0, 2.5]", "grid.frequency", "physical range"),
    ("  frequency: [2.5, 12.0]", "grid.frequency", "physical range"),
    ("  clearance: [-0.01, 0.1]", "grid.clearance", "physical range"),
    ("  clearance: [0.1, 0.9]", "grid.clearance", "physical range"),   # above the hip: reach 0.52 m
    ("  speed: [0.0, 5.0]", "grid.speed", "physical range"),           # Froude limit sqrt(g l) = 2.3 m/s
    ("  friction: [0.0]", "grid.friction", "physical range"),
    ("  clearance: [0.1, 0.1]", "grid.clearance", "repeats"),
    ("  clearance: [0.1, fast]", "grid.clearance[1]", "a number"),
    ("  clearance: [.nan]", "grid.clearance[0]", "finite"),
])
def test_malformed_grids_are_refused(tmp_path, grid, key, problem):
    f = _config(tmp_path, grid)
    with pytest.raises(qdz.InputError, match=problem) as exc:
        load_sweep(f)
    assert exc.value.key == key and exc.value.file == os.fspath(f)


def test_other_config_errors(tmp_path):
    with pytest.raises(qdz.InputError, match="must be a mapping"):
        load_sweep(_config(tmp_path, "  []"))
    with pytest.raises(qdz.InputError, match="warm_start"):
        load_sweep(_config(tmp_path, "  clearance: [0.1]", "warm_start: nearest\n"))
    with pytest.raises(qdz.InputError, match="batch_size"):
        load_sweep(_config(tmp_path, "  clearance: [0.1]", "batch_size: 0\n"))
    f = tmp_path / "nobase.yaml"
    f.write_text("base: missing.yaml\ngrid: {clearance: [0.1]}\n")
    with pytest.raises(qdz.InputError, match="gait spec not found") as exc:
        load_sweep(f)
    assert exc.value.key == "base"


def test_cli_refuses_a_bad_grid_with_exit_2_and_writes_nothing(tmp_path, capsys):
    f = _config(tmp_path, "  frequency: []")
    lib = tmp_path / "lib"
    assert main(["sweep", str(f), "--out", str(lib), "--no-cache"]) == 2
    err = capsys.readouterr().err
    assert "grid.frequency" in err and str(f) in err and "Traceback" not in err
    assert not lib.exists()


def test_grid_points_and_specs():
    cfg = load_sweep(SMOKE)
    pts = cfg.points()
    assert cfg.shape == (2, 2) and [p["grid_index"] for p in pts] == [[0, 0], [0, 1], [1, 0], [1, 1]]
    spec = cfg.spec_at(pts[1]["params"])
    assert spec.period_min == spec.period_max == pytest.approx(1.0 / (2 * 2.5))
    assert spec.clearance_min == spec.clearance_max == 0.14
    assert spec.speed == cfg.base.speed and spec.nodes == cfg.base.nodes
    lin = load_sweep(_config(Path(os.environ.get("TMPDIR", "/tmp")), "  clearance: {start: 0.08, stop: 0.16, num: 5}",
                             name="qdz-test-linspace.yaml"))
    np.testing.assert_allclose(lin.axes[0][1], [0.08, 0.10, 0.12, 0.14, 0.16], rtol=0, atol=1e-15)


def test_changed_config_is_refused(tmp_path):
    lib = tmp_path / "lib"
    open_library(lib, load_sweep(_config(tmp_path, "  clearance: [0.12, 0.14]")))
    other = load_sweep(_config(tmp_path, "  clearance: [0.12, 0.15]", name="other.yaml"))
    with pytest.raises(qdz.InputError, match="different sweep config.*grid.clearance"):
        open_library(lib, other)
    torque = load_sweep(_config(tmp_path, "  clearance: [0.12, 0.14]", name="t.yaml"))
    torque = type(torque)(**{**torque.__dict__, "base": torque.base.replace(torque_limit=40.0)})
    with pytest.raises(qdz.InputError, match="base.torque_limit"):
        open_library(lib, torque)
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "x").write_text("")
    with pytest.raises(qdz.InputError, match="not a gait library"):
        open_library(tmp_path / "junk", other)


# ---------------------------------------------------------------------------------------------
# Solving: killed and resumed; against single solves; sharded over 4 host devices
# ---------------------------------------------------------------------------------------------
def _arrays(lib: Path, man: dict) -> dict:
    out = {}
    for p in man["points"]:
        with np.load(lib / p["path"] / "gait.npz", allow_pickle=False) as npz:
            out[p["index"]] = {k: npz[k] for k in npz.files}
        out[p["index"]]["z"] = np.load(lib / p["path"] / Z_FILE, allow_pickle=False)
    return out


@pytest.fixture(scope="module")
def resumed(tmp_path_factory):
    """The smoke sweep in batches of 2, stopped after the first batch (as if killed), with what a
    kill in the middle of the second batch leaves behind, then resumed."""
    lib = tmp_path_factory.mktemp("sweep") / "lib"
    cfg = load_sweep(SMOKE)
    first = sweep(cfg, lib, batch_size=2, progress=False, max_batches=1)
    man1 = read_manifest(lib)
    done = {p["index"]: os.stat(lib / p["path"] / "gait.npz") for p in man1["points"] if p["status"] != PENDING}
    # A kill during batch 2: one point's directory complete but not committed, one half-written.
    (lib / "gaits" / "p0002").mkdir()
    (lib / "gaits" / "p0002" / "gait.npz").write_bytes(b"not a gait")
    (lib / "gaits" / ".p0003.x1y2").mkdir()
    second = sweep(cfg, lib, batch_size=2, progress=False)
    return dict(lib=lib, cfg=cfg, first=first, second=second, man1=man1, done=done, man=read_manifest(lib))


def test_killed_sweep_resumes_without_recomputing(resumed):
    r = resumed
    assert (r["first"].solved, r["first"].batches) == (2, 1)
    assert [p["status"] for p in r["man1"]["points"]][2:] == [PENDING, PENDING]
    assert (r["second"].solved, r["second"].skipped) == (2, 2)
    man = r["man"]
    assert all(p["status"] != PENDING and p["path"] for p in man["points"])
    for i, st in r["done"].items():  # finished points were not rewritten
        now = os.stat(r["lib"] / man["points"][i]["path"] / "gait.npz")
        assert (now.st_ino, now.st_mtime_ns) == (st.st_ino, st.st_mtime_ns)
    assert not any(d.name.startswith(".") for d in (r["lib"] / "gaits").iterdir())
    qdz.load_gait(r["lib"] / man["points"][2]["path"])  # the stray directory was replaced by the gait
    assert [b["points"] for b in man["batches"]] == [[0, 1], [2, 3]]
    # A rerun finds nothing to do.
    again = sweep(r["cfg"], r["lib"], batch_size=2, progress=False)
    assert (again.solved, again.skipped) == (0, 4)


def test_sweep_points_equal_single_solves(resumed):
    """Each lane of the vmapped solve is the single solve of its spec: same status, iterations and
    solution.  Tolerance: the lanes' arithmetic is the single solve's, but XLA may fuse and order a
    batched reduction differently, so the iterates may differ in the last bits, and 400 LM steps
    amplify that; both end within tol_violation (1e-8) of feasibility, and Z_TOL bounds how far
    apart two such end points may be in the NLP's variables (rad, s, N m, N)."""
    from qdz.pipeline import solve_spec

    Z_TOL = 1e-6
    r = resumed
    arrays = _arrays(r["lib"], r["man"])
    for p in r["man"]["points"]:
        sol = solve_spec(r["cfg"].spec_at(p["params"]))
        assert p["status"] == sol.status == "SUCCESS"
        assert p["iterations"] == sol.iterations
        np.testing.assert_allclose(arrays[p["index"]]["z"], sol.z, rtol=0, atol=Z_TOL)


def test_sharded_over_4_host_devices_equals_unsharded(resumed, tmp_path):
    """The whole smoke sweep in one batch of 4 lanes sharded over 4 host devices (a fresh process:
    XLA_FLAGS must be set before JAX starts), against the resumed, unsharded one: the same
    statuses, iterations and solutions (tolerance as in test_sweep_points_equal_single_solves)."""
    Z_TOL = 1e-6
    lib = tmp_path / "sharded"
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4", "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run([sys.executable, "-m", "qdz.cli", "sweep", str(SMOKE), "--out", str(lib), "--batch-size", "4",
                           "--no-progress", "--no-cache"], env=env, capture_output=True, text=True, timeout=1500)
    assert proc.returncode == 0, proc.stderr[-3000:]
    man = read_manifest(lib)
    assert man["batches"][0]["devices"] == 4 and man["batches"][0]["lanes"] == 4
    ref = resumed["man"]
    assert [p["status"] for p in man["points"]] == [p["status"] for p in ref["points"]]
    assert [p["iterations"] for p in man["points"]] == [p["iterations"] for p in ref["points"]]
    a, b = _arrays(lib, man), _arrays(resumed["lib"], ref)
    for i in a:
        np.testing.assert_allclose(a[i]["z"], b[i]["z"], rtol=0, atol=Z_TOL)
    assert "solved     4 now" in proc.stdout


def test_library_summary_heatmaps_and_replay(resumed, tmp_path, capsys):
    lib = resumed["lib"]
    assert main(["library", str(lib)]) == 0
    out = capsys.readouterr().out
    assert "SUCCESS 4" in out and "frequency" in out
    for metric in ("converged", "objective", "peak_torque", "iterations"):
        assert (lib / "heatmaps" / f"{metric}.png").stat().st_size > 0
    assert main(["replay-library", str(lib), "--seconds", "1", "--workers", "2", "--no-progress"]) == 0
    man = read_manifest(lib)
    for p in man["points"]:
        rep = p["replay"]
        assert rep["seconds"] == 1.0 and 0 < rep["survived"] <= 1.0 + 1e-9
        assert rep["fell"] == bool(rep["reason"]) and np.isfinite(rep["speed"])
    capsys.readouterr()
    assert main(["library", str(lib), "--json", "--no-plots"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["replayed"] == 4 and s["survived"] == sum(not p["replay"]["fell"] for p in man["points"])
    assert (lib / MANIFEST).is_file()
