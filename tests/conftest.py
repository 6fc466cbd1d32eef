"""Shared fixtures.  float64 is enabled here, at the test entry point, never on import of qdz."""

from __future__ import annotations

import os
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

jax.config.update("jax_enable_x64", True)

ROOT = Path(__file__).resolve().parent.parent
#: One persistent JAX compilation cache for the test runs (QDZ_TEST_JAX_CACHE overrides the
#: directory; an empty value turns it off).  Most of the suite's time is XLA compiling, and tests
#: build the same programs again (a new NLP object or closure traces anew but lowers to the same
#: HLO), which the cache serves instead of XLA; a second run starts from the first's programs.
#: Programs of 0.5 s or more are kept: the gait programs compile in 1 to 80 s, eager operations in
#: ~0.01 s.  The cache is keyed by the HLO, the compiler options and the jax version, so it cannot
#: serve a program other than the one asked for.
TEST_JAX_CACHE = os.environ.get("QDZ_TEST_JAX_CACHE", str(ROOT / ".pytest_cache" / "jax"))
if TEST_JAX_CACHE:
    jax.config.update("jax_compilation_cache_dir", TEST_JAX_CACHE)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)

import qdz  # noqa: E402
from qdz.robot import decomposition as dc  # noqa: E402
from qdz.robot import dynamics as dyn  # noqa: E402
from qdz.robot.reference import random_states  # noqa: E402

VISION60 = ROOT / "configs" / "robots" / "vision60.yaml"
#: Random states per comparison with MuJoCo C (the foundation issue asks for 20 or more).
N_STATES = 20
SEED = 20200531


@pytest.fixture(scope="session")
def robot():
    return qdz.load_robot(VISION60)


@pytest.fixture(scope="session")
def states(robot):
    """Seeded random states: q (N, 18), dq (N, 18), u (N, 12)."""
    return random_states(robot, N_STATES, SEED)


@pytest.fixture(scope="session")
def evaluated(robot, states):
    """Everything qdz computes at the random states, in two compiled, vmapped calls (compiling each
    function once keeps the suite fast).  A dict of numpy pytrees, leading axis N_STATES.

    Two calls, not one: with everything in one XLA program (eight MJX evaluations and four LU
    solves per lane), XLA's CPU runtime on this 2-core machine deadlocked (a futex wait at 0 % CPU)
    with jax 0.10.2; each half alone runs in seconds.  The cause, found later with gdb on the
    vmapped gait solve (docs/decisions.md#cpu-lanewise-lapack): jaxlib's batched LAPACK kernels
    wait on XLA's intra-op pool from inside it, so two of them running at once can park every pool
    thread (qdz.solver.cholesky_solve avoids it for the solver)."""

    @jax.jit
    @jax.vmap
    def terms_part(q, dq):
        t = dyn.terms(robot.quad, q, dq)
        bt = dc.biped_terms(robot, q, dq)
        return {
            "terms": t,
            "biped": bt,
            "recomposed": dc.recompose(robot, bt),
            "relabeled_toes": dyn.points(robot.quad, jnp.asarray(robot.relabel) @ q),
        }

    @jax.jit
    @jax.vmap
    def solves_part(q, dq, u):
        t = dyn.terms(robot.quad, q, dq)
        tau = jnp.asarray(robot.quad.B) @ u
        return {
            "full": dyn.constrained_dynamics_from_terms(t, tau, (1, 2)),
            "decomposed": dc.decomposed_dynamics(robot, q, dq, u, (1, 2)),
            "impact": dyn.impact_map(robot.quad, q, dq, (0, 3)),
            "decomposed_impact": dc.decomposed_impact(robot, q, dq, (0, 3)),
        }

    q, dq, u = [jnp.asarray(x) for x in states]
    out = jax.device_get(terms_part(q, dq))
    out.update(jax.device_get(solves_part(q, dq, u)))
    return out
