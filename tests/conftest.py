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


def _atomic_cache_writes() -> None:
    """Make the persistent cache's writes atomic: the entry goes to a temporary file of this
    process, then ``os.replace`` puts it in place.

    The test run's xdist workers share the cache directory.  jax's file cache (``LRUCache.put``
    without a size limit: no lock) writes an entry in place, so a worker reading a program the
    other is still writing sees a truncated file; jax then warns and compiles again (a truncated
    zlib stream fails its check, so a wrong program is never served), and two workers writing one
    key at once can leave a mixed file for the next run.  With the replace, a reader sees either
    no entry or a whole one.  Left as it is when jax's cache class has another shape."""
    try:
        from jax._src import lru_cache
    except ImportError:
        return
    cls = getattr(lru_cache, "LRUCache", None)
    suffix = getattr(lru_cache, "_CACHE_SUFFIX", None)
    if cls is None or suffix is None or not hasattr(cls, "put"):
        return
    put = cls.put
    local = getattr(lru_cache, "_is_local_filesystem", lambda path: False)

    def atomic_put(self, key: str, value: bytes) -> None:
        if getattr(self, "eviction_enabled", True) or not key or not local(str(self.path)):
            return put(self, key, value)  # a size limit (jax locks), a remote path, an empty key
        path = Path(str(self.path)) / f"{key}{suffix}"
        if path.exists():
            return
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        try:
            tmp.write_bytes(value)
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)

    cls.put = atomic_put


if TEST_JAX_CACHE:
    _atomic_cache_writes()


def pytest_xdist_auto_num_workers(config) -> int:
    """``-n auto`` (pyproject's addopts): one xdist worker per CPU this process may run on, and
    none on a machine with one (the tests then run in this process, as without xdist).  XLA
    compiles one program on about one core, so two workers on the 2-core machines compile two
    programs at a time."""
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return 0 if (cpus or 1) < 2 else cpus


#: The xdist work units (``--dist loadgroup``), heaviest first: a unit is a test file, or one test
#: named here that uses no module fixture of its file, so that it can run beside the rest of its
#: file.  Collection puts the units in this order (the files not named follow in their own order)
#: and the scheduler hands them out in it (``--no-loadscope-reorder``): the two workers start on
#: the longest units and the short ones fill in at the end.  The order follows the cold CPU
#: seconds of each unit (most of it compiling); it changes only how the units are spread.
WORK_UNITS = (
    "test_sweep.py::test_vmapped_lanes_follow_the_mapped_ones",
    "test_sweep.py",
    "test_implicit.py",
    "test_nlp.py",
    "test_reproduce.py",
    "test_solver.py",
    "test_tangent_sweep.py",
    "test_hock_schittkowski.py",
    "test_decomposition.py",
    "test_controllers.py",
    "test_learn.py",
    "test_sweep.py::test_continuation_sweep_starts_each_point_from_its_parents_solution",
    "test_reproduce.py::test_second_process_reads_the_solver_program_back",
    "test_sweep.py::test_two_writers_and_a_hard_kill_lose_nothing",
    "test_cli.py",
    "test_menagerie.py",
    "test_robustness.py",
    "test_replay.py",
)


#: Files that run in another file's unit: they use the same session fixture, whose programs one
#: worker then compiles once (``evaluated``: two programs, ~50 s).
JOINS = {"test_dynamics.py": "test_decomposition.py"}


def _work_unit(item) -> str:
    test = f"{item.path.name}::{getattr(item, 'originalname', item.name)}"
    return test if test in WORK_UNITS else JOINS.get(item.path.name, item.path.name)


def pytest_collection_modifyitems(config, items):
    """Orders the tests by work unit (:data:`WORK_UNITS`; a stable sort, so each unit keeps its
    tests' order) and marks each with its unit as its xdist group."""
    rank = {unit: i for i, unit in enumerate(WORK_UNITS)}
    units = {id(item): _work_unit(item) for item in items}
    items.sort(key=lambda item: rank.get(units[id(item)], len(WORK_UNITS)))
    for item in items:
        item.add_marker(pytest.mark.xdist_group(units[id(item)]))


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
