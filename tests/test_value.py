"""The optimal value's derivative (qdz.solver.value, the envelope theorem) against closed forms: an
equality-constrained QP, an active nonlinear inequality, a parameter-dependent bound, and a
family of equally good solutions, where dz*/dp does not exist but df*/dp does."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from qdz.solver import Options, problem
from qdz.solver.implicit import Flag, least_squares_multipliers, solve_implicit
from qdz.solver.value import solve_value, value_derivative, value_gradient

#: Solves to a violation of 1e-10 and a stationarity of 1e-8, as in test_implicit.py.
TIGHT = Options(tol_violation=1e-10, tol_stationarity=1e-8, max_outer=60)
#: The envelope derivative at a solve that is stationary to 1e-8 and feasible to 1e-10: off by
#: those times the parameters' reach into the Lagrangian (~1 here); 1e-6 leaves room and still
#: fails for any sign, factor or missing term.
CLOSED_ATOL = 1e-6

Q = np.array([[4.0, 1.0, 0.0], [1.0, 3.0, 0.5], [0.0, 0.5, 2.0]])
E = np.array([[1.0, 1.0, 1.0]])


def _qp(z0, p):
    """min 0.5 z^T Q z + q(p) . z  s.t.  E z = e(p)."""
    return problem(
        lambda z, p: 0.5 * z @ jnp.asarray(Q) @ z + p["q"] @ z,
        z0,
        eq=lambda z, p: jnp.asarray(E) @ z - p["e"],
        params=p,
    )


def _qp_value(p):
    """f*(p) in closed form (the KKT system's solution)."""
    K = np.block([[Q, E.T], [E, np.zeros((1, 1))]])
    z = np.linalg.solve(K, np.concatenate([-np.asarray(p["q"]), np.asarray(p["e"])]))[:3]
    return 0.5 * z @ Q @ z + np.asarray(p["q"]) @ z


def _closed_gradient(f, p, h=1e-6):
    """Central differences of a closed form (exact to ~h^2, 1e-12)."""
    leaves, tree = jax.tree.flatten(p)
    out = []
    for i, x in enumerate(leaves):
        g = np.zeros(np.shape(x))
        for j in np.ndindex(np.shape(x)):
            e = np.zeros(np.shape(x))
            e[j] = h

            def at(s, i=i, e=e):
                moved = [
                    np.asarray(y) + s * e if k == i else np.asarray(y) for k, y in enumerate(leaves)
                ]
                return f(jax.tree.unflatten(tree, moved))

            g[j] = (at(1.0) - at(-1.0)) / (2 * h)
        out.append(g)
    return jax.tree.unflatten(tree, out)


def test_equality_qp_value_gradient_matches_its_closed_form():
    p = {"q": jnp.array([0.3, -0.2, 0.1]), "e": jnp.array([1.0])}
    grad = jax.jit(jax.grad(lambda p: solve_value(_qp, jnp.zeros(3), p, TIGHT)[0]))(p)
    ref = _closed_gradient(_qp_value, p)
    for k in ref:
        np.testing.assert_allclose(grad[k], ref[k], rtol=0, atol=CLOSED_ATOL)


def test_active_inequality_and_bound_enter_with_their_multipliers():
    """min ||z - p0||^2  s.t.  ||z||^2 <= 1 (active for ||p0|| > 1) and z1 >= p1 (active when
    p1 is above the circle's point): f* has closed forms on each active set."""

    def build(z0, p):
        return problem(
            lambda z, p: jnp.sum((z - p[:2]) ** 2),
            z0,
            ineq=lambda z, p: jnp.array([z @ z - 1.0]),
            lower=jnp.array([-jnp.inf, p[2]]),
            params=p,
        )

    # Only the circle active: f* = (||p0|| - 1)^2, gradient 2 (||p0|| - 1) p0 / ||p0||.
    p = jnp.array([1.5, 0.8, -5.0])
    r = float(jnp.linalg.norm(p[:2]))
    grad = jax.grad(lambda p: solve_value(build, jnp.zeros(2), p, TIGHT)[0])(p)
    ref = np.concatenate([2 * (r - 1) * np.asarray(p[:2]) / r, [0.0]])
    np.testing.assert_allclose(grad, ref, rtol=0, atol=CLOSED_ATOL)
    # The circle and the bound z1 >= 0.9 active: z* = (sqrt(1 - 0.81), 0.9).
    p = jnp.array([1.5, 0.1, 0.9])
    res = jax.jit(lambda p: solve_value(build, jnp.zeros(2), p, TIGHT))(p)[1]
    assert res.converged

    def closed(p):
        z = np.array([np.sqrt(1.0 - p[2] ** 2), p[2]])
        return float(np.sum((z - p[:2]) ** 2))

    ref = _closed_gradient(closed, np.asarray(p))
    d = np.eye(3)
    # The solver's multipliers, and the least-squares ones at its z (what co-design uses).
    for lam, nu in [
        (res.multipliers_eq, res.multipliers_ineq),
        least_squares_multipliers(build(res.z, p), res.z),
    ]:
        for k in range(3):
            got = value_derivative(lambda q: build(res.z, q), p, res.z, lam, nu, jnp.asarray(d[k]))
            np.testing.assert_allclose(got, ref[k], rtol=0, atol=CLOSED_ATOL)


def test_a_family_of_solutions_has_a_value_derivative():
    """min s^2 - 2 p s with s = z0 + z1: every point of the line s = p is optimal, so dz*/dp
    does not exist (flagged SINGULAR) while f*(p) = -p^2 does, with df*/dp = -2 p."""

    def build(z0, p):
        return problem(lambda z, p: (z[0] + z[1]) ** 2 - 2.0 * p * (z[0] + z[1]), z0, params=p)

    p = jnp.asarray(0.7)
    z, _, info = jax.jit(lambda p: solve_implicit(build, jnp.zeros(2), p, TIGHT))(p)
    assert info.flags & Flag.SINGULAR, info.flag_names()
    value, res = solve_value(build, jnp.zeros(2), p, TIGHT)
    np.testing.assert_allclose(value, -(0.7**2), atol=CLOSED_ATOL)
    grad = value_gradient(
        lambda q: build(res.z, q), p, res.z, res.multipliers_eq, res.multipliers_ineq
    )
    np.testing.assert_allclose(grad, -2 * 0.7, rtol=0, atol=CLOSED_ATOL)


def test_value_gradients_under_vmap_are_lane_by_lane():
    ps = {"q": jnp.array([[0.3, -0.2, 0.1], [0.0, 0.5, -0.4]]), "e": jnp.array([[1.0], [-2.0]])}
    grads = jax.jit(jax.vmap(jax.grad(lambda p: solve_value(_qp, jnp.zeros(3), p, TIGHT)[0])))(ps)
    for i in range(2):
        one = jax.tree.map(lambda x: x[i], ps)
        ref = _closed_gradient(_qp_value, one)
        for k in ref:
            np.testing.assert_allclose(grads[k][i], ref[k], rtol=0, atol=CLOSED_ATOL)
