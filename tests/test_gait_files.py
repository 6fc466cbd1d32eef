"""Gait directories: round trip, atomic refusal to overwrite, and bad input refused with exit 2.

These tests build a gait from a hand-made (not solved) trajectory: they check the file format and
the error paths, not the physics (tests/test_reproduce.py solves and validates a real gait)."""

from __future__ import annotations

import json

import jax.numpy as jnp
import numpy as np
import pytest

from qdz.cli import main
from qdz.errors import InputError
from qdz.gait import bezier
from qdz.gait.files import ARRAYS, JSON, NPZ, Gait, bezier_values, load_gait, save_gait

#: NumPy and JAX evaluate the same Bernstein sums in a different order: equal to round-off.
BEZIER_TOL = 1e-13


def _gait(robot, K=5) -> Gait:
    rng = np.random.default_rng(0)
    T = 0.2
    alpha = rng.normal(size=(12, 6))
    meta = {
        "qdz_version": "test",
        "joint_names": list(robot.joint_names),
        "actuator_names": list(robot.actuator_names),
        "robot": {
            "name": robot.name,
            "config": str(robot.config.file),
            "asset": str(robot.config.asset),
            "asset_sha256": robot.asset_hash,
        },
        "spec": {"name": "hand-made", "friction": 0.6},
    }
    return Gait(
        t=np.linspace(0, T, K),
        q=rng.normal(size=(K, 18)),
        dq=rng.normal(size=(K, 18)),
        ddq=rng.normal(size=(K, 18)),
        u=rng.normal(size=(K, 12)),
        grf=rng.normal(size=(K, 4, 3)),
        stance=np.array([False, True, True, False]),
        dq_post=rng.normal(size=18),
        impulse=rng.normal(size=(4, 3)),
        bezier=alpha,
        joint_relabel=np.asarray(robot.joint_relabel),
        metadata=meta,
    )


def test_round_trip(tmp_path, robot):
    g = _gait(robot)
    save_gait(tmp_path / "g", g)
    back = load_gait(tmp_path / "g")
    for k in ARRAYS:
        np.testing.assert_array_equal(getattr(back, k), getattr(g, k), err_msg=k)
    assert back.metadata == g.metadata
    assert sorted(p.name for p in (tmp_path / "g").iterdir()) == [JSON, NPZ]
    assert [p.name for p in tmp_path.iterdir()] == ["g"], "no temporary directory is left behind"


def test_existing_directory_is_refused_unless_forced(tmp_path, robot):
    g = _gait(robot)
    save_gait(tmp_path / "g", g)
    with pytest.raises(InputError, match="already exists"):
        save_gait(tmp_path / "g", g.replace(u=g.u + 1.0))
    np.testing.assert_array_equal(load_gait(tmp_path / "g").u, g.u)
    save_gait(tmp_path / "g", g.replace(u=g.u + 1.0), force=True)
    np.testing.assert_array_equal(load_gait(tmp_path / "g").u, g.u + 1.0)


def test_bad_gait_is_refused_before_writing(tmp_path, robot):
    g = _gait(robot)
    with pytest.raises(InputError, match="non-finite"):
        save_gait(tmp_path / "g", g.replace(q=np.where(np.arange(18) == 3, np.nan, g.q)))
    assert not (tmp_path / "g").exists() and list(tmp_path.iterdir()) == []


def test_numpy_bezier_matches_jax():
    rng = np.random.default_rng(1)
    alpha = rng.normal(size=(12, 6))
    s = np.linspace(0, 1, 7)
    b, db = bezier_values(alpha, s)
    jb, jdb, _ = bezier.evaluate_with_derivatives(jnp.asarray(alpha), jnp.asarray(s))
    np.testing.assert_allclose(b, np.asarray(jb).T, atol=BEZIER_TOL)
    np.testing.assert_allclose(db, np.asarray(jdb).T, atol=BEZIER_TOL)


def test_reference_relabels_every_other_step(robot):
    g = _gait(robot)
    T = g.period
    b0, db0 = bezier_values(g.bezier, 0.3)
    ref, dref = g.reference(np.array([0.3 * T, 1.3 * T, 2.3 * T]))
    np.testing.assert_allclose(ref[0], b0, atol=BEZIER_TOL)
    np.testing.assert_allclose(ref[1], g.joint_relabel @ b0, atol=BEZIER_TOL)
    np.testing.assert_allclose(ref[2], b0, atol=BEZIER_TOL)
    np.testing.assert_allclose(dref[1], g.joint_relabel @ db0 / T, atol=BEZIER_TOL)


def _corrupt(path, **arrays):
    with np.load(path / NPZ, allow_pickle=False) as data:
        content = {k: data[k] for k in data.files}
    for k, v in arrays.items():
        if v is None:
            content.pop(k)
        else:
            content[k] = v
    np.savez(path / NPZ, **content)


BAD = [
    ("missing npz", lambda d: (d / NPZ).unlink(), "gait.npz: missing"),
    ("missing json", lambda d: (d / JSON).unlink(), "gait.json: missing"),
    ("missing key", lambda d: _corrupt(d, u=None), "key 'u': missing array"),
    ("wrong shape", lambda d: _corrupt(d, q=np.zeros((5, 17))), "key 'q'"),
    ("inconsistent nodes", lambda d: _corrupt(d, u=np.zeros((4, 12))), "key 'u'"),
    ("non-finite", lambda d: _corrupt(d, dq_post=np.full(18, np.inf)), "non-finite"),
    (
        "pickled object",
        lambda d: _corrupt(d, t=np.array([None, 1, 2, 3, 4], dtype=object)),
        "without pickle",
    ),
    ("bad json", lambda d: (d / JSON).write_text("{nope"), "not valid JSON"),
    (
        "json key",
        lambda d: (d / JSON).write_text(json.dumps({"qdz_version": "x"})),
        "key 'joint_names': missing",
    ),
    ("not a directory", lambda d: None, "not found"),
]


@pytest.mark.parametrize("label, damage, expect", BAD, ids=[b[0] for b in BAD])
@pytest.mark.parametrize("command", ["validate", "replay"])
def test_bad_gait_directory_exits_2(tmp_path, robot, capsys, label, damage, expect, command):
    d = tmp_path / "g"
    save_gait(d, _gait(robot))
    target = d
    if label == "not a directory":
        target = tmp_path / "nowhere"
    else:
        damage(d)
    args = [command, str(target)] + (
        ["--seconds", "0.1", "--no-plots"] if command == "replay" else []
    )
    assert main(args) == 2
    err = capsys.readouterr().err
    assert expect in err and len(err.strip().splitlines()) == 1, err
