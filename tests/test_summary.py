"""``GaitSolution.summary()`` (what ``qdz solve`` prints) for every solver status, converged or not,
with the blocks a failed solve reports: a solve that ends feasible but not stationary
(MAX_ITERATIONS) once raised a NameError here.  Solutions are built by hand (no solve)."""

from __future__ import annotations

import math

import pytest
from conftest import ROOT
from test_replay import hand_made_gait

from qdz.gait.spec import load_spec
from qdz.solver import Status
from qdz.workflows.pipeline import GaitSolution

SPEC = ROOT / "configs" / "paper" / "gait1.yaml"
#: IPOPT's statuses are its messages (qdz.solver.ipopt); one of them, beside qdz's own.
IPOPT_STATUS = "Maximum_Iterations_Exceeded"
#: A failed solve's violations as GaitNLP.violations gives them (block -> worst per node): the
#: impact rows above tol_violation (the decomposed impact's hint), or nothing above it
#: (feasible, not stationary).
VIOLATED = {"impact": [2.5e-6, 1e-9], "dynamics": [3e-7, 1e-8], "friction": []}
FEASIBLE = {"impact": [4e-7], "dynamics": [1e-8]}


def _solution(robot, status: str, violations: dict, solver: str = "qdz", **timings) -> GaitSolution:
    gait = hand_made_gait(robot)
    converged = status == "SUCCESS"
    return GaitSolution(
        spec=load_spec(SPEC),
        gait=gait,
        z=gait.q.reshape(-1),
        solver=solver,
        status=status,
        converged=converged,
        iterations=2000,
        max_violation=max((max(v, default=0.0) for v in violations.values()), default=0.0),
        objective=3.19e-7,
        stationarity=math.nan if solver == "ipopt" else 8.6e-3,
        violations=violations,
        timings={"compile_s": 71.6, "solve_s": 8.87, "total_s": 82.9, **timings},
    )


@pytest.mark.parametrize("status", [s.name for s in Status] + [IPOPT_STATUS])
@pytest.mark.parametrize("violations", [VIOLATED, FEASIBLE], ids=["violated", "feasible"])
def test_summary_prints_for_every_status(robot, status, violations):
    solver = "ipopt" if status == IPOPT_STATUS else "qdz"
    sol = _solution(robot, status, violations, solver, program="compiled")
    text = sol.summary()
    assert f"solver     {solver}: {status} after 2000 iterations" in text
    assert "(tolerance 1e-06)" in text and "(tolerance 0.0001)" in text
    if sol.converged:
        assert "violated blocks" not in text and "not converged" not in text
    elif violations is VIOLATED:
        assert "violated blocks (worst entry, above tol_violation 1e-06):" in text
        assert "impact" in text and "2.50e-06 at entry 0 of 2" in text
        assert "touchdown impulse" in text  # the decomposed impact's hint
        assert "dynamics" not in text.split("violated blocks")[1]  # 3e-7 is inside 1e-6
    else:
        assert "no block violated above tol_violation 1e-06: not converged in stationarity" in text


def test_summary_without_a_program_name_and_with_recorded_tolerances(robot):
    """Timings without 'program' (IPOPT's) print '-'; the tolerances printed are those the gait
    records having been solved to, not the spec's."""
    sol = _solution(robot, "MAX_ITERATIONS", FEASIBLE)
    meta = dict(sol.gait.metadata, solver={"options": {"tol_violation": 1e-5}})
    sol = GaitSolution(**{**sol.__dict__, "gait": sol.gait.replace(metadata=meta)})
    text = sol.summary()
    assert "(-)" in text and "(tolerance 1e-05)" in text
    assert "no block violated above tol_violation 1e-05" in text
