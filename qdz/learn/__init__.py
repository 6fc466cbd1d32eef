"""Learned starts: a network from a gait spec to its NLP solution, trained on a gait library.

``qdz learn LIB --out MODEL_DIR`` trains it (:mod:`qdz.learn.train`) on the library's converged
points (:mod:`qdz.learn.data`) and writes a model directory (:mod:`qdz.learn.store`);
:func:`learned_start` gives the start z of a spec for a solve, :func:`learned_warm_starts` z with
the predicted multipliers and penalty (a warm start, where the library stored multipliers),
``qdz predict`` the predicted gait itself.  Importing this package imports flax and optax;
``import qdz`` does not import it.
"""

from qdz.learn.store import (
    LearnedModel,
    OutsideRangeWarning,
    is_model_dir,
    learned_start,
    learned_starts,
    learned_warm_starts,
    load_model,
    save_model,
)

__all__ = [
    "LearnedModel",
    "OutsideRangeWarning",
    "is_model_dir",
    "learned_start",
    "learned_starts",
    "learned_warm_starts",
    "load_model",
    "save_model",
]
