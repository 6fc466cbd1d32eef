"""Learned starts (qdz.learn): training on a synthetic library, the model directory's round trip
and refusals, and a learned start of a real small gait that converges."""

from __future__ import annotations

import dataclasses
import json
import types
import warnings

import numpy as np
import pytest
from conftest import ROOT

from qdz.errors import InputError
from qdz.learn.data import FEATURES, Basis, Dataset, read_library, spec_features, spec_matrix
from qdz.learn.model import MLP
from qdz.learn.store import (
    META,
    WEIGHTS,
    OutsideRangeWarning,
    learned_start,
    load_model,
    save_model,
)
from qdz.learn.train import TrainConfig, predict_z, train
from qdz.workflows.library import MULTIPLIERS_FILE

#: A short, fast training run of the synthetic library (~2 s of CPU).
QUICK = TrainConfig(hidden=(32, 32), steps=1500, eval_every=50, patience=1500, seed=3)
#: The synthetic library's loss must fall at least this much from its first evaluation (after 50
#: steps): measured 1.2e-2 -> 1.0e-5 over 3,000 steps; 1e-1 fails for a loop that does not learn.
LOSS_DROP = 1e-1
#: The synthetic z is smooth in the spec; 1,500 steps predict held-out points to ~1e-2 of z's
#: spread (measured 1.1e-2); 0.1 fails for a network that returns the mean (error ~1).
SYNTH_RTOL = 0.1
ROBOT_INFO = {"name": "fake", "config": "robot.yaml", "asset_sha256": "ab" * 32}
NLP_INFO = {"formulation": "decomposed", "nodes": 5, "bezier_degree": 5, "variables": 48}


def _synthetic(n=6) -> Dataset:
    """An n x n grid over (step duration, clearance) whose z (48,) is smooth in both, with
    constant entries (like the library's fixed ones)."""
    g = np.array([(i, j) for i in range(n) for j in range(n)])
    T, c = 0.18 + 0.01 * g[:, 0], 0.10 + 0.01 * g[:, 1]
    f = np.tile([0.0, 0.0, 0.0, 0.0, 0.0, 50.0, 0.6, 0.118, 0.0, 1e-7, 1e-7], (len(g), 1))
    f[:, 0] = f[:, 1] = T
    f[:, 2] = f[:, 3] = c
    t = np.linspace(0.0, 1.0, 40)
    z = np.concatenate([np.sin(np.outer(10 * T, t)) + 5 * np.outer(c, t), np.ones((len(g), 8))], 1)
    return Dataset(f, z, g, (n, n), {"robot": ROBOT_INFO, "nlp": NLP_INFO, "library": "synth"})


@pytest.fixture(scope="module")
def synth():
    data = _synthetic()
    return data, train(data, QUICK)


@pytest.fixture()
def model_dir(synth, tmp_path):
    return save_model(synth[1], tmp_path / "model")


def _fakes(sha=ROBOT_INFO["asset_sha256"], **nlp):
    n = {**NLP_INFO, **nlp}
    robot = types.SimpleNamespace(asset_hash=sha, config=types.SimpleNamespace(asset="a.xml"))
    return robot, types.SimpleNamespace(
        formulation=types.SimpleNamespace(name=n["formulation"]),
        n_nodes=n["nodes"],
        degree=n["bezier_degree"],
        layout=types.SimpleNamespace(size=n["variables"]),
        robot=robot,
    )


def _library_info(robot, nlp) -> dict:
    """A dataset's robot and NLP description, as a library's manifest gives them."""
    return {
        "robot": {"name": robot.name, "config": "-", "asset_sha256": robot.asset_hash},
        "nlp": {
            "formulation": nlp.formulation.name,
            "nodes": nlp.n_nodes,
            "bezier_degree": nlp.degree,
            "variables": nlp.layout.size,
        },
    }


def test_basis_reconstructs_the_library():
    data = _synthetic()
    b = Basis.fit(data.z)
    # float64 SVD of a 36 x 48 matrix of values ~1: reconstruction within 1e-12 of z's size, far
    # above round-off (~1e-15) and far below the dropped variance's 1e-5.
    np.testing.assert_allclose(b.z(b.coords(data.z)), data.z, atol=1e-12)
    assert 1 <= b.sigma.size < 10


def test_training_loss_falls_and_held_out_points_are_predicted(synth):
    data, tr = synth
    h = tr.history
    assert h["train"][-1] < LOSS_DROP * h["train"][0]
    assert h["validation"][-1] < LOSS_DROP * h["validation"][0]
    assert 0 < tr.validation.sum() < len(data.z)
    assert tr.metrics["relative_rms"] < SYNTH_RTOL


def test_the_seed_reproduces_the_model(synth):
    data, tr = synth
    again = train(data, QUICK)
    other = train(data, TrainConfig(**{**QUICK.__dict__, "seed": 4}))
    same = lambda a, b: all(  # noqa: E731
        np.array_equal(x, y) for x, y in zip(_leaves(a.params), _leaves(b.params))
    )
    assert same(tr, again) and np.array_equal(tr.validation, again.validation)
    assert not same(tr, other)


def _leaves(params):
    import jax

    return [np.asarray(x) for x in jax.tree.leaves(params)]


def test_model_directory_round_trip(synth, model_dir):
    data, tr = synth
    m = load_model(model_dir)
    meta = json.loads((model_dir / META).read_text())
    assert meta["robot"] == ROBOT_INFO and meta["nlp"] == NLP_INFO
    assert meta["features"]["names"] == list(FEATURES)
    assert meta["validation"]["relative_rms"] == tr.metrics["relative_rms"]
    assert (model_dir / "loss.png").stat().st_size > 0
    want = predict_z(tr.params, QUICK.hidden, tr.normaliser, tr.basis, data.features)
    got = m.predict(data.features)
    assert got.dtype == np.float64
    np.testing.assert_array_equal(got, want)
    robot, nlp = _fakes()
    m.check(robot, nlp)


@pytest.mark.parametrize(
    "fakes, key",
    [
        (_fakes(sha="cd" * 32), "robot.asset_sha256"),
        (_fakes(formulation="full"), "nlp.formulation"),
        (_fakes(nodes=7), "nlp.nodes"),
        (_fakes(bezier_degree=4), "nlp.bezier_degree"),
        (_fakes(variables=49), "nlp.variables"),
    ],
)
def test_another_robot_or_nlp_is_refused(model_dir, fakes, key):
    robot, nlp = fakes
    with pytest.raises(InputError, match=f"key '{key}'"):
        load_model(model_dir).check(robot, nlp)


def _flip_byte(d):
    blob = bytearray((d / WEIGHTS).read_bytes())
    blob[len(blob) // 2] ^= 0xFF
    (d / WEIGHTS).write_bytes(bytes(blob))


def _garbage_with_its_hash(d):
    import hashlib

    blob = b"\xc1 not msgpack"
    (d / WEIGHTS).write_bytes(blob)
    meta = json.loads((d / META).read_text())
    meta["weights"]["sha256"] = hashlib.sha256(blob).hexdigest()
    (d / META).write_text(json.dumps(meta))


def _edit_meta(d, **changes):
    meta = json.loads((d / META).read_text())
    for k, v in changes.items():
        if "__" in k:
            section, key = k.split("__")
            meta[section][key] = v
        else:
            meta[k] = v
    (d / META).write_text(json.dumps(meta))


@pytest.mark.parametrize(
    "damage, match",
    [
        (lambda d: (d / WEIGHTS).unlink(), "missing"),
        (lambda d: (d / META).unlink(), "missing"),
        (_flip_byte, "damaged: its sha256"),
        (lambda d: (d / META).write_text("{ not json"), "not valid JSON"),
        (lambda d: (d / META).write_text("{}"), "key 'format'"),
        (lambda d: _edit_meta(d, version=1), "must be qdz-learned-start 2 or 3"),
        (lambda d: _edit_meta(d, nlp__multipliers=[3]), "key 'nlp.multipliers'"),
        (lambda d: _edit_meta(d, nlp__multipliers=[3, 4]), "key 'mean'"),
        (_garbage_with_its_hash, "damaged"),
        (lambda d: _edit_meta(d, nlp__variables=47), "key 'mean'"),
        (lambda d: _edit_meta(d, network__outputs=99), "key 'components'"),
    ],
)
def test_a_damaged_model_directory_is_refused(model_dir, damage, match):
    damage(model_dir)
    with pytest.raises(InputError, match=match):
        load_model(model_dir)


def test_outside_the_trained_range_warns(synth, model_dir):
    data, _ = synth
    robot, nlp = _fakes()
    spec = types.SimpleNamespace(
        name="s", **dict(zip(FEATURES, data.features[7])), resolved_stance_width=lambda r: 0.118
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        learned_start(model_dir, spec, nlp)
    spec.clearance_min = spec.clearance_max = 0.5
    with pytest.warns(OutsideRangeWarning, match="clearance_min 0.5"):
        learned_start(model_dir, spec, nlp)


def _fake_library(root, data: Dataset, multipliers: bool = False):
    """A library directory as qdz sweep writes one, for the synthetic data (with
    ``multipliers``, each point's multipliers.npz and final penalty too)."""
    points = []
    for i, (f, z, g) in enumerate(zip(data.features, data.z, data.grid_index)):
        rel = f"gaits/p{i:04d}"
        (root / rel).mkdir(parents=True)
        spec = dict(zip(FEATURES, f.tolist()))
        meta = {"robot": ROBOT_INFO, "nlp": {**NLP_INFO, "equalities": 1}, "spec": spec}
        (root / rel / "gait.json").write_text(json.dumps(meta))
        np.save(root / rel / "z.npy", z, allow_pickle=False)
        status = "SUCCESS" if i != 5 else "MAX_ITER"
        point = {"index": i, "grid_index": g.tolist(), "status": status, "path": rel}
        if multipliers:
            eq, ineq = _synthetic_multipliers(f)
            np.savez(root / rel / MULTIPLIERS_FILE, eq=eq, ineq=ineq)
            point["penalty"] = 10.0 ** (3 + i % 3)  # 1e3, 1e4, 1e5: the median is 1e4
        points.append(point)
    man = {"format": "qdz-gait-library", "identity": {}, "identity_sha256": "", "points": points}
    man["axes"] = {"frequency": [0] * data.shape[0], "clearance": [0] * data.shape[1]}
    (root / "manifest.json").write_text(json.dumps(man))


def test_library_reading_and_the_learn_command(tmp_path):
    from qdz.cli import main

    data = _synthetic()
    _fake_library(tmp_path / "lib", data)
    read = read_library(tmp_path / "lib")
    keep = np.arange(len(data.z)) != 5  # the point that did not converge is left out
    np.testing.assert_array_equal(read.z, data.z[keep])
    np.testing.assert_array_equal(read.features, data.features[keep])
    assert read.info["nlp"] == NLP_INFO and read.shape == (6, 6)
    cfg = tmp_path / "learn.yaml"
    cfg.write_text("hidden: [16]\nsteps: 200\neval_every: 50\n")
    out = tmp_path / "model"
    args = ["learn", str(tmp_path / "lib"), "--out", str(out), "--config", str(cfg)]
    assert main(args + ["--no-progress"]) == 0
    assert load_model(out).meta["network"]["hidden"] == [16]
    assert main(args + ["--no-progress"]) == 2  # exists, no --force
    cfg.write_text("hidden: [0]\n")
    assert main(args + ["--force"]) == 2


#: The synthetic multipliers' sizes: m_e equalities, m_i + 2 n inequalities and bounds.
SYNTH_MULTIPLIERS = (6, 10)


def _synthetic_multipliers(f) -> tuple[np.ndarray, np.ndarray]:
    """(eq (6,), ineq (10,)) smooth in the step duration f[0] and clearance f[2]; the
    inequality ones >= 0 like a solver's, four of them always 0 (inactive rows)."""
    T, c = f[0], f[2]
    eq = np.array([np.sin(20 * T + k) + 10 * c * k for k in range(SYNTH_MULTIPLIERS[0])])
    ineq = np.concatenate([np.exp(5 * T + c * np.arange(6)), np.zeros(4)])
    return eq, ineq


def test_multipliers_are_read_learned_and_given_as_a_warm_start(tmp_path):
    """A library with multipliers: read with them, a model trained on z and multipliers alike
    (each block's error below SYNTH_RTOL), written as format 3, and its warm start: the predicted
    multipliers (the inequality ones >= 0), the library's median penalty raised to the floor,
    the warm first inner tolerance; ``start`` still gives z alone."""
    from qdz.solver.types import WARM_OMEGA
    from qdz.workflows.tangent_starts import PENALTY_FLOOR

    data = _synthetic()
    _fake_library(tmp_path / "lib", data, multipliers=True)
    lib = read_library(tmp_path / "lib")
    n = len(data.z) - 1  # point 5 did not converge
    m_e, m_i = SYNTH_MULTIPLIERS
    assert lib.multipliers.shape == (n, m_e + m_i) and lib.blocks == (48, m_e + m_i)
    assert lib.info["nlp"]["multipliers"] == [m_e, m_i]
    np.testing.assert_array_equal(
        lib.multipliers[0], np.concatenate(_synthetic_multipliers(lib.features[0]))
    )
    tr = train(lib, QUICK)
    assert tr.metrics["relative_rms"] < SYNTH_RTOL
    assert tr.metrics["multipliers_relative_rms"] < SYNTH_RTOL
    model = load_model(save_model(tr, tmp_path / "m"))
    assert model.meta["version"] == 3 and model.multiplier_sizes == (m_e, m_i)
    assert model.meta["training"]["penalty"] == 1e4
    specs = [_spec_like(f"s{i}", lib.features[i]) for i in range(3)]
    z, warm = model.warm_starts(specs)
    assert z.shape == (3, 48) and warm.lam.shape == (3, m_e) and warm.nu.shape == (3, m_i)
    assert np.all(warm.nu >= 0.0)
    np.testing.assert_array_equal(warm.mu, [max(1e4, PENALTY_FLOOR)] * 3)
    np.testing.assert_array_equal(warm.omega, [WARM_OMEGA] * 3)
    np.testing.assert_array_equal(model.starts(specs), z)
    assert model.start(specs[0]).shape == (48,)


def test_a_library_with_a_point_without_multipliers_learns_z_alone(tmp_path):
    data = _synthetic()
    _fake_library(tmp_path / "lib", data, multipliers=True)
    (tmp_path / "lib" / "gaits" / "p0003" / MULTIPLIERS_FILE).unlink()
    lib = read_library(tmp_path / "lib")
    assert lib.multipliers is None and "multipliers" not in lib.info["nlp"]
    assert lib.blocks == (48,)


def test_a_damaged_multipliers_file_is_refused(tmp_path):
    data = _synthetic()
    _fake_library(tmp_path / "lib", data, multipliers=True)
    bad = tmp_path / "lib" / "gaits" / "p0002" / MULTIPLIERS_FILE
    np.savez(bad, eq=np.array([np.nan]), ineq=np.zeros(2))
    with pytest.raises(InputError, match="p0002.*not two finite vectors"):
        read_library(tmp_path / "lib")
    bad.write_bytes(b"not an npz")
    with pytest.raises(InputError, match="p0002.*not readable"):
        read_library(tmp_path / "lib")


def test_a_format_2_model_still_loads_and_starts_cold(synth, model_dir):
    """Models written before the multipliers (format 2: z alone) load and give no warm start."""
    data, _ = synth
    _edit_meta(model_dir, version=2)
    model = load_model(model_dir)
    z, warm = model.warm_starts([_spec_like("s", data.features[0])])
    assert warm is None and z.shape == (1, 48)


def test_blocks_carry_equal_variance_in_the_basis():
    """With two blocks of 40 and 400 varying entries, each carries half of the scaled variance
    (the loss weighs z and its multipliers alike); the basis still reconstructs exactly (1e-12:
    float64 SVD round-off, as in test_basis_reconstructs_the_library)."""
    rng = np.random.default_rng(0)
    y = rng.normal(size=(30, 3)) @ rng.normal(size=(3, 440))
    b = Basis.fit(y, blocks=(40, 400))
    x = (y - b.mean) / b.scale
    np.testing.assert_allclose([np.sum(x[:, :40] ** 2), np.sum(x[:, 40:] ** 2)], [30.0, 30.0])
    np.testing.assert_allclose(b.z(b.coords(y)), y, atol=1e-12)


def test_a_library_without_the_swing_and_tangential_weights_reads_them_as_0(tmp_path):
    """Libraries solved before the cost's swing and tangential terms lack them in gait.json."""
    from qdz.learn.data import ABSENT

    data = _synthetic()
    _fake_library(tmp_path / "lib", data)
    old = tmp_path / "lib" / "gaits" / "p0000" / "gait.json"
    meta = json.loads(old.read_text())
    for key in ABSENT:
        del meta["spec"][key]
    old.write_text(json.dumps(meta))
    read = read_library(tmp_path / "lib")
    cols = [FEATURES.index(k) for k in ABSENT]
    np.testing.assert_array_equal(read.features[0, cols], [0.0, 0.0])
    assert np.all(read.features[1:, cols] == 1e-7)  # the synthetic library's weights


def test_predict_refuses_a_damaged_model(model_dir, tmp_path, capsys):
    from qdz.cli import main

    _flip_byte(model_dir)
    spec = ROOT / "configs" / "paper" / "gait4.yaml"
    assert main(["predict", str(model_dir), str(spec), "--out", str(tmp_path / "g")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "damaged" in err[0]


def test_solve_init_from_a_model_directory_reads_the_model(model_dir, tmp_path, capsys):
    """`qdz solve --init-from` takes a model directory as well as a gait directory: a damaged
    model is refused as such (one line, exit 2) before anything is solved or written."""
    from qdz.cli import main

    _flip_byte(model_dir)
    spec = ROOT / "configs" / "paper" / "gait4.yaml"
    out = tmp_path / "g"
    args = ["solve", str(spec), "--out", str(out), "--init-from", str(model_dir), "--no-cache"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "damaged" in err[0] and not out.exists()


# --------------------------------------------------------------------------------------------
# A real learned start: the 5-node gait 1 (tests/test_implicit.py's small gait)
# --------------------------------------------------------------------------------------------
SMALL_K = 5
#: The torque regulariser of the small gaits (as in tests/test_implicit.py).
SMALL_WEIGHT = 1e-6
#: Library clearances (m) around gait 1's 0.11, which is held out and solved from the model.
SMALL_CLEARANCES = (0.10, 0.12)


def test_a_learned_start_converges_in_fewer_iterations_than_the_guess(robot, tmp_path):
    from qdz.gait.spec import load_spec
    from qdz.workflows.pipeline import nlp_for, solve_spec

    base = load_spec(ROOT / "configs" / "paper" / "gait1.yaml").replace(
        nodes=SMALL_K, torque_weight=SMALL_WEIGHT
    )
    nlp = nlp_for(base, robot)
    sols = [
        solve_spec(base.replace(clearance_min=c, clearance_max=c), robot=robot)
        for c in SMALL_CLEARANCES
    ]
    assert all(s.converged for s in sols)
    info = _library_info(robot, nlp)
    data = Dataset(
        np.stack([spec_features(s.spec, robot) for s in sols]),
        np.stack([s.z for s in sols]),
        np.array([[0], [1]]),
        (2,),
        info,
    )
    model = save_model(train(data, TrainConfig(hidden=(16,), steps=300, seed=0)), tmp_path / "m")
    z0 = learned_start(model, base, nlp, robot)
    assert z0.dtype == np.float64 and z0.shape == (nlp.layout.size,)
    learned = solve_spec(base, robot=robot, z0=z0)
    guess = solve_spec(base, robot=robot)
    assert learned.converged and guess.converged
    assert learned.iterations < guess.iterations, (learned.iterations, guess.iterations)


# --------------------------------------------------------------------------------------------
# Batched inference: one compiled program, rows independent of the batch
# --------------------------------------------------------------------------------------------
#: The basis product runs in float32 (qdz.learn.model.network_z): against a float64 reference the
#: z differs by float32 rounding of the scaled z (~6e-8 a term, ~1e-6 summed over the basis);
#: 1e-5 of z's spread is above that and five decades below the network's own error (1e-2).
FLOAT32_BASIS_RTOL = 1e-5


def _spec_like(name, f):
    return types.SimpleNamespace(name=name, **dict(zip(FEATURES, f)))


def test_batched_starts_equal_single_starts_and_the_float64_reference(synth, model_dir):
    data, tr = synth
    m = load_model(model_dir)
    specs = [_spec_like(f"s{i}", f) for i, f in enumerate(data.features)]
    np.testing.assert_array_equal(spec_matrix(specs), np.stack([spec_features(s) for s in specs]))
    batch = m.starts(specs)
    assert batch.shape == data.z.shape and batch.dtype == np.float64
    # A row's start does not depend on the batch around it (to the bit): a sweep's library is
    # then the same whatever its batch size or shards (which are out of its identity).
    for i in (0, 7, len(specs) - 1):
        np.testing.assert_array_equal(m.starts([specs[i]])[0], batch[i])
    np.testing.assert_array_equal(m.starts(specs[3:10]), batch[3:10])
    x = tr.normaliser(data.features).astype(np.float32)
    net = MLP(QUICK.hidden, int(tr.basis.sigma.size))
    ref = tr.basis.z(np.asarray(net.apply(tr.params, x), np.float64))  # the basis in float64
    spread = np.abs((data.z - tr.basis.mean) / tr.basis.scale).max()
    assert np.max(np.abs(batch - ref) / tr.basis.scale) < FLOAT32_BASIS_RTOL * spread


def test_a_batch_outside_the_range_warns_once(synth, model_dir):
    data, _ = synth
    m = load_model(model_dir)
    specs = [_spec_like(f"s{i}", f) for i, f in enumerate(data.features)]
    for s in specs[:5]:
        s.clearance_min = s.clearance_max = 0.5
    with pytest.warns(OutsideRangeWarning) as rec:
        m.starts(specs)
    assert len(rec) == 1
    assert "5 of 36 specs" in str(rec[0].message) and "and 2 more" in str(rec[0].message)


# --------------------------------------------------------------------------------------------
# warm_start: learned in sweep configs
# --------------------------------------------------------------------------------------------
def _sweep_config(tmp_path, body: str, name="s.yaml", base=None):
    base = base or (ROOT / "configs" / "paper" / "gait4.yaml")
    f = tmp_path / name
    f.write_text(f"base: {base}\ngrid:\n  clearance: [0.12, 0.13]\n" + body)
    return f


def _real_model(synth, robot, tmp_path, name="real", seed=None, nodes=11):
    """The synthetic model relabelled for the Vision 60's asset and an NLP of ``nodes`` nodes
    (the 11-node decomposed NLP has 721 variables: the basis is padded to them)."""
    data = synth[0]
    from qdz.gait.spec import load_spec
    from qdz.workflows.pipeline import nlp_for

    spec = load_spec(ROOT / "configs" / "paper" / "gait4.yaml").replace(nodes=nodes)
    nlp = nlp_for(spec, robot)
    size = nlp.layout.size
    z = np.concatenate([data.z, np.zeros((len(data.z), size - data.z.shape[1]))], 1)
    info = {**_library_info(robot, nlp), "library": "synth"}
    cfg = QUICK if seed is None else TrainConfig(**{**QUICK.__dict__, "seed": seed})
    d = Dataset(data.features, z, data.grid_index, data.shape, info)
    return save_model(train(d, dataclasses.replace(cfg, steps=100, patience=100)), tmp_path / name)


def test_a_learned_sweep_config_reads_its_model(synth, robot, tmp_path):
    from qdz.workflows.sweep import load_sweep, shard_points

    model = _real_model(synth, robot, tmp_path)
    cfg = load_sweep(_sweep_config(tmp_path, "warm_start: learned\nmodel: real\n"))
    assert cfg.model == tmp_path / "real"
    ident = cfg.identity()
    sha = json.loads((model / META).read_text())["weights"]["sha256"]
    assert ident["model"] == {"weights_sha256": sha}
    # Every point's start is its own: the batch size and the shard count are not in the identity,
    # and shards interleave as without warm starts.
    assert "batch_size" not in ident and "shards" not in ident
    wide = dataclasses.replace(cfg, axes=(("clearance", tuple(0.1 + 0.01 * np.arange(6))),))
    assert shard_points(wide, (1, 3)) == {1, 4}


@pytest.mark.parametrize(
    "body, match",
    [
        ("warm_start: learned\n", "needs a model directory"),
        ("warm_start: learned\nmodel: nowhere\n", "value 'nowhere': .*nowhere: not found"),
        ("warm_start: learned\nmodel: [1]\n", "a path to a model directory"),
        ("warm_start: none\nmodel: real\n", "applies only with warm_start: learned"),
        ("warm_start: learned\nmodel: fake\n", "another robot asset"),
        ("warm_start: learned\nmodel: nodes5\n", "key 'nlp.nodes'"),
        ("warm_start: learned\nmodel: damaged\n", "damaged: its sha256"),
        ("warm_start: learned\nmodel: gait\n", "gait.json|not a model directory|missing"),
    ],
)
def test_a_learned_sweep_config_refuses_a_bad_model(synth, robot, tmp_path, body, match):
    """Each refusal is one InputError on the sweep config's `model` key, before any compute."""
    from qdz.workflows.sweep import load_sweep

    save_model(synth[1], tmp_path / "fake")  # the synthetic robot's asset sha256
    if "nodes5" in body:
        _real_model(synth, robot, tmp_path, name="nodes5", nodes=5)
    if "damaged" in body:
        _flip_byte(_real_model(synth, robot, tmp_path, name="damaged"))
    if "real" in body:
        _real_model(synth, robot, tmp_path)
    (tmp_path / "gait").mkdir()
    (tmp_path / "gait" / "gait.json").write_text("{}")
    f = _sweep_config(tmp_path, body)
    with pytest.raises(InputError, match=match) as exc:
        load_sweep(f)
    assert exc.value.file == str(f) and exc.value.key == "model"


def test_the_sweep_command_refuses_a_bad_model_and_writes_nothing(synth, tmp_path, capsys):
    from qdz.cli import main

    save_model(synth[1], tmp_path / "fake")
    f = _sweep_config(tmp_path, "warm_start: learned\nmodel: fake\n")
    out = tmp_path / "lib"
    assert main(["sweep", str(f), "--out", str(out), "--no-progress", "--no-cache"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "key 'model'" in err[0] and "another robot asset" in err[0]
    assert not out.exists()


def test_a_library_made_with_one_model_is_not_resumed_with_another(synth, robot, tmp_path):
    from qdz.workflows.sweep import load_sweep, open_library

    _real_model(synth, robot, tmp_path, name="a")
    _real_model(synth, robot, tmp_path, name="b", seed=4)
    cfg_a = load_sweep(_sweep_config(tmp_path, "warm_start: learned\nmodel: a\n", "a.yaml"))
    cfg_b = load_sweep(_sweep_config(tmp_path, "warm_start: learned\nmodel: b\n", "b.yaml"))
    open_library(tmp_path / "lib", cfg_a)
    open_library(tmp_path / "lib", cfg_a)  # the same model resumes
    with pytest.raises(InputError, match="key 'model.weights_sha256'.*different sweep config"):
        open_library(tmp_path / "lib", cfg_b)
    # The same weights under another directory name resume: the identity is the weights' hash.
    import shutil

    shutil.copytree(tmp_path / "a", tmp_path / "a2")
    cfg_a2 = load_sweep(_sweep_config(tmp_path, "warm_start: learned\nmodel: a2\n", "a2.yaml"))
    open_library(tmp_path / "lib", cfg_a2)


def test_a_learned_sweep_starts_each_point_from_the_model(robot, tmp_path):
    """A tiny real library (the 5-node gait 1 at clearances 0.10, 0.11, 0.12, from the guess), a
    model trained on its outer two points, and the unseen 0.11 swept with warm_start: learned:
    it converges in fewer iterations than from the guess, and the library records the model's
    weights.  The guess library stores each point's multipliers, so the model predicts them too
    and the learned point starts warm (docs/decisions.md#learned-multipliers); ``qdz solve
    --init-from`` the model starts the same solve (a mapped lane is the single solve, bit for
    bit), so it takes the same iterations.  Batches of one lane: one compiled program serves both
    sweeps, and no lane is a padding copy."""
    from qdz.cli import main
    from qdz.learn.data import read_library
    from qdz.workflows.sweep import load_sweep, read_manifest, run_sweep

    base = tmp_path / "small.yaml"
    base.write_text(
        f"robot: {ROOT / 'configs' / 'robots' / 'vision60.yaml'}\nnodes: {SMALL_K}\n"
        f"frequency: 2.5\nclearance: 0.11\ntorque_weight: {SMALL_WEIGHT:.1e}\n"
    )
    guess_cfg = tmp_path / "guess.yaml"
    guess_cfg.write_text(f"base: {base}\ngrid:\n  clearance: [0.10, 0.11, 0.12]\nbatch_size: 1\n")
    run_sweep(load_sweep(guess_cfg), tmp_path / "guess", progress=False)
    guess = read_manifest(tmp_path / "guess")["points"]
    assert all(p["status"] == "SUCCESS" for p in guess)
    data = read_library(tmp_path / "guess")
    outer = data.grid_index[:, 0] != 1
    outer_data = dataclasses.replace(
        data,
        features=data.features[outer],
        z=data.z[outer],
        grid_index=np.array([[0], [1]]),
        shape=(2,),
        multipliers=data.multipliers[outer],
        penalty=data.penalty[outer],
    )
    model = save_model(train(outer_data, TrainConfig(hidden=(16,), steps=300)), tmp_path / "m")
    learned_cfg = tmp_path / "learned.yaml"
    learned_cfg.write_text(
        f"base: {base}\ngrid:\n  clearance: [0.11]\nbatch_size: 1\nwarm_start: learned\nmodel: m\n"
    )
    run_sweep(load_sweep(learned_cfg), tmp_path / "learned", progress=False)
    man = read_manifest(tmp_path / "learned")
    sha = json.loads((model / META).read_text())["weights"]["sha256"]
    assert man["identity"]["model"] == {"weights_sha256": sha}
    assert load_model(model).multiplier_sizes == tuple(data.info["nlp"]["multipliers"])
    (learned,) = man["points"]
    assert learned["status"] == "SUCCESS"
    assert learned["iterations"] < guess[1]["iterations"], (learned, guess[1])
    out = tmp_path / "solved"
    args = ["solve", str(base), "--out", str(out), "--init-from", str(model), "--no-cache"]
    assert main(args) == 0
    assert (
        json.loads((out / "gait.json").read_text())["solver"]["iterations"] == learned["iterations"]
    )
