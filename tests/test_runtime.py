"""Process-wide settings of qdz.workflows.runtime: the BLAS thread count of the CPU solves, and the
XLA compiler options of qdz's programs."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from threadpoolctl import threadpool_info, threadpool_limits

import qdz
from qdz.cli import main
from qdz.workflows.runtime import (
    BLAS_THREADS_ENV,
    blas_thread_count,
    blas_threads,
    compiler_options,
)

VISION60 = Path(__file__).resolve().parent.parent / "configs" / "robots" / "vision60.yaml"


def _blas_threads():
    """{library path: thread count} of every BLAS library loaded in this process."""
    return {i["filepath"]: i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}


def test_blas_threads_limits_and_restores(monkeypatch):
    """Inside the context every loaded BLAS library (SciPy's OpenBLAS, which XLA's LAPACK calls
    use, among them) runs one thread; after it, each has its old count again."""
    monkeypatch.delenv(BLAS_THREADS_ENV, raising=False)
    jax.block_until_ready(jnp.linalg.cholesky(jnp.eye(3)))  # XLA's LAPACK kernels are loaded
    assert _blas_threads(), "no BLAS library loaded: the limit would have nothing to act on"
    with threadpool_limits(
        limits=3, user_api="blas"
    ):  # a known count other than 1, whatever the machine
        before = _blas_threads()
        assert set(before.values()) == {3}
        with blas_threads():
            assert set(_blas_threads().values()) == {1}
            # a LAPACK call under the limit gives the right answer
            A = np.array([[4.0, 2.0], [2.0, 3.0]])
            np.testing.assert_allclose(
                np.asarray(jnp.linalg.cholesky(jnp.asarray(A))), np.linalg.cholesky(A), rtol=1e-15
            )
        assert _blas_threads() == before


def test_blas_threads_from_the_environment(monkeypatch):
    monkeypatch.setenv(BLAS_THREADS_ENV, "default")
    assert blas_thread_count() is None
    with threadpool_limits(limits=3, user_api="blas"):
        with blas_threads():
            assert set(_blas_threads().values()) == {3}, "'default' leaves the libraries alone"
    monkeypatch.setenv(BLAS_THREADS_ENV, " 2 ")
    assert blas_thread_count() == 2
    assert blas_thread_count(3) == 3, "an explicit count wins over the environment"


@pytest.mark.parametrize("value", ["0", "-1", "two", "1.5", ""])
def test_bad_blas_threads_is_refused(monkeypatch, value, capsys):
    """A bad QDZ_BLAS_THREADS: one message naming the variable and the value, exit status 2 from
    the CLI before any work."""
    monkeypatch.setenv(BLAS_THREADS_ENV, value)
    with pytest.raises(qdz.InputError, match=BLAS_THREADS_ENV) as info:
        blas_thread_count()
    assert repr(value) in str(info.value)
    assert main(["check-model", str(VISION60), "--no-cache"]) == 2
    err = capsys.readouterr().err
    assert BLAS_THREADS_ENV in err and err.count("\n") == 1


def test_bad_blas_threads_argument():
    for bad in (0, True, "x"):
        with pytest.raises(qdz.InputError, match="blas_threads"):
            blas_threads(bad)


def test_compiler_options_by_platform(monkeypatch):
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    assert compiler_options("cpu") == {"xla_disable_hlo_passes": "while-loop-invariant-code-motion"}
    assert compiler_options("gpu") is None
    # A user's own choice of disabled passes is left alone.
    monkeypatch.setenv("XLA_FLAGS", "--xla_disable_hlo_passes=dce")
    assert compiler_options("cpu") is None


def test_cpu_compiler_options_leave_the_arithmetic_unchanged(monkeypatch):
    """A while loop whose body recomputes a loop-invariant matrix product (what code motion
    would hoist) and solves with it: compiled with qdz's CPU options and with XLA's defaults,
    the results are bit for bit equal, since the disabled pass only moves operations."""
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    rng = np.random.default_rng(0)
    A = jnp.asarray(rng.standard_normal((24, 24)))
    b = jnp.asarray(rng.standard_normal(24))

    def loop(A, b):
        def body(carry):
            i, x = carry
            M = A @ A.T + 24.0 * jnp.eye(24)  # invariant in the loop
            return i + 1, x + jnp.linalg.solve(M, b - M @ x)

        return jax.lax.while_loop(lambda c: c[0] < 7, body, (0, jnp.zeros_like(b)))[1]

    lowered = jax.jit(loop).lower(A, b)
    ours, xla = lowered.compile(compiler_options("cpu")), lowered.compile()
    assert ours.as_text() != xla.as_text()  # the option reached XLA: the programs differ
    ours, xla = np.asarray(ours(A, b)), np.asarray(xla(A, b))
    assert np.array_equal(ours, xla)
    # And they are the solution: M = A A^T + 24 I is well conditioned (cond ~ 5), and seven
    # refinement steps from 0 leave only float64 rounding, far below 1e-12 relative.
    expected = np.linalg.solve(np.asarray(A) @ np.asarray(A).T + 24 * np.eye(24), np.asarray(b))
    np.testing.assert_allclose(ours, expected, rtol=1e-12, atol=0)


def test_no_cache_turns_off_the_program_cache_of_an_earlier_command(tmp_path, monkeypatch):
    """`--no-cache` keeps no exported programs even when an earlier command in the same process
    (a second ``qdz.cli.main`` call) turned the cache on."""
    import argparse

    from qdz import cli
    from qdz.workflows import runtime

    monkeypatch.setattr(runtime, "PROGRAM_DIR", tmp_path / runtime.PROGRAMS)
    cli._setup(argparse.Namespace(no_cache=True))
    assert runtime.PROGRAM_DIR is None
