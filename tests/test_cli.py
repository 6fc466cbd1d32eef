"""The qdz command line: help, check-model, and bad input (exit 2, one message, no traceback)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from conftest import ROOT, VISION60

from qdz.cli import build_parser, main


def test_help_lists_subcommands(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    for name in build_parser()._subparsers._group_actions[0].choices:
        assert name in out
    assert "check-model" in out


def test_bench_refuses_an_unknown_section(capsys):
    assert main(["bench", "--sections", "solvers,warp", "--no-cache"]) == 2
    err = capsys.readouterr().err
    assert "--sections" in err and "warp" in err


def test_bench_batch_stops_at_a_size_past_the_device_memory(monkeypatch, capsys):
    """A batch size whose program does not fit ends the batch curve with one line naming the
    size (an H100 at 4,096 lanes); any other runtime error is raised as it is."""
    import jax

    from qdz.workflows import bench

    def no_memory(*args, **kwargs):
        raise jax.errors.JaxRuntimeError("RESOURCE_EXHAUSTED: Out of memory allocating 43.59GiB")

    monkeypatch.setattr(bench, "batch_problem", lambda spec, lanes: (None, None, None))
    monkeypatch.setattr("qdz.workflows.pipeline.batch_program", no_memory)
    out, table = bench.bench_batch(ROOT / "configs" / "paper", "gait4", [4096, 1024], repeat=1)
    assert out == {} and "lanes" in table
    err = capsys.readouterr().err
    assert "batch 1024: out of device memory" in err and "4096" not in err

    def broken(*args, **kwargs):
        raise jax.errors.JaxRuntimeError("INTERNAL: something else")

    monkeypatch.setattr("qdz.workflows.pipeline.batch_program", broken)
    with pytest.raises(jax.errors.JaxRuntimeError, match="INTERNAL"):
        bench.bench_batch(ROOT / "configs" / "paper", "gait4", [1], repeat=1)


def test_check_model_passes_on_vision60(capsys):
    assert main(["check-model", str(VISION60), "--states", "2", "--json", "--no-cache"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["passed"] and report["robot"] == "vision60"
    names = " ".join(c["name"] for c in report["checks"])
    for piece in ("MJX vs MuJoCo C", "Proposition 1", "OL-Dyn", "impact (19)", "relabeling"):
        assert piece in names
    assert all(c["error"] <= c["tol"] for c in report["checks"])


@pytest.mark.parametrize(
    "yaml_text, expect",
    [
        ("name: x\nasset: [1, 2\n", "does not parse"),
        ("name: x\nasset: nowhere.xml\nlegs: {}\n", "asset file not found"),
        ("asset: ../x.xml\nlegs: {}\nspeed: 3\n", "key 'speed'"),
    ],
)
def test_bad_input_exits_2_with_one_message(tmp_path, capsys, yaml_text, expect):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(yaml_text)
    assert main(["check-model", str(cfg), "--no-cache"]) == 2
    err = capsys.readouterr().err
    assert str(cfg) in err and expect in err, err
    assert len(err.strip().splitlines()) == 1, err


def test_missing_config_file_from_the_shell(tmp_path):
    """The installed console script: exit status 2, the message, and no traceback."""
    missing = tmp_path / "nope.yaml"
    out = subprocess.run(
        [sys.executable, "-m", "qdz.cli", "check-model", str(missing), "--no-cache"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert out.returncode == 2, out.stderr
    assert f"{missing}: file not found" in out.stderr
    assert "Traceback" not in out.stderr and out.stdout == ""


def test_mjx_is_imported_only_when_used():
    """Importing qdz and its CLI does not import MuJoCo MJX (~0.85 s: its collision modules pull in
    trimesh and SciPy), so that a process whose solver program is read back from the cache never
    pays for it; the first use imports it, without its "Failed to import warp" line on stdout."""
    code = (
        "import sys, qdz, qdz.cli, qdz.workflows.pipeline; assert 'mujoco.mjx' not in sys.modules; "
        "from qdz.robot._mjx import mjx; mjx.put_model; assert 'mujoco.mjx' in sys.modules"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout == ""
