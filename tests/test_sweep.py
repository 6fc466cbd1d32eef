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
from qdz.workflows.sweep import (
    MANIFEST,
    PENDING,
    Z_FILE,
    load_sweep,
    open_library,
    read_manifest,
    run_sweep,
)

ROOT = Path(__file__).resolve().parent.parent

GAIT4 = ROOT / "configs" / "paper" / "gait4.yaml"
SMOKE = ROOT / "configs" / "sweeps" / "smoke.yaml"


def _absolute_robot(spec_text: str) -> str:
    """A paper gait spec's text with its robot path made absolute (for a copy elsewhere)."""
    robot = ROOT / "configs" / "robots" / "vision60.yaml"
    assert "robot: ../robots/vision60.yaml" in spec_text
    return spec_text.replace("robot: ../robots/vision60.yaml", f"robot: {robot}")


def _config(tmp_path: Path, grid: str, extra: str = "", name: str = "sweep.yaml") -> Path:
    f = tmp_path / name
    f.write_text(f"base: {GAIT4}\ngrid:\n{grid}\n{extra}")
    return f


# ---------------------------------------------------------------------------------------------
# Config checks (no compute)
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "grid, key, problem",
    [
        ("  frequency: []", "grid.frequency", "empty"),
        ("  clearance: {start: 0.1, stop: 0.2, num: 0}", "grid.clearance.num", "empty"),
        ("  stride: [1.0, 2.0]", "grid.stride", "unknown axis"),
        ("  frequency: [0.0, 2.5]", "grid.frequency", "physical range"),
        ("  frequency: [2.5, 12.0]", "grid.frequency", "physical range"),
        ("  clearance: [-0.01, 0.1]", "grid.clearance", "physical range"),
        (
            "  clearance: [0.1, 0.9]",
            "grid.clearance",
            "physical range",
        ),  # above the hip: reach 0.52 m
        ("  speed: [0.0, 5.0]", "grid.speed", "physical range"),  # Froude limit sqrt(g l) = 2.3 m/s
        ("  friction: [0.0]", "grid.friction", "physical range"),
        ("  stance_width: [-0.01, 0.1]", "grid.stance_width", "physical range"),
        (
            "  stance_width: [0.1, 1.0]",
            "grid.stance_width",
            "physical range",
        ),  # lateral reach 0.785 m (Vision 60)
        ("  clearance: [0.1, 0.1]", "grid.clearance", "repeats"),
        ("  clearance: [0.1, fast]", "grid.clearance[1]", "a number"),
        ("  clearance: [.nan]", "grid.clearance[0]", "finite"),
    ],
)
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
    with pytest.raises(qdz.InputError, match="only with warm_start: continuation") as exc:
        load_sweep(_config(tmp_path, "  clearance: [0.1]", "seed_stride: 4\n"))
    assert exc.value.key == "seed_stride"
    with pytest.raises(qdz.InputError, match="at least 1"):
        load_sweep(
            _config(tmp_path, "  clearance: [0.1]", "warm_start: continuation\nseed_stride: 0\n")
        )
    with pytest.raises(qdz.InputError, match="must be one of in-step, next-step") as exc:
        load_sweep(_config(tmp_path, "  clearance: [0.1]", "solver: {retry: sometimes}\n"))
    assert exc.value.key == "solver.retry"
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


def test_continuation_parents_are_one_step_nearer_a_seed():
    """The schedule of a 32 x 32 grid with seeds every 8 points: 16 seeds in the middles of the
    blocks, depth = Chebyshev distance to the nearest seed, every parent a grid neighbour with
    depth one less (so the graph is acyclic), axis neighbours listed first."""
    from qdz.workflows.sweep import continuation_parents

    depth, parents = continuation_parents((32, 32), 8)
    grid = np.stack(np.unravel_index(np.arange(1024), (32, 32)), axis=1)
    seeds = np.flatnonzero(depth == 0)
    assert sorted(map(tuple, grid[seeds])) == [
        (i, j) for i in (3, 11, 19, 27) for j in (3, 11, 19, 27)
    ]
    cheb = np.min(np.max(np.abs(grid[:, None, :] - grid[None, seeds, :]), axis=2), axis=1)
    np.testing.assert_array_equal(depth, cheb)
    for i in range(1024):
        ps = [j for j in parents[i] if j >= 0]
        assert bool(ps) == (depth[i] > 0), i
        steps = [np.abs(grid[j] - grid[i]) for j in ps]
        assert all(st.max() == 1 for st in steps) and all(depth[j] == depth[i] - 1 for j in ps), i
        assert [int(st.sum()) for st in steps] == sorted(int(st.sum()) for st in steps), i
    d, p = continuation_parents((2, 2), 8)  # the smoke grid: one seed, three children
    np.testing.assert_array_equal(d, [0, 1, 1, 1])
    np.testing.assert_array_equal(p[:, 0], [-1, 0, 0, 0])


def test_continuation_needs_pool_lanes(tmp_path):
    f = _config(tmp_path, "  clearance: [0.12, 0.14]", "warm_start: continuation\n")
    with pytest.raises(qdz.InputError, match="pool lanes") as exc:
        run_sweep(load_sweep(f), tmp_path / "lib", lanes="map", progress=False)
    assert exc.value.key == "warm_start"
    assert not (tmp_path / "lib").exists()


def test_continuation_sweep_starts_each_point_from_its_parents_solution(tmp_path):
    """The smoke grid by continuation: point 0 is the seed, points 1-3 its children.  The library
    equals the same compiled pool program run with point 0's solution as the children's starts
    (no parents), bit for bit; from the guess the children end elsewhere, so the warm starts
    were used.

    Gait 4 on K = 5 nodes, not its 11: the parents' bookkeeping does not depend on the node
    count, and a smaller NLP compiles faster (the single-solve program: 57 s of CPU on K = 5, 87 s
    on K = 11)."""
    import jax
    import jax.numpy as jnp

    from qdz.gait.guess import initial_guess
    from qdz.solver import status_name
    from qdz.workflows.pipeline import batch_program, nlp_for
    from qdz.workflows.runtime import blas_threads

    base = tmp_path / "gait4_k5.yaml"
    base.write_text(_absolute_robot(GAIT4.read_text().replace("nodes: 11", "nodes: 5")))
    f = tmp_path / "smoke.yaml"
    f.write_text(
        SMOKE.read_text()
        .replace("base: ../paper/gait4.yaml", f"base: {base}")
        .replace("warm_start: none", "warm_start: continuation")
    )
    cfg = load_sweep(f)
    lib = tmp_path / "lib"
    report = run_sweep(cfg, lib, progress=False)
    man = read_manifest(lib)
    assert report.lane_mode == "pool" and man["batches"][0]["pool_lanes"] == 1
    assert man["points"][0]["status"] == "SUCCESS"
    zs = [np.load(lib / p["path"] / Z_FILE, allow_pickle=False) for p in man["points"]]
    specs = [cfg.spec_at(p["params"]) for p in man["points"]]
    nlp = nlp_for(specs[0])
    guess = [
        np.asarray(nlp.layout.ravel(initial_guess(nlp, s.params(), s.standing_height)))
        for s in specs
    ]
    params = jax.tree.map(lambda *a: jnp.stack(a), *[s.params() for s in specs])
    options = cfg.base.options()
    z0 = jnp.asarray(np.stack([guess[0]] + [zs[0]] * 3))
    program, compile_s = batch_program(nlp, z0, params, options, lanes="pool", pool_lanes=1)
    assert compile_s == 0.0  # the sweep's own program
    with blas_threads():  # as run_sweep runs it: the kernels' rounding depends on the thread count
        warm = jax.device_get(program(z0, params, options))
        cold = jax.device_get(program(jnp.asarray(np.stack(guess)), params, options))
    for i, p in enumerate(man["points"]):
        assert p["status"] == status_name(warm.status[i]) and p["iterations"] == int(
            warm.iterations[i]
        ), i
        np.testing.assert_array_equal(zs[i], warm.z[i])
    assert all(
        int(cold.iterations[i]) != p["iterations"] for i, p in enumerate(man["points"]) if i > 0
    )


def test_cli_refuses_a_bad_pool_lane_count(tmp_path, capsys):
    lib = tmp_path / "lib"
    assert (
        main(
            [
                "sweep",
                str(SMOKE),
                "--out",
                str(lib),
                "--lanes",
                "pool",
                "--pool-lanes",
                "0",
                "--no-cache",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "--pool-lanes" in err and "Traceback" not in err
    assert not lib.exists()


@pytest.mark.parametrize(
    "config", sorted((ROOT / "configs" / "sweeps").glob("*.yaml")), ids=lambda f: f.stem
)
def test_shipped_sweep_configs_load(config):
    cfg = load_sweep(config)
    assert cfg.size == int(np.prod(cfg.shape)) >= 1


def test_grid_points_and_specs(tmp_path):
    cfg = load_sweep(SMOKE)
    pts = cfg.points()
    assert cfg.shape == (2, 2) and [p["grid_index"] for p in pts] == [
        [0, 0],
        [0, 1],
        [1, 0],
        [1, 1],
    ]
    spec = cfg.spec_at(pts[1]["params"])
    assert spec.period_min == spec.period_max == pytest.approx(1.0 / (2 * 2.5))
    assert spec.clearance_min == spec.clearance_max == 0.14
    assert spec.speed == cfg.base.speed and spec.nodes == cfg.base.nodes
    lin = load_sweep(_config(tmp_path, "  clearance: {start: 0.08, stop: 0.16, num: 5}"))
    np.testing.assert_allclose(lin.axes[0][1], [0.08, 0.10, 0.12, 0.14, 0.16], rtol=0, atol=1e-15)
    # A solver section goes over the base spec's options (gait 4's come from the gait defaults)
    # and into the library's identity, except what changes only the cost (retry).
    retry = load_sweep(
        _config(
            tmp_path,
            "  clearance: [0.1]",
            "solver: {retry: next-step, max_iter: 500}\n",
            name="retry.yaml",
        )
    )
    opts = retry.spec_at(retry.points()[0]["params"]).options()
    assert (opts.retry, opts.max_iter, opts.backtrack) == (
        "next-step",
        500,
        cfg.base.options().backtrack,
    )
    ident = retry.identity()["solver"]
    assert ident["max_iter"] == 500 and "retry" not in ident
    wide = load_sweep(_config(tmp_path, "  stance_width: [0.0, 0.14]", name="wide.yaml"))
    assert [float(wide.spec_at(p["params"]).params().stance_width) for p in wide.points()] == [
        0.0,
        0.14,
    ]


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
    first = run_sweep(cfg, lib, batch_size=2, progress=False, max_batches=1)
    man1 = read_manifest(lib)
    done = {
        p["index"]: os.stat(lib / p["path"] / "gait.npz")
        for p in man1["points"]
        if p["status"] != PENDING
    }
    # A kill during batch 2: one point's directory complete but not committed, one half-written.
    (lib / "gaits" / "p0002").mkdir()
    (lib / "gaits" / "p0002" / "gait.npz").write_bytes(b"not a gait")
    (lib / "gaits" / ".p0003.x1y2").mkdir()
    second = run_sweep(cfg, lib, batch_size=2, progress=False)
    return dict(
        lib=lib, cfg=cfg, first=first, second=second, man1=man1, done=done, man=read_manifest(lib)
    )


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
    qdz.load_gait(
        r["lib"] / man["points"][2]["path"]
    )  # the stray directory was replaced by the gait
    assert [b["points"] for b in man["batches"]] == [[0, 1], [2, 3]]
    # A rerun finds nothing to do.
    again = run_sweep(r["cfg"], r["lib"], batch_size=2, progress=False)
    assert (again.solved, again.skipped) == (0, 4)


def test_sweep_points_equal_single_solves(resumed):
    """On the CPU a batch's lanes are mapped one by one inside the compiled program, with the
    arithmetic of a single solve: each grid point is its spec's ``qdz solve``, bit for bit (status,
    iterations, the solution and the written gait arrays)."""
    from qdz.workflows.pipeline import solve_spec

    r = resumed
    assert {b["lane_mode"] for b in r["man"]["batches"]} == {"map"}
    arrays = _arrays(r["lib"], r["man"])
    for p in r["man"]["points"]:
        sol = solve_spec(r["cfg"].spec_at(p["params"]))
        assert (p["status"], p["iterations"]) == (sol.status, sol.iterations)
        np.testing.assert_array_equal(arrays[p["index"]]["z"], sol.z)
        for k, v in sol.gait.arrays().items():
            np.testing.assert_array_equal(arrays[p["index"]][k], v, err_msg=k)


def test_batches_solved_side_by_side_equal_the_resumed_library(resumed, tmp_path):
    """On a one-device CPU, a sweep of two batches solves the second beside the first (each call on
    its own thread): the library equals the one solved a batch at a time (the resumed one), bit for
    bit, batch by batch, and each batch records its own solve time."""
    r = resumed
    lib = tmp_path / "lib"
    report = run_sweep(r["cfg"], lib, batch_size=2, progress=False)
    assert (report.solved, report.batches) == (4, 2) and 0 < report.wall_s < np.inf
    man = read_manifest(lib)
    assert [b["points"] for b in man["batches"]] == [[0, 1], [2, 3]]
    assert all(b["solve_s"] > 0 for b in man["batches"])
    ours, ref = _arrays(lib, man), _arrays(r["lib"], r["man"])
    for p, q in zip(man["points"], r["man"]["points"]):
        assert (p["status"], p["iterations"]) == (q["status"], q["iterations"])
        for k in ref[q["index"]]:
            np.testing.assert_array_equal(ours[p["index"]][k], ref[q["index"]][k], err_msg=k)


def test_sharded_over_4_host_devices_equals_unsharded(resumed, tmp_path):
    """Two grid points in one batch of 4 lanes (2 of them padding) sharded over 4 host devices (a
    fresh process: XLA_FLAGS must be set before JAX starts) against the same points unsharded.

    Not bit for bit: XLA compiles a program over several devices differently from a one-device
    program (measured: a lane that takes 316 iterations on one device takes 388 under shard_map or
    pmap over 2 or 4 host devices, with Eigen's threading on or off; on one device of four
    visible, 316), and the gait NLP's flat cost turns that rounding into another point of its
    near-optimal set (costs within 2 %).  What sharding must get right is checked instead: each
    point's status, and that each solution solves its own point's NLP (period and clearance of
    that point, every constraint within the solver's tol_violation), so no lane was mixed up,
    dropped or padded into the library."""
    from qdz.workflows.pipeline import nlp_for

    cfg_file = _config(tmp_path, "  frequency: [2.5, 2.7]\n  clearance: [0.12]")
    env = {
        **os.environ,
        "XLA_FLAGS": "--xla_force_host_platform_device_count=4",
        "JAX_PLATFORMS": "cpu",
    }
    lib4 = tmp_path / "sharded"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "qdz.cli",
            "sweep",
            str(cfg_file),
            "--out",
            str(lib4),
            "--batch-size",
            "4",
            "--no-progress",
            "--no-cache",
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=1500,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "solved     2 now" in proc.stdout
    cfg = load_sweep(cfg_file)
    lib1 = tmp_path / "unsharded"
    run_sweep(cfg, lib1, batch_size=2, progress=False)
    man4, man1 = read_manifest(lib4), read_manifest(lib1)
    assert (
        man4["batches"][0]["devices"],
        man4["batches"][0]["lanes"],
        man4["batches"][0]["points"],
    ) == (4, 4, [0, 1])
    assert (
        [p["status"] for p in man4["points"]]
        == [p["status"] for p in man1["points"]]
        == ["SUCCESS"] * 2
    )
    tol = cfg.base.options().tol_violation
    nlp = nlp_for(cfg.base)
    for p in man4["points"]:
        spec = cfg.spec_at(p["params"])
        z = np.load(lib4 / p["path"] / Z_FILE, allow_pickle=False)
        worst = max(float(np.max(v)) for v in nlp.violations(z, spec.params()).values())
        assert worst <= tol, (p["params"], worst)
        gait = qdz.load_gait(lib4 / p["path"])
        assert gait.period == pytest.approx(
            1.0 / (2.0 * p["params"]["frequency"]), abs=tol
        )  # T is bounded to it
        assert gait.metadata["spec"]["clearance_min"] == p["params"]["clearance"]


def test_library_summary_heatmaps_and_replay(resumed, tmp_path, capsys):
    lib = resumed["lib"]
    assert main(["library", str(lib)]) == 0
    out = capsys.readouterr().out
    man = read_manifest(lib)
    ok = [p for p in man["points"] if p["status"] == "SUCCESS"]
    assert ok and f"SUCCESS {len(ok)}" in out and "frequency" in out
    for metric in ("converged", "objective", "peak_torque", "iterations"):
        assert (lib / "heatmaps" / f"{metric}.png").stat().st_size > 0
    assert (
        main(["replay-library", str(lib), "--seconds", "1", "--workers", "2", "--no-progress"]) == 0
    )
    man = read_manifest(lib)
    assert all(("replay" in p) == (p["status"] == "SUCCESS") for p in man["points"])
    for p in [p for p in man["points"] if "replay" in p]:
        rep = p["replay"]
        assert rep["seconds"] == 1.0 and 0 < rep["survived"] <= 1.0 + 1e-9
        assert rep["fell"] == bool(rep["reason"]) and np.isfinite(rep["speed"])
    capsys.readouterr()
    assert main(["library", str(lib), "--json", "--no-plots"]) == 0
    s = json.loads(capsys.readouterr().out)
    replayed = [p for p in man["points"] if "replay" in p]
    assert s["replayed"] == len(ok) == len(replayed)
    assert s["survived"] == sum(not p["replay"]["fell"] for p in replayed)
    assert (lib / MANIFEST).is_file()


def test_vmapped_lanes_follow_the_mapped_ones():
    """The GPU paths (lanes vmapped in lockstep, or a pool of refilled lanes) against the CPU path
    (lanes mapped one by one) on two grid points, over the first ITERATIONS iterations of the
    solver.  They are the same algorithm; only the batched arithmetic rounds differently (about
    1e-16 relative), and a few LM steps grow that by a few orders of magnitude at most.  Z_TOL is
    far above that and far below the first step's size (0.1 to 10 in these variables), so a wrong
    lane (a mixed-up batch index, a frozen or unfrozen lane, a broken per-lane Cholesky) fails it.
    Over a whole solve the two paths part (the flat cost amplifies the rounding), so the full
    solves are compared only in status, in the sharded test above (mapped) and on the GPU.

    The damping falls by Nielsen's 1/3 here, not by the gait specs' 1/100: that bound on the growth
    holds for damped steps, and the specs' rule reaches nearly undamped Gauss-Newton steps within
    three iterations, whose ill-conditioned systems amplify the rounding past Z_TOL (6e-8 measured
    after 12 iterations) without any lane being wrong.  The step halving (``backtrack`` 3, a loop
    that under vmap runs only on the lanes whose step is still rejected) stays on.

    On the smoke grid's K = 11 nodes: on K = 5 the vmapped lanes part from the mapped ones by
    9.9e-9 after the 12 iterations (measured), no margin below Z_TOL."""
    import jax
    import jax.numpy as jnp

    from qdz.gait.guess import initial_guess
    from qdz.workflows.pipeline import batch_program, nlp_for

    ITERATIONS = 12
    Z_TOL = 1e-8
    cfg = load_sweep(SMOKE)
    specs = [cfg.spec_at(p["params"]) for p in cfg.points()[:2]]
    nlp = nlp_for(specs[0])
    z0 = jnp.stack([jnp.asarray(nlp.layout.ravel(initial_guess(nlp, s.params()))) for s in specs])
    params = jax.tree.map(lambda *a: jnp.stack(a), *[s.params() for s in specs])
    # The gait specs' own step halving, set here so that the test keeps it whatever the default.
    options = specs[0].options(max_iter=ITERATIONS, delta_shrink=1.0 / 3.0, backtrack=3)
    out = {}
    # pool: both points through one vmapped lane, the second started when the first is done.
    for mode in ("vmap", "map", "pool"):
        program, _ = batch_program(nlp, z0, params, options, lanes=mode, pool_lanes=1)
        out[mode] = jax.device_get(program(z0, params, options))
    np.testing.assert_array_equal(out["vmap"].iterations, [ITERATIONS, ITERATIONS])
    step = np.max(np.abs(out["map"].z - np.asarray(z0)))
    assert step > 1e3 * Z_TOL
    for mode in ("vmap", "pool"):
        np.testing.assert_array_equal(out[mode].iterations, out["map"].iterations)
        np.testing.assert_allclose(out[mode].z, out["map"].z, rtol=0, atol=Z_TOL, err_msg=mode)


# ---------------------------------------------------------------------------------------------
# One writer at a time; shards and merge; the default batch size; why points failed
# ---------------------------------------------------------------------------------------------
def _smoke_copy(tmp_path: Path, drop_batch: bool = False) -> Path:
    """The smoke config with an absolute base (and without its batch_size, for the default)."""
    text = SMOKE.read_text().replace("base: ../paper/gait4.yaml", f"base: {GAIT4}")
    if drop_batch:
        text = text.replace("batch_size: 4\n", "")
    f = tmp_path / "smoke.yaml"
    f.write_text(text)
    return f


def _fake_library(lib: Path, cfg, solved: dict, shard=None, status: str = "SUCCESS") -> None:
    """A library whose points ``solved`` ({index: z bytes}) are finished without solving (the
    merge copies directories and compares z.npy; it never reads a gait)."""
    from qdz.workflows.sweep import write_json_atomic

    man = open_library(lib, cfg, shard)
    for i, z in solved.items():
        rel = f"gaits/p{i:04d}"
        (lib / rel).mkdir(parents=True)
        (lib / rel / Z_FILE).write_bytes(z)
        (lib / rel / "gait.npz").write_bytes(b"gait " + z)
        man["points"][i].update(
            status=status,
            path=rel,
            iterations=829,
            max_violation=3.2e-7,
            objective=1e-6,
            stationarity=1e-9,
            peak_torque=18.0,
            period=0.2,
            batch=0,
            worst={"block": "impact", "violation": 3.2e-7},
        )
    man["batches"].append({"index": 0, "points": sorted(solved), "solve_s": 1.0, "compile_s": 0})
    write_json_atomic(lib / MANIFEST, man)


def test_a_second_writer_is_refused_naming_the_holder(tmp_path):
    """In one process too: flock locks belong to open files, so a second lock_library of the same
    library conflicts.  A lock file naming a holder whose flock is gone is stale: taken over and
    handed to the caller to report."""
    import socket

    from qdz.workflows.library import read_lock
    from qdz.workflows.sweep import LOCK, lock_library

    lib = tmp_path / "lib"
    with lock_library(lib, command="first") as stale:
        assert stale is None
        with pytest.raises(qdz.InputError, match=f"pid {os.getpid()} on host") as exc:
            with lock_library(lib):
                pass
        assert exc.value.key == "pid" and socket.gethostname() in str(exc.value)
        assert "first" in str(exc.value)
        assert read_lock(lib)[0] == "held"
    assert read_lock(lib) is None and (lib / LOCK).read_text() == ""
    dead = {"pid": 999999999, "host": "node7", "started": "2026-12-21T00:00:00+00:00"}
    (lib / LOCK).write_text(json.dumps({**dead, "command": "qdz sweep x"}))
    assert read_lock(lib) == ("stale", {**dead, "command": "qdz sweep x"})
    with lock_library(lib) as stale:
        assert stale["pid"] == 999999999 and stale["host"] == "node7"
    with pytest.raises(qdz.InputError, match="changed"):  # a writer that fails lets go too
        with lock_library(lib):
            raise qdz.InputError(None, "x", 1, "changed")
    assert read_lock(lib) is None
    (tmp_path / "file").write_text("")
    with pytest.raises(qdz.InputError, match="not a directory"):
        with lock_library(tmp_path / "file"):
            pass


def test_shards_partition_the_grid_and_parse():
    from qdz.workflows.sweep import parse_shard, shard_points

    cfg = load_sweep(SMOKE)
    parts = [shard_points(cfg, (i, 3)) for i in range(3)]
    assert parts == [{0, 3}, {1}, {2}]  # interleaved without warm starts
    cont = type(cfg)(**{**cfg.__dict__, "warm_start": "continuation"})
    assert [shard_points(cont, (i, 2)) for i in range(2)] == [{0, 1}, {2, 3}]  # contiguous
    assert parse_shard("1/4") == (1, 4) and parse_shard(None) is None
    for bad in ("4/4", "-1/4", "1", "a/b", "1/0"):
        with pytest.raises(qdz.InputError, match="I/N") as exc:
            parse_shard(bad)
        assert exc.value.key == "--shard"
    with pytest.raises(qdz.InputError, match="more shards than the grid's 4 points"):
        parse_shard("0/5", 4)


def test_merge_joins_shards_and_refuses_conflicts(tmp_path, capsys):
    """Two shards (and a resumed merge) without solving: every point arrives once, byte for byte,
    with its batch renumbered; a rerun copies nothing; a point finished twice with different
    solutions, or a library of another config, is refused before anything is written."""
    cfg = load_sweep(SMOKE)
    a, b, out = tmp_path / "a", tmp_path / "b", tmp_path / "merged"
    _fake_library(a, cfg, {0: b"z0", 2: b"z2"}, shard=(0, 2))
    _fake_library(b, cfg, {1: b"z1", 3: b"z3"}, shard=(1, 2), status="STALLED")
    assert main(["library", "merge", str(a), str(b), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "merged     2 points from" in text and "STALLED 2" in text
    assert "p0001 (frequency 2.5, clearance 0.14): STALLED, 829 iterations, worst block impact" in (
        text
    )
    man = read_manifest(out)
    assert "shard" not in man and [p["status"] for p in man["points"]] == [
        "SUCCESS",
        "STALLED",
        "SUCCESS",
        "STALLED",
    ]
    for p in man["points"]:
        src = a if p["index"] % 2 == 0 else b
        assert (out / p["path"] / Z_FILE).read_bytes() == (src / p["path"] / Z_FILE).read_bytes()
    assert [bt["source"] for bt in man["batches"]] == [str(a), str(b)]
    assert [p["batch"] for p in man["points"]] == [0, 1, 0, 1]
    before = {p["index"]: os.stat(out / p["path"] / Z_FILE).st_ino for p in man["points"]}
    assert main(["library", "merge", str(a), str(b), "--out", str(out)]) == 0
    assert "merged     0 points" in capsys.readouterr().out
    again = read_manifest(out)
    assert {p["index"]: os.stat(out / p["path"] / Z_FILE).st_ino for p in again["points"]} == before
    c = tmp_path / "c"
    _fake_library(c, cfg, {0: b"other z0"})
    manifest_before = (out / MANIFEST).read_bytes()
    assert main(["library", "merge", str(c), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "points[0]" in err and "different solutions" in err and "Traceback" not in err
    assert (out / MANIFEST).read_bytes() == manifest_before
    other = load_sweep(_config(tmp_path, "  clearance: [0.12, 0.15]", name="other.yaml"))
    d = tmp_path / "d"
    _fake_library(d, other, {0: b"z0"})
    assert main(["library", "merge", str(d), "--out", str(out)]) == 2
    assert "grid.clearance" in capsys.readouterr().err
    assert main(["library", "merge", str(a)]) == 2  # no --out
    assert "--out" in capsys.readouterr().err


def test_default_batch_size_suits_the_device(tmp_path):
    """Without a batch size in the config or on the command line: 2 lanes per CPU device, 256
    per GPU, at most the grid; an explicit value stays authoritative."""
    from qdz.workflows.sweep import default_batch_size

    assert default_batch_size("cpu", 1, 1024) == 2 and default_batch_size("cpu", 4, 1024) == 8
    assert default_batch_size("gpu", 1, 1024) == 256 and default_batch_size("gpu", 2, 100) == 100
    assert load_sweep(_smoke_copy(tmp_path, drop_batch=True)).batch_size is None
    assert load_sweep(ROOT / "configs" / "sweeps" / "frequency_clearance.yaml").batch_size is None
    assert load_sweep(SMOKE).batch_size == 4


def test_shard_equals_the_whole_sweep_and_merges_with_it(resumed, tmp_path):
    """Shard 0 of 2 of the smoke grid (points 0 and 2, interleaved) at the CPU's default batch size
    (2 lanes: the config sets none), solved into its own library: each point is its single solve,
    so bit for bit the resumed library's.  Merged with that library, the shard's points are
    finished in both places with the same solution (accepted), the others come from it."""
    cfg = load_sweep(_smoke_copy(tmp_path, drop_batch=True))
    shard = tmp_path / "shard0"
    report = run_sweep(cfg, shard, progress=False, shard=(0, 2))
    assert (report.solved, report.lanes, report.batches) == (2, 2, 1)
    man = read_manifest(shard)
    assert man["shard"] == {"index": 0, "count": 2}
    assert [p["status"] == PENDING for p in man["points"]] == [False, True, False, True]
    with pytest.raises(qdz.InputError, match="holds shard 0/2") as exc:
        run_sweep(cfg, shard, progress=False, shard=(1, 2))
    assert exc.value.key == "shard"
    ref = _arrays(resumed["lib"], resumed["man"])
    out = tmp_path / "merged"
    assert main(["library", "merge", str(shard), str(resumed["lib"]), "--out", str(out)]) == 0
    merged = read_manifest(out)
    ours = _arrays(out, merged)
    for p, q in zip(merged["points"], resumed["man"]["points"]):
        assert (p["status"], p["iterations"]) == (q["status"], q["iterations"])
        for k in ref[q["index"]]:
            np.testing.assert_array_equal(ours[p["index"]][k], ref[q["index"]][k], err_msg=k)
    # The shard's one batch, then the resumed library's two (point 1 from its first, 3 from its
    # second), renumbered.
    lib = str(resumed["lib"])
    assert [b["source"] for b in merged["batches"]] == [str(shard), lib, lib]
    assert [p["batch"] for p in merged["points"]] == [0, 1, 0, 2]


#: A sweep process's wall time bound: a cold compile of the solver on the loaded 2-core CPU takes
#: minutes (the sharded test allows 1,500 s for one), then 4 gait solves of ~10-60 s each.
SWEEP_PROCESS_S = 1500
#: How often the test looks at the library while a sweep process runs (s): short against a gait
#: solve (10 s or more), so the kill lands right after a commit with points still pending.
POLL_S = 0.2


def _sweep_cmd(cfg_file: Path, lib: Path) -> list[str]:
    """qdz sweep in batches of 1 (four commits) with the default compilation cache, so that the
    second process reuses the first's compile."""
    return [
        sys.executable,
        "-m",
        "qdz.cli",
        "sweep",
        str(cfg_file),
        "--out",
        str(lib),
        "--batch-size",
        "1",
        "--no-progress",
    ]


def _wait_for(what: str, check, proc, limit_s: float):
    import time

    t0 = time.monotonic()
    while time.monotonic() - t0 < limit_s:
        got = check()
        if got:
            return got
        if proc.poll() is not None:
            raise AssertionError(f"the sweep ended (rc {proc.returncode}) before {what}")
        time.sleep(POLL_S)
    raise AssertionError(f"no {what} within {limit_s} s")


def test_two_writers_and_a_hard_kill_lose_nothing(tmp_path):
    """Real processes: writer A sweeps the smoke grid; writer B on the same library is refused at
    once (exit 2, one line naming A's pid and host), changing nothing; A is killed hard (SIGKILL)
    right after its first commit; writer C reports A's stale lock and resumes.  Every point A
    committed is kept as it was (the same files, not rewritten, the same manifest entry), and the
    library ends complete."""
    import signal
    import socket

    from qdz.workflows.library import LOCK

    cfg_file = _smoke_copy(tmp_path)
    lib = tmp_path / "lib"
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    log = open(tmp_path / "a.log", "w")  # A's output (a pipe could fill up): closed below
    a = subprocess.Popen(_sweep_cmd(cfg_file, lib), env=env, stdout=log, stderr=log)
    try:
        holder = _wait_for(
            "lock",
            lambda: (lib / LOCK).is_file() and (lib / LOCK).read_text().strip(),
            a,
            SWEEP_PROCESS_S,
        )
        assert json.loads(holder)["pid"] == a.pid
        b = subprocess.run(
            _sweep_cmd(cfg_file, lib),
            env=env,
            capture_output=True,
            text=True,
            timeout=SWEEP_PROCESS_S,
        )
        assert b.returncode == 2, b.stderr[-2000:]
        lines = [ln for ln in b.stderr.splitlines() if ln.startswith("qdz: error")]
        assert len(lines) == 1 and "Traceback" not in b.stderr
        assert f"pid {a.pid} on host {socket.gethostname()}" in lines[0]

        def committed():
            try:
                man = read_manifest(lib)
            except qdz.InputError:
                return None
            return [p for p in man["points"] if p["status"] != PENDING] or None

        _wait_for("committed point", committed, a, SWEEP_PROCESS_S)
        a.send_signal(signal.SIGKILL)
        a.wait(timeout=60)
    finally:
        if a.poll() is None:
            a.kill()
            a.wait()
        log.close()
    assert a.returncode == -signal.SIGKILL, (tmp_path / "a.log").read_text()[-3000:]
    killed = read_manifest(lib)
    done = {p["index"]: p for p in killed["points"] if p["status"] != PENDING}
    assert 0 < len(done) < 4, "the kill must leave committed and pending points"
    files = {i: {f.name: os.stat(f) for f in (lib / p["path"]).iterdir()} for i, p in done.items()}
    assert json.loads((lib / LOCK).read_text())["pid"] == a.pid  # the stale lock
    c = subprocess.run(
        _sweep_cmd(cfg_file, lib), env=env, capture_output=True, text=True, timeout=SWEEP_PROCESS_S
    )
    assert c.returncode == 0, c.stderr[-3000:]
    assert f"stale lock of pid {a.pid}" in c.stderr
    assert f"solved     {4 - len(done)} now ({len(done)} finished before)" in c.stdout
    man = read_manifest(lib)
    assert all(p["status"] != PENDING for p in man["points"])
    for i, p in done.items():
        assert man["points"][i] == p
        for name, st in files[i].items():
            now = os.stat(lib / p["path"] / name)
            assert (now.st_ino, now.st_mtime_ns) == (st.st_ino, st.st_mtime_ns), (i, name)
    assert [b["points"] for b in man["batches"]][: len(killed["batches"])] == [
        b["points"] for b in killed["batches"]
    ]
    assert (lib / LOCK).read_text() == ""  # let go at the end
