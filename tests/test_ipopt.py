"""qdz's solver agrees with IPOPT (cyipopt) on the textbook problems.

CI installs IPOPT (.ci/run sets QDZ_REQUIRE_IPOPT=1, so there a missing IPOPT fails instead of
skipping); elsewhere these tests skip when cyipopt is absent."""

from __future__ import annotations

import os

import jax.numpy as jnp
import numpy as np
import pytest
from test_solver import KNOWN_OPTS, PROBLEMS, Z_TOL

from qdz.solver import ipopt, solve

if not ipopt.available():
    if os.environ.get("QDZ_REQUIRE_IPOPT"):
        raise RuntimeError("QDZ_REQUIRE_IPOPT is set but cyipopt is not importable")
    pytest.skip("cyipopt is not installed", allow_module_level=True)


@pytest.mark.parametrize("name", list(PROBLEMS))
def test_agrees_with_ipopt(name):
    kwargs, z0, known = PROBLEMS[name]
    kwargs = dict(kwargs)
    objective = kwargs.pop("objective")
    ours = solve(objective, jnp.asarray(z0), options=KNOWN_OPTS, **kwargs)
    theirs = ipopt.solve_ipopt(objective, z0, options=KNOWN_OPTS, **kwargs)
    assert theirs["converged"], theirs["status"]
    assert ours.status_name() == "SUCCESS"
    # Both stop within their tolerances of the same regular optimum.
    np.testing.assert_allclose(ours.z, theirs["z"], atol=Z_TOL, err_msg=f"{name}: qdz vs IPOPT")
    np.testing.assert_allclose(
        theirs["z"], known, atol=Z_TOL, err_msg=f"{name}: IPOPT vs the known optimum"
    )
    np.testing.assert_allclose(float(ours.objective), theirs["objective"], rtol=Z_TOL, atol=Z_TOL)


def test_ipopt_reports_infeasibility():
    res = ipopt.solve_ipopt(
        lambda z, p: z @ z, [0.0], eq=lambda z, p: jnp.array([z[0], z[0] - 1.0])
    )
    assert not res["converged"] and res["status"] != "SUCCESS"
