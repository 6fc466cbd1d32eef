"""Old module paths (``qdz.nlp``, ``qdz.pipeline``, ...) of the flat layout, kept importable.

qdz's modules live in folders by stage (``qdz.robot``, ``qdz.gait``, ``qdz.solver``, ``qdz.sim``,
``qdz.workflows``; docs/design.md).  Importing a module by its old flat path still works and warns
once with a :class:`DeprecationWarning` naming the new path; the module object is the new one, so
``qdz.nlp is qdz.gait.nlp``.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

#: Old flat module name -> its module in the stage layout.
MOVED = {
    "model": "qdz.robot.model",
    "dynamics": "qdz.robot.dynamics",
    "decomposition": "qdz.robot.decomposition",
    "checks": "qdz.robot.reference",
    "spec": "qdz.gait.spec",
    "bezier": "qdz.gait.bezier",
    "collocation": "qdz.gait.collocation",
    "nlp": "qdz.gait.nlp",
    "guess": "qdz.gait.guess",
    "gait": "qdz.gait.files",
    "simulation": "qdz.sim.replay",
    "validation": "qdz.sim.validation",
    "plots": "qdz.sim.plots",
    "elimination": "qdz.solver.elimination",
    "lanes": "qdz.solver.lanes",
    "ipopt": "qdz.solver.ipopt",
    "pipeline": "qdz.workflows.pipeline",
    "sweep": "qdz.workflows.sweep",
    "reproduce": "qdz.workflows.reproduce",
    "bench": "qdz.workflows.bench",
    "runtime": "qdz.workflows.runtime",
}


class _Alias(importlib.abc.Loader):
    def __init__(self, target: str):
        self.target = target

    def create_module(self, spec):
        return importlib.import_module(self.target)

    def exec_module(self, module):
        pass


class _MovedFinder(importlib.abc.MetaPathFinder):
    """Finds ``qdz.<old>`` for the names in :data:`MOVED` and hands back the new module."""

    def find_spec(self, fullname, path=None, target=None):
        prefix, _, leaf = fullname.partition(".")
        if prefix != "qdz" or leaf not in MOVED:
            return None
        new = MOVED[leaf]
        warnings.warn(f"{fullname} is deprecated: import {new}", DeprecationWarning, stacklevel=3)
        return importlib.util.spec_from_loader(fullname, _Alias(new))


def install() -> None:
    """Put the finder on ``sys.meta_path`` once."""
    if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
        sys.meta_path.append(_MovedFinder())
