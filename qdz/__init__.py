"""qdz: rapid quadruped gait generation by exact decomposition into two bipeds.

Implements, in JAX and MuJoCo MJX, Ma & Ames, "From Bipedal Walking to Quadrupedal Locomotion:
Full-Body Dynamics Decomposition for Rapid Gait Generation" (ICRA 2020).

qdz computes in float64; call :func:`enable_float64` (the CLI does) before building dynamics.
"""

from __future__ import annotations

__version__ = "0.1.0"

from .config import RobotConfig, load_robot_config, load_yaml
from .errors import InputError
from .gait import Gait, compose, load_gait, save_gait
from .guess import initial_guess
from .model import Mechanism, Robot, load_robot
from .nlp import GaitNLP, Variables
from .pipeline import Solution, solve_spec, write_solution
from .simulation import Replay, replay
from .runtime import enable_compilation_cache, enable_float64
from .spec import GaitParams, GaitSpec, load_spec
from .sweep import SweepConfig, load_sweep, replay_library, run_sweep
from .validation import Validation, validate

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
    "Solution",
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
