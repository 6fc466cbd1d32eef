"""Process-wide JAX settings, applied at entry points (the CLI, scripts, tests), never on import."""

from __future__ import annotations

import os
from pathlib import Path

#: Environment variable naming the compilation-cache directory; set it to an empty string or
#: "off" to disable the cache.
CACHE_ENV = "QDZ_CACHE_DIR"


def enable_float64() -> None:
    """Turn on float64 in JAX (``jax_enable_x64``).  qdz's physics needs it."""
    import jax

    jax.config.update("jax_enable_x64", True)


def default_cache_dir() -> Path | None:
    """``$QDZ_CACHE_DIR`` if set (None if empty or 'off'), else ``~/.cache/qdz/jax``."""
    value = os.environ.get(CACHE_ENV)
    if value is not None:
        return None if value.strip().lower() in ("", "off", "none", "0") else Path(value).expanduser()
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
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    global PROGRAM_DIR
    PROGRAM_DIR = cache / PROGRAMS
    return cache


#: Subdirectory of the compilation cache holding qdz's exported solver programs (see
#: :mod:`qdz.pipeline`): JAX's cache skips XLA's compile but not tracing and lowering, which take
#: 20 to 30 s for the gait solver; an exported program skips those too.
PROGRAMS = "qdz-programs"
#: Where exported programs are kept; None (the default, and with the cache off) keeps none.
PROGRAM_DIR: Path | None = None
