"""Block elimination (:mod:`qdz.solver.elimination`) against dense solves, and its plan for the
gait NLP."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qdz.solver import JacobianStructure, cholesky_factor, cholesky_solve, cholesky_solve_factored
from qdz.solver.elimination import Elimination

#: Backward error of a Cholesky solve in any order: ||A x - b|| <= c n eps ||A|| ||x|| with c a
#: small constant; c = 10.  Measured here: 5e-4 to 7e-4 n eps for the elimination, 2e-4 to 4e-4
#: for the dense solve; a wrong solve (a dropped Schur term) is of order 1 / (n eps) ~ 1e13.
BACKWARD_C = 10.0


def _banded_arrow(blocks: int = 9, size: int = 7, local: int = 4, shared: int = 5, seed: int = 0):
    """A collocation-like structure: nodes of ``size`` variables, of which ``local`` appear only in
    their node's group, consecutive node triples coupled through the others, and ``shared``
    variables in every group.  Returns (structure, n)."""
    n = blocks * size + shared
    sh = np.arange(blocks * size, n)
    node = [np.arange(k * size, (k + 1) * size) for k in range(blocks)]
    eq = [(np.arange(3 * k, 3 * k + 3), np.concatenate([node[k], sh])) for k in range(blocks)]
    off = 3 * blocks
    for i in range(0, blocks - 2, 2):
        cols = np.concatenate([node[j][local:] for j in (i, i + 1, i + 2)] + [sh[:1]])
        eq.append((off + np.arange(2), cols))
        off += 2
    res = [(np.arange(k, k + 1), node[k][local : local + 1]) for k in range(blocks)]
    return JacobianStructure.create(eq, [], n, res), n


def _spd_with_pattern(st, rng, ridge):
    """sum over the structure's groups of a random Gram matrix on the group's columns, plus
    ridge I: SPD, with nonzeros exactly inside the pattern (what the solver's J^T J is)."""
    A = ridge * np.eye(st.n)
    for groups in (st.eq, st.ineq, st.residual):
        for _, c in groups or ():
            G = rng.standard_normal((len(c), 2)) * 3.0 ** rng.integers(-3, 4, (len(c), 1))
            A[np.ix_(c, c)] += G @ G.T
    return A


def _backward_error(A, x, b):
    return np.linalg.norm(A @ x - b) / (
        np.linalg.norm(A, 2) * np.linalg.norm(x) * A.shape[0] * np.finfo(float).eps
    )


def _plan(st):
    """Every level that saves anything (the default threshold is tuned for the gait NLP's size)."""
    return Elimination.plan(st.pattern(), min_saving=0.0)


def test_plan_eliminates_the_local_groups_in_pairwise_independent_blocks():
    st, n = _banded_arrow()
    plan = _plan(st)
    assert len(plan.levels) >= 2 and plan.remainder < n / 2
    P = st.pattern()
    first = plan.levels[0]
    blocks = [b[m] for b, m in zip(first.blocks, first.bmask)]
    # The node-local variables (adjacent to their node and the shared ones only) go first.
    assert sorted(np.concatenate(blocks).tolist()) == sorted(
        np.concatenate([np.arange(k * 7, k * 7 + 4) for k in range(9)]).tolist()
    )
    for i, a in enumerate(blocks):  # block-diagonal A: no two eliminated blocks adjacent
        for b in blocks[i + 1 :]:
            assert not P[np.ix_(a, b)].any()


@pytest.mark.parametrize("ridge", [1e-2, 1e-9])
def test_elimination_solves_like_a_dense_cholesky(ridge):
    st, n = _banded_arrow()
    rng = np.random.default_rng(1)
    A = _spd_with_pattern(st, rng, ridge)
    b = rng.standard_normal(n)
    plan = _plan(st)
    x = np.asarray(
        jax.jit(lambda A, b: plan.solve(A, b, cholesky_factor, cholesky_solve_factored))(
            jnp.asarray(A), jnp.asarray(b)
        )
    )
    x_dense = np.asarray(jax.jit(cholesky_solve)(jnp.asarray(A), jnp.asarray(b)))
    assert _backward_error(A, x, b) <= BACKWARD_C
    assert _backward_error(A, x_dense, b) <= BACKWARD_C
    # Forward: both within cond(A) times the backward bound of the exact solution.
    bound = BACKWARD_C * n * np.finfo(float).eps * np.linalg.cond(A)
    x_ref = np.linalg.solve(A, b)
    assert np.linalg.norm(x - x_ref) <= bound * np.linalg.norm(x_ref)


def test_elimination_under_vmap_and_not_positive_definite():
    st, n = _banded_arrow()
    rng = np.random.default_rng(2)
    A = _spd_with_pattern(st, rng, 1e-3)
    b = rng.standard_normal(n)
    plan = _plan(st)

    def solve(A, b):
        return plan.solve(A, b, cholesky_factor, cholesky_solve_factored)

    one = np.asarray(jax.jit(solve)(A, b))
    bad = A.copy()
    bad[3, 3] = -1.0  # a local variable's pivot (eliminated in the first level)
    bad2 = A.copy()
    bad2[-1, -1] = -1e6  # a shared variable's (in the dense remainder)
    X = np.asarray(jax.jit(jax.vmap(solve))(np.stack([A, bad, bad2, A]), np.stack([b, b, b, -b])))
    bound = BACKWARD_C * n * np.finfo(float).eps * np.linalg.cond(A)
    np.testing.assert_allclose(X[0], one, rtol=0, atol=bound * np.max(np.abs(one)))
    np.testing.assert_allclose(X[3], -one, rtol=0, atol=bound * np.max(np.abs(one)))
    assert not np.all(np.isfinite(X[1])) and not np.all(np.isfinite(X[2]))


def test_plan_without_structure_to_exploit_is_dense():
    n = 80
    plan = Elimination.plan(np.ones((n, n), bool), min_saving=0.0)
    assert plan.levels == [] and plan.remainder == n


def test_structure_solves_by_its_plan():
    """JacobianStructure.solve uses the plan when it has one (residual groups given) and equals
    a dense Cholesky; without residual groups there is no plan."""
    st, n = _banded_arrow()
    assert JacobianStructure.create([(np.arange(2), np.arange(n))], [], n).elimination is None
    st.elimination = _plan(st)
    rng = np.random.default_rng(3)
    A = _spd_with_pattern(st, rng, 1e-3)
    b = rng.standard_normal(n)
    x = np.asarray(jax.jit(st.solve)(A, b))
    assert _backward_error(A, x, b) <= BACKWARD_C


@pytest.mark.parametrize("planned", [True, False])
def test_one_factorization_solves_several_right_hand_sides(planned):
    """JacobianStructure.factor once, then solve_factored for each of two right-hand sides (what
    the LM step does for its step and its geodesic acceleration): each equal to its own solve to
    rounding (the same arithmetic), under vmap too, planned (block elimination) or dense."""
    st, n = _banded_arrow()
    st.elimination = _plan(st) if planned else None
    rng = np.random.default_rng(4)
    A = _spd_with_pattern(st, rng, 1e-3)
    B = rng.standard_normal((2, n))

    def twice(A, b1, b2):
        F = st.factor(A)
        return st.solve_factored(F, b1), st.solve_factored(F, b2)

    x1, x2 = (np.asarray(x) for x in jax.jit(twice)(A, B[0], B[1]))
    for x, b in ((x1, B[0]), (x2, B[1])):
        assert _backward_error(A, x, b) <= BACKWARD_C
        np.testing.assert_allclose(x, np.asarray(jax.jit(st.solve)(A, b)), rtol=0, atol=0)
    X1, X2 = (np.asarray(x) for x in jax.jit(jax.vmap(twice))(np.stack([A, 2 * A]), B, B[::-1]))
    bound = BACKWARD_C * n * np.finfo(float).eps * np.linalg.cond(A)
    np.testing.assert_allclose(X1[0], x1, rtol=0, atol=bound * np.max(np.abs(x1)))
    np.testing.assert_allclose(2 * X2[1], x1, rtol=0, atol=bound * np.max(np.abs(x1)))


@pytest.mark.parametrize("planned", [True, False])
def test_a_shifted_factorization_equals_the_shifted_matrix_bit_for_bit(planned):
    """factor(A, shift) adds the LM damping delta * scale to the diagonal as the blocks are read;
    it must be the factorization of A + diag(shift) itself, to the last bit (the same additions
    on the same entries), planned or dense, and with A's own diagonal kept as it is."""
    st, n = _banded_arrow()
    st.elimination = _plan(st) if planned else None
    rng = np.random.default_rng(5)
    A = _spd_with_pattern(st, rng, 0.0)  # singular without the shift (rank 2 per group)
    shift = 10.0 ** rng.uniform(-8, 1, n)
    b = rng.standard_normal(n)
    x = np.asarray(jax.jit(lambda A, s, b: st.solve_factored(st.factor(A, s), b))(A, shift, b))
    ref = np.asarray(jax.jit(st.solve)(A + np.diag(shift), b))
    assert np.all(np.isfinite(x))
    np.testing.assert_array_equal(x, ref)
