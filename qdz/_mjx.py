"""Import MJX without its start-up noise.

``mujoco.mjx`` prints "Failed to import warp" to stdout when the optional MuJoCo Warp backend is
absent; qdz uses the JAX backend only, so that line is swallowed here (stdout must stay clean for
``--json`` output).
"""

import contextlib
import io

with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx  # noqa: E402

__all__ = ["mjx"]
