"""Process-wide JAX settings, applied at entry points (the CLI, scripts, tests), never on import."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

#: Environment variable naming the compilation-cache directory; set it to an empty string or
#: "off" to disable the cache.
CACHE_ENV = "QDZ_CACHE_DIR"


def enable_float64() -> None:
    """Turn on float64 in JAX (``jax_enable_x64``).  qdz's physics needs it."""
    import jax

    jax.config.update("jax_enable_x64", True)


#: Environment variable giving the number of BLAS threads for qdz's solves on the CPU (see
#: :func:`blas_threads`): a positive integer, or "default" to leave the BLAS library's own choice.
BLAS_THREADS_ENV = "QDZ_BLAS_THREADS"


def blas_thread_count(n: int | str | None = None) -> int | None:
    """The BLAS thread count :func:`blas_threads` applies: ``n``, else ``$QDZ_BLAS_THREADS``, else
    1; None for "default" (leave the library's own).  Anything else raises
    :class:`~qdz.errors.InputError` naming the value (the CLI checks it before any work)."""
    raw = os.environ.get(BLAS_THREADS_ENV, "1") if n is None else n
    if isinstance(raw, str) and raw.strip().lower() == "default":
        return None
    text = str(raw).strip()
    if not isinstance(raw, bool) and text.isdigit() and int(text) >= 1:
        return int(text)
    from qdz.errors import InputError

    where = f"environment variable {BLAS_THREADS_ENV}" if n is None else "blas_threads"
    raise InputError(None, None, raw, f"{where} must be a positive integer or 'default'")


def blas_threads(n: int | str | None = None):
    """A context manager that runs the BLAS and LAPACK kernels of qdz's compiled solves with
    :func:`blas_thread_count` threads (default 1), restoring the previous counts after.

    On the CPU, XLA calls LAPACK (the solver's Cholesky factorizations and triangular solves) from
    its own threads, in the OpenBLAS that SciPy ships, which by default starts one thread per
    core.  The gait NLP's systems are small (a 253 x 253 dense remainder for the 11-node
    decomposed gait), so OpenBLAS's threads mostly spin against XLA's: on 2 cores one thread cut
    gait 1's solve by a third and gait 4's by a fifth (docs/decisions.md#blas-threads).  A fixed
    count also fixes the kernels' rounding, which otherwise depends on the machine's core count.
    ``"default"`` (or ``QDZ_BLAS_THREADS=default``) changes nothing.  The limit is applied by
    threadpoolctl to every BLAS library loaded in the process (while the context is open); it does
    not touch XLA's own thread pool, the GPU, or IPOPT's linear solver.
    """
    count = blas_thread_count(n)
    if count is None:
        return contextlib.nullcontext()
    # threadpoolctl limits only the BLAS libraries already loaded when the context opens, and XLA's
    # CPU LAPACK kernels load SciPy's OpenBLAS on first use: loaded here, the first solve of a
    # process runs at the same thread count (and rounding) as every later one.  Without it the
    # first sweep of a process ran OpenBLAS at 2 threads and later ones at 1 (gait 4 at 2.5 Hz,
    # 0.12 m: 134 iterations in the first sweep, 144 in later ones and in qdz solve).
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=count, user_api="blas")


#: XLA passes qdz turns off when it compiles its programs for the CPU (:func:`compiler_options`).
#: While-loop-invariant code motion hoists what a loop body does not change out of the loop and
#: carries it in the loop's state.  On the solver's program (one ``while_loop`` of 40,000 HLO
#: instructions) it cost 10.9 of 72 s of XLA's compile and made no iteration faster: without it
#: the compile took 58 s instead of 72, gaits 1-4 solved 0.95-0.99x as long (in-process A/B, 8
#: rounds) and every iterate was bit for bit the same (docs/decisions.md#cpu-licm-off).  Code motion
#: moves operations without changing them, so the arithmetic cannot differ.
CPU_DISABLED_PASSES = ("while-loop-invariant-code-motion",)


def compiler_options(platform: str) -> dict[str, str] | None:
    """XLA compiler options for qdz's compiled programs on ``platform`` ('cpu', 'gpu', ...):
    on the CPU, :data:`CPU_DISABLED_PASSES` turned off; None (XLA's defaults) elsewhere, and
    wherever ``$XLA_FLAGS`` already chooses the disabled passes (the user's choice is kept)."""
    if platform != "cpu" or "xla_disable_hlo_passes" in os.environ.get("XLA_FLAGS", ""):
        return None
    return {"xla_disable_hlo_passes": ",".join(CPU_DISABLED_PASSES)}


def default_cache_dir() -> Path | None:
    """``$QDZ_CACHE_DIR`` if set (None if empty or 'off'), else ``~/.cache/qdz/jax``."""
    value = os.environ.get(CACHE_ENV)
    if value is not None:
        return (
            None if value.strip().lower() in ("", "off", "none", "0") else Path(value).expanduser()
        )
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "qdz" / "jax"


def enable_compilation_cache(path: str | os.PathLike | None = None) -> Path | None:
    """Turn on JAX's persistent compilation cache in ``path`` (default :func:`default_cache_dir`).

    Compiled XLA programs are reused across processes, which removes most of the compile time of
    a second run.  Returns the directory used, or None when disabled.
    """
    import jax

    cache = Path(path).expanduser() if path is not None else default_cache_dir()
    if cache is None:
        return None
    cache.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(cache))
    # Kept: programs that take 0.1 s or more to compile (the solver, the guess's two affine maps at
    # 0.23-0.25 s each; docs/decisions.md#compilation-cache), not single eager operations (~0.01 s).
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.1)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    global PROGRAM_DIR
    PROGRAM_DIR = cache / PROGRAMS
    return cache


#: Subdirectory of the compilation cache holding qdz's exported solver programs (see
#: :mod:`qdz.workflows.pipeline`): JAX's cache skips XLA's compile but not tracing and lowering,
#: which take 10 to 30 s for the gait solver; an exported program skips those too
#: (docs/decisions.md#program-cache).
PROGRAMS = "qdz-programs"
#: Where exported programs are kept; None (the default, and with the cache off) keeps none.
PROGRAM_DIR: Path | None = None


def disable_program_cache() -> None:
    """Keep and read no exported programs (``--no-cache``), also after an earlier
    :func:`enable_compilation_cache` in the same process (a second ``qdz.cli.main`` call)."""
    global PROGRAM_DIR
    PROGRAM_DIR = None
