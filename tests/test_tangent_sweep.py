"""Tangent starts of a sweep (``warm_start: tangent``, :mod:`qdz.workflows.tangent_starts`): the
seed lattice, the shards of whole blocks, the config's checks, and a 3 x 3 sweep whose seed is
solved as from the guess and whose other points start from the seed's tangent prediction."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

import qdz
from qdz.workflows.batching import batched_solve
from qdz.workflows.sweep import (
    Z_FILE,
    _plan,
    load_sweep,
    read_manifest,
    run_sweep,
    shard_points,
    shard_points_of,
)
from qdz.workflows.tangent_starts import DEFAULT_TANGENT_STRIDE, TangentStarts, block_of, seed_of

ROOT = Path(__file__).resolve().parent.parent
GAIT4 = ROOT / "configs" / "paper" / "gait4.yaml"
ROBOT = ROOT / "configs" / "robots" / "vision60.yaml"


def _gait4_k5(tmp_path: Path) -> Path:
    """Gait 4 on K = 5 nodes (its 11 compile for twice as long; the starts' bookkeeping and the
    tangent's algebra do not depend on the node count)."""
    text = GAIT4.read_text()
    assert "nodes: 11" in text and "robot: ../robots/vision60.yaml" in text
    base = tmp_path / "gait4_k5.yaml"
    base.write_text(
        text.replace("nodes: 11", "nodes: 5").replace(
            "robot: ../robots/vision60.yaml", f"robot: {ROBOT}"
        )
    )
    return base


def _config(tmp_path: Path, grid: str, extra: str, base: Path = GAIT4) -> Path:
    f = tmp_path / "tangent.yaml"
    f.write_text(f"base: {base}\ngrid:\n{grid}\n{extra}")
    return f


def test_each_point_has_the_middle_of_its_block_as_seed():
    """Blocks of ``stride`` points along each axis, the last one shorter; the seed of a block is
    its middle point (the lower middle of an even block), and every point is within stride // 2
    grid steps of its seed along each axis."""
    shape = (7, 5)
    seeds = seed_of(shape, 3)
    grid = np.stack(np.unravel_index(np.arange(35), shape), axis=-1)
    rows = {0: 1, 1: 1, 2: 1, 3: 4, 4: 4, 5: 4, 6: 6}  # blocks 0-2, 3-5, 6
    cols = {0: 1, 1: 1, 2: 1, 3: 3, 4: 3}  # blocks 0-2, 3-4 (lower middle of 3, 4)
    for i, (r, c) in enumerate(grid):
        assert tuple(grid[seeds[i]]) == (rows[r], cols[c]), (r, c)
    assert np.all(np.abs(grid[seeds] - grid) <= 3 // 2)
    assert np.all(seeds[seeds] == seeds)  # a seed is its own seed
    blocks = block_of(shape, 3)
    assert len(set(blocks.tolist())) == 3 * 2
    for b in set(blocks.tolist()):  # one seed a block
        assert len(set(seeds[blocks == b].tolist())) == 1


def test_config_checks(tmp_path):
    """seed_stride applies to tangent starts, defaults to DEFAULT_TANGENT_STRIDE and is part of
    the identity; the batch size is not (a point's start depends on its seed alone); pool lanes
    are planned (each lane starts from its point's own warm start, qdz.solver.solve_pool)."""
    cfg = load_sweep(_config(tmp_path, "  clearance: [0.12, 0.13]", "warm_start: tangent\n"))
    assert cfg.seed_stride == DEFAULT_TANGENT_STRIDE
    ident = cfg.identity()
    assert ident["seed_stride"] == DEFAULT_TANGENT_STRIDE and "batch_size" not in ident
    cfg = load_sweep(
        _config(tmp_path, "  clearance: [0.12, 0.13]", "warm_start: tangent\nseed_stride: 2\n")
    )
    assert cfg.identity()["seed_stride"] == 2
    with pytest.raises(qdz.InputError, match="at least 1") as exc:
        load_sweep(
            _config(tmp_path, "  clearance: [0.12]", "warm_start: tangent\nseed_stride: 0\n")
        )
    assert exc.value.key == "seed_stride"
    run = _plan(cfg, tmp_path / "lib", 4, "pool", 1, None, None, False)
    assert (run.mode, run.B, run.pool_lanes) == ("pool", 4, 1)
    assert not (tmp_path / "lib").exists()


def test_warm_max_iter_checks(tmp_path):
    """warm_max_iter: a positive int, only with tangent starts, in the identity when given (not
    without: older libraries stay valid), and planned with pool lanes only; every refusal is one
    InputError naming the config file, the key and the value."""
    grid = "  clearance: [0.12, 0.13]"
    cfg = load_sweep(_config(tmp_path, grid, "warm_start: tangent\nwarm_max_iter: 200\n"))
    assert cfg.warm_max_iter == 200 and cfg.identity()["warm_max_iter"] == 200
    plain = load_sweep(_config(tmp_path, grid, "warm_start: tangent\n"))
    assert plain.warm_max_iter is None and "warm_max_iter" not in plain.identity()
    cfg_file = tmp_path / "tangent.yaml"
    for extra, value, problem in (
        ("warm_start: tangent\nwarm_max_iter: 0\n", 0, "at least 1"),
        ("warm_start: tangent\nwarm_max_iter: -3\n", -3, "at least 1"),
        ("warm_start: tangent\nwarm_max_iter: 2.5\n", 2.5, "an integer"),
        ("warm_start: tangent\nwarm_max_iter: true\n", True, "an integer"),
        ("warm_start: tangent\nwarm_max_iter: many\n", "many", "an integer"),
        ("warm_start: continuation\nwarm_max_iter: 200\n", 200, "only with warm_start: tangent"),
        ("warm_max_iter: 200\n", 200, "only with warm_start: tangent"),
    ):
        with pytest.raises(qdz.InputError, match=problem) as exc:
            load_sweep(_config(tmp_path, grid, extra))
        assert (exc.value.file, exc.value.key, exc.value.value) == (
            str(cfg_file),
            "warm_max_iter",
            value,
        ), extra
    cfg = load_sweep(_config(tmp_path, grid, "warm_start: tangent\nwarm_max_iter: 200\n"))
    run = _plan(cfg, tmp_path / "lib", 4, "pool", 1, None, None, False)
    assert (run.mode, run.cfg.warm_max_iter) == ("pool", 200)
    for lanes in ("vmap", "map"):
        with pytest.raises(qdz.InputError, match="only to pool lanes") as exc:
            _plan(cfg, tmp_path / "lib", 4, lanes, 1, None, None, False)
        assert (exc.value.file, exc.value.key, exc.value.value) == (
            str(cfg_file),
            "warm_max_iter",
            200,
        )
    assert not (tmp_path / "lib").exists()
    for mode in ("vmap", "map"):  # the library's batched solve refuses it too
        with pytest.raises(ValueError, match="only to pool lanes"):
            batched_solve(None, True, mode, warm=True, warm_max_iter=200)


def test_shards_hold_whole_blocks(tmp_path):
    """With tangent starts, shard I of N holds every N-th block from the I-th: the shards
    partition the grid, and a point's seed is in its shard.  A shard library's manifest gives
    the same points back (``qdz library merge`` reads them from it)."""
    f = _config(
        tmp_path,
        "  frequency: {start: 2.0, stop: 3.0, num: 8}\n  clearance: {start: 0.08, stop: 0.16,"
        " num: 7}",
        "warm_start: tangent\nseed_stride: 3\n",
    )
    cfg = load_sweep(f)
    seeds = seed_of(cfg.shape, 3)
    parts = [shard_points(cfg, (i, 4)) for i in range(4)]
    assert sorted(j for part in parts for j in part) == list(range(cfg.size))
    for part in parts:
        assert part and all(int(seeds[j]) in part for j in part)
    man = {
        "points": [None] * cfg.size,
        "identity": cfg.identity(),
        "shard": {"index": 2, "count": 4},
    }
    assert shard_points_of(man) == parts[2]


@pytest.fixture(scope="module")
def tangent_library(tmp_path_factory):
    """The 3 x 3 grid around gait 4 (K = 5) with one seed, its centre, swept by tangent starts."""
    tmp = tmp_path_factory.mktemp("tangent")
    f = _config(
        tmp,
        "  frequency: [2.5, 2.6, 2.7]\n  clearance: [0.12, 0.13, 0.14]",
        "warm_start: tangent\nseed_stride: 3\n",
        base=_gait4_k5(tmp),
    )
    cfg = load_sweep(f)
    lib = tmp / "lib"
    compiled_on = []  # the threads TangentStarts.compile ran on (recorded, not changed)
    compile_programs = TangentStarts.compile

    def recorded(self, z, p):
        compiled_on.append(threading.current_thread().name)
        return compile_programs(self, z, p)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(TangentStarts, "compile", recorded)
        report = run_sweep(cfg, lib, progress=False)
    return cfg, lib, report, compiled_on


def test_the_tangent_programs_are_compiled_once_beside_the_seed(tangent_library):
    """The sweep compiles the KKT analysis and the tangent on a thread of its own while the seed
    solves (:meth:`TangentStarts.compile`, at the first other point's guess); the starts then
    find both compiled: each program holds one compiled version, where a start that missed the
    thread's (another device, dtype or weak type) would have compiled a second."""
    from qdz.workflows.pipeline import nlp_for
    from qdz.workflows.tangent_starts import _PROGRAMS

    cfg, _, report, compiled_on = tangent_library
    assert report.converged == 9
    assert len(compiled_on) == 1 and compiled_on[0].startswith("qdz-tangent"), compiled_on
    _, analyse, along = _PROGRAMS[id(nlp_for(cfg.base))]
    assert (analyse._cache_size(), along._cache_size()) == (1, 1)


def test_the_seed_is_solved_cold_and_the_others_start_from_its_tangent(tangent_library):
    """The seed (the centre) is solved first, from qdz's guess and cold (a NaN-penalty warm
    start: test_solver shows it is the cold solve to the bit).  Every other point converges
    from the seed's tangent prediction, which lies nearer its solution than the seed's z does
    (first order beats zeroth), and the corners take fewer iterations than from the guess (the
    reason for tangent starts; on this grid 6-26 iterations against 70-98).  The sweep's own
    compiled program solves the comparisons, its cold lanes from the guess."""
    import jax
    import jax.numpy as jnp

    from qdz.gait.guess import initial_guess
    from qdz.solver import WarmStart
    from qdz.workflows.pipeline import batch_program, nlp_for
    from qdz.workflows.runtime import blas_threads

    cfg, lib, report, _ = tangent_library
    man = read_manifest(lib)
    assert report.converged == 9 and report.failed == 0
    points = man["points"]
    assert points[4]["batch"] == 0 and all(p["batch"] > 0 for i, p in enumerate(points) if i != 4)
    specs = [cfg.spec_at(p["params"]) for p in points]
    nlp = nlp_for(specs[0])
    zs = [np.load(lib / p["path"] / Z_FILE, allow_pickle=False) for p in points]
    guess = [
        np.asarray(nlp.layout.ravel(initial_guess(nlp, s.params(), s.standing_height)))
        for s in specs
    ]
    options = cfg.base.options()
    starts = TangentStarts(nlp)
    p_seed = specs[4].params()
    for i in (0, 1, 2, 3, 5, 6, 7, 8):
        z_pred, warm = starts.start(4, zs[4], p_seed, points[4]["penalty"], specs[i].params())
        assert np.isfinite(float(warm.mu))
        gap_pred = np.linalg.norm(z_pred - zs[i])
        gap_seed = np.linalg.norm(zs[4] - zs[i])
        assert gap_pred < gap_seed, (i, gap_pred, gap_seed)

    def cold_solves(lanes):
        params = jax.tree.map(lambda *a: jnp.stack(a), *[specs[i].params() for i in lanes])
        z0 = jnp.asarray(np.stack([guess[i] for i in lanes]))
        cold = WarmStart.cold(warm.lam.size, warm.nu.size)
        cold = jax.tree.map(lambda a: jnp.stack([a] * len(lanes)), cold)
        program, compile_s = batch_program(nlp, z0, params, options, lanes="map", warm=cold)
        assert compile_s == 0.0  # the sweep's own program
        with blas_threads():  # as run_sweep runs it: rounding depends on the thread count
            return jax.device_get(program(z0, params, options, warm=cold))

    seed = cold_solves([4, 0])
    np.testing.assert_array_equal(zs[4], seed.z[0])
    assert points[4]["iterations"] == int(seed.iterations[0])
    corners = cold_solves([0, 8])
    from_guess = int(np.sum(corners.iterations))
    tangent = points[0]["iterations"] + points[8]["iterations"]
    assert tangent < from_guess, (tangent, from_guess)


def test_qdz_solve_predict_starts_from_a_library_gaits_tangent(tangent_library, tmp_path, capsys):
    """``qdz solve SPEC --init-from LIB/gaits/p0004 --predict`` (the seed's gait) starts the spec
    from the seed's tangent with the multipliers of its KKT analysis and its library's penalty:
    :func:`start_from_gait` is, to the bit, the start the sweep gave the grid point
    (:meth:`TangentStarts.start` from the manifest's seed), and the solve from it converges in
    fewer iterations than the same spec from qdz's guess (the sweep's own program, cold).  (The
    gait is not the library's to the bit: the single solve's program rounds otherwise than the
    batch's mapped lanes, and the flat cost carries that to ~1e-3 in q.)  --predict without
    --init-from, from a gait without its z.npy, or from a gait of other nodes: exit 2 with one
    message naming the option; an unreadable or wrongly sized z.npy: one message naming the
    file; nothing written."""
    import json
    import shutil

    import jax
    import jax.numpy as jnp

    from qdz.cli import main
    from qdz.gait.files import JSON
    from qdz.gait.guess import initial_guess
    from qdz.gait.spec import load_spec
    from qdz.workflows.pipeline import batch_program, nlp_for
    from qdz.workflows.runtime import blas_threads
    from qdz.workflows.sweep import MANIFEST
    from qdz.workflows.tangent_starts import PENALTY_FLOOR, start_from_gait

    cfg, lib, _, _ = tangent_library
    points = read_manifest(lib)["points"]
    assert points[0]["params"] == {"frequency": 2.5, "clearance": 0.12}
    text = Path(cfg.base.file).read_text()
    assert "frequency: 2.6 " in text and "clearance: 0.13 " in text
    spec_file = tmp_path / "p0.yaml"
    spec_file.write_text(
        text.replace("frequency: 2.6 ", "frequency: 2.5 ").replace(
            "clearance: 0.13 ", "clearance: 0.12 "
        )
    )
    spec = load_spec(spec_file)
    nlp = nlp_for(spec)
    seed_dir = lib / points[4]["path"]
    z0, warm = start_from_gait(seed_dir, spec, nlp)
    z_seed = np.load(seed_dir / Z_FILE, allow_pickle=False)
    p_seed = cfg.spec_at(points[4]["params"]).params()
    z_sweep, warm_sweep = TangentStarts(nlp).start(
        4, z_seed, p_seed, points[4]["penalty"], cfg.spec_at(points[0]["params"]).params()
    )
    np.testing.assert_array_equal(z0, z_sweep)
    for a, b in zip(jax.tree.leaves(warm), jax.tree.leaves(warm_sweep)):
        np.testing.assert_array_equal(a, b)
    # The seed ended below PENALTY_FLOOR, so both starts hold the floor: a library recording a
    # penalty above it shows that the start reads the gait's own from its manifest.
    assert points[4]["penalty"] < PENALTY_FLOOR
    fake = tmp_path / "fake"
    shutil.copytree(seed_dir, fake / points[4]["path"])
    man = json.loads((lib / MANIFEST).read_text())
    man["points"][4]["penalty"] = 1e3 * PENALTY_FLOOR
    (fake / MANIFEST).write_text(json.dumps(man))
    _, warm_recorded = start_from_gait(fake / points[4]["path"], spec, nlp)
    assert float(warm_recorded.mu) == 1e3 * PENALTY_FLOOR

    out = tmp_path / "out"
    args = ["solve", str(spec_file), "--init-from", str(seed_dir), "--predict", "--out", str(out)]
    assert main(args) == 0
    predicted = json.loads((out / JSON).read_text())["solver"]["iterations"]
    params = jax.tree.map(lambda *a: jnp.stack(a), *[spec.params()] * 2)
    guess = nlp.layout.ravel(initial_guess(nlp, spec.params(), spec.standing_height))
    z_guess = jnp.stack([jnp.asarray(guess)] * 2)
    cold = jax.tree.map(lambda a: jnp.stack([a] * 2), nlp.cold_warm_start())
    options = cfg.base.options()
    program, compile_s = batch_program(nlp, z_guess, params, options, lanes="map", warm=cold)
    assert compile_s == 0.0  # the sweep's own program
    with blas_threads():
        from_guess = int(jax.device_get(program(z_guess, params, options, warm=cold)).iterations[0])
    assert predicted < from_guess, (predicted, from_guess)

    bare = tmp_path / "bare"  # the seed's gait without its solver variables
    shutil.copytree(seed_dir, bare)
    (bare / Z_FILE).unlink()
    k7 = tmp_path / "k7.yaml"
    k7.write_text(spec_file.read_text().replace("nodes: 5", "nodes: 7"))
    for refused, key in (
        (["solve", str(spec_file), "--predict"], "--predict"),
        (["solve", str(spec_file), "--init-from", str(bare), "--predict"], "--init-from"),
        (["solve", str(k7), "--init-from", str(seed_dir), "--predict"], "--init-from"),
    ):
        target = tmp_path / "refused"
        capsys.readouterr()
        assert main([*refused, "--out", str(target)]) == 2, refused
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"key '{key}'" in err[0], (refused, err)
        assert not target.exists()
    for damaged in (b"not an array", None):  # z.npy unreadable, then of the wrong size
        if damaged is None:
            np.save(bare / Z_FILE, np.zeros(3))
        else:
            (bare / Z_FILE).write_bytes(damaged)
        capsys.readouterr()
        refused = ["solve", str(spec_file), "--init-from", str(bare), "--predict"]
        assert main([*refused, "--out", str(tmp_path / "refused")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and str(bare / Z_FILE) in err[0], err
        assert not (tmp_path / "refused").exists()
