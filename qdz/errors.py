"""The one exception type that qdz raises for bad user input.

Every message names the file, the key (a dotted path into the YAML or a field of the model) and the
offending value, so that one line tells the user what to fix.  The CLI prints it without a
traceback and exits with status 2.
"""

from __future__ import annotations

import os
from typing import Any


class InputError(ValueError):
    """Bad user input: a config file, an asset, or a gait directory.

    Attributes:
      file: the file at fault (a path), or None when there is none.
      key: dotted key inside it (``legs.FL.toe``), or None.
      value: the offending value, or None.
      problem: what is wrong, in words.
    """

    def __init__(self, file: str | os.PathLike | None, key: str | None, value: Any, problem: str):
        self.file = None if file is None else os.fspath(file)
        self.key = key
        self.value = value
        self.problem = problem
        parts = []
        if self.file is not None:
            parts.append(self.file)
        if key is not None:
            parts.append(f"key '{key}'")
        if value is not None:
            parts.append(f"value {_short(value)}")
        super().__init__(": ".join(parts + [problem]) if parts else problem)


def _short(value: Any, limit: int = 120) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
