"""Co-design experiment configs (qdz.workflows.codesign): the shipped one loads, bad ones are
refused with one message naming the file and key, the script exits 2 on them, and a results
directory is never overwritten."""

from __future__ import annotations

import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml
from conftest import ROOT

import qdz
from qdz.robot import params as rp
from qdz.workflows.codesign import codesign, load_codesign

SHIPPED = ROOT / "configs" / "experiments" / "codesign_vision60.yaml"


def test_the_shipped_experiment_loads(robot):
    """The shipped config read by the loader: gait paths resolved against the config's folder to
    existing specs, bounds and optimiser settings as the YAML gives them (defaults where it gives
    none), every parameter a direction of the robot's."""
    raw = yaml.safe_load(SHIPPED.read_text())
    cfg = load_codesign(SHIPPED)
    assert cfg.gaits == tuple((SHIPPED.parent / g).resolve() for g in raw["gaits"])
    assert all(g.is_file() for g in cfg.gaits)
    assert cfg.names == tuple(raw["parameters"])
    np.testing.assert_array_equal(
        np.stack([cfg.lower, cfg.upper], 1), list(raw["parameters"].values())
    )
    assert cfg.torque_weight == raw["torque_weight"]
    assert (cfg.learning_rate, cfg.steps) == (
        raw["optimizer"]["learning_rate"],
        raw["optimizer"]["steps"],
    )
    for name in cfg.names:  # a robot parameter (else InputError) that moves something
        d = rp.parameter_direction(robot, name, cfg.file)
        assert any(float(jnp.max(jnp.abs(x))) > 0 for x in jax.tree.leaves(d)), name


def _config(tmp_path, text: str):
    f = tmp_path / "exp.yaml"
    f.write_text(f"gaits: [{ROOT / 'configs' / 'paper' / 'gait4.yaml'}]\n" + text)
    return f


@pytest.mark.parametrize(
    "text, key, why",
    [
        ("parameters: {lower_leg_length: [0.01, 0.04]}\n", "parameters.lower_leg_length", "hold 0"),
        ("parameters: {lower_leg_length: 0.04}\n", "parameters.lower_leg_length", "[lower, upper]"),
        ("parameters: {}\n", "parameters", "at least one"),
        ("parameters: {trunk_com_x: [-1, 1]}\noptimizer: {lr: 1}\n", "optimizer.lr", "unknown key"),
        ("parameters: {trunk_com_x: [-1, 1]}\nseconds: -2\n", "seconds", "positive"),
        ("parameters: {trunk_com_x: [-1, 1]}\nwings: 2\n", "wings", "unknown key"),
    ],
)
def test_bad_configs_are_refused_naming_the_key(tmp_path, text, key, why):
    f = _config(tmp_path, text)
    with pytest.raises(qdz.InputError) as err:
        load_codesign(f)
    assert err.value.key == key and why in str(err.value) and str(f) in str(err.value)


def test_a_gait_that_is_missing_is_refused(tmp_path):
    f = tmp_path / "exp.yaml"
    f.write_text("gaits: [nowhere.yaml]\nparameters: {trunk_com_x: [-0.01, 0.01]}\n")
    with pytest.raises(qdz.InputError, match="gait spec not found"):
        load_codesign(f)


def test_an_unknown_robot_parameter_is_refused_before_any_solve(tmp_path):
    f = _config(tmp_path, "parameters: {wing_span: [-0.1, 0.1]}\n")
    with pytest.raises(qdz.InputError, match="not a robot parameter") as err:
        codesign(load_codesign(f), tmp_path / "out", progress=False)
    assert err.value.key == "parameters"
    assert not (tmp_path / "out").exists()


def test_results_are_not_overwritten(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "history.json").write_text("[]")
    f = _config(tmp_path, "parameters: {trunk_com_x: [-0.01, 0.01]}\n")
    with pytest.raises(qdz.InputError, match="not overwritten"):
        codesign(load_codesign(f), out, progress=False)


def test_the_script_exits_2_with_one_message(tmp_path):
    f = _config(tmp_path, "parameters: {trunk_com_x: [0.01, 0.02]}\n")
    run = subprocess.run(
        [
            sys.executable,
            str(ROOT / "scripts" / "codesign.py"),
            str(f),
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 2, run.stderr
    assert run.stderr.count("\n") == 1 and "parameters.trunk_com_x" in run.stderr
