"""qdz: rapid quadruped gait generation by exact decomposition into two bipeds.

Implements, in JAX and MuJoCo MJX, Ma & Ames, "From Bipedal Walking to Quadrupedal Locomotion:
Full-Body Dynamics Decomposition for Rapid Gait Generation" (ICRA 2020).

qdz computes in float64; call :func:`enable_float64` (the CLI does) before building dynamics.
"""

from __future__ import annotations

__version__ = "0.1.0"

from qdz import _compat
from qdz.config import RobotConfig, load_robot_config, load_yaml
from qdz.errors import InputError
from qdz.gait.files import Gait, compose, load_gait, save_gait
from qdz.gait.guess import initial_guess
from qdz.gait.nlp import GaitNLP, Variables
from qdz.gait.spec import GaitParams, GaitSpec, load_spec
from qdz.robot.model import Mechanism, Robot, load_robot
from qdz.sim.replay import Replay, replay
from qdz.sim.validation import Validation, validate
from qdz.workflows.pipeline import GaitSolution, solve_spec, write_solution
from qdz.workflows.runtime import enable_compilation_cache, enable_float64
from qdz.workflows.sweep import SweepConfig, load_sweep, replay_library, run_sweep

__all__ = [
    "Gait",
    "GaitNLP",
    "GaitParams",
    "GaitSpec",
    "InputError",
    "Mechanism",
    "Replay",
    "Robot",
    "RobotConfig",
    "GaitSolution",
    "SweepConfig",
    "Validation",
    "Variables",
    "__version__",
    "compose",
    "enable_compilation_cache",
    "enable_float64",
    "initial_guess",
    "load_gait",
    "load_robot",
    "load_robot_config",
    "load_spec",
    "load_sweep",
    "load_yaml",
    "replay",
    "replay_library",
    "run_sweep",
    "save_gait",
    "solve_spec",
    "validate",
    "write_solution",
]


def __getattr__(name: str):
    # ``qdz.Solution`` is the deprecated name of GaitSolution; the pipeline's alias warns.
    if name == "Solution":
        from qdz.workflows import pipeline

        return pipeline.Solution
    raise AttributeError(f"module 'qdz' has no attribute {name!r}")


# Old flat module paths (qdz.nlp, qdz.pipeline, ...) import with a DeprecationWarning.
_compat.install()
