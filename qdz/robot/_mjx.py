"""MJX, imported on first use and without its start-up noise.

``mujoco.mjx`` prints "Failed to import warp" to stdout when the optional MuJoCo Warp backend is
absent; qdz uses the JAX backend only, so that line is swallowed here (stdout must stay clean for
``--json`` output).  The import itself (~0.85 s: its collision modules pull in trimesh and SciPy)
waits until an MJX function or model is first needed: a process that reads its solver program
back from the cache and composes the gait in NumPy never traces MJX, and saves that time.
"""

import contextlib
import importlib
import io


class _LazyMJX:
    """Stands for the ``mujoco.mjx`` module; the first attribute read imports it."""

    _module = None

    def __getattr__(self, name):
        if _LazyMJX._module is None:
            with contextlib.redirect_stdout(io.StringIO()):
                _LazyMJX._module = importlib.import_module("mujoco.mjx")
        return getattr(_LazyMJX._module, name)


mjx = _LazyMJX()

__all__ = ["mjx"]
