"""Bezier polynomials and Hermite–Simpson defects against known polynomials and finite
differences."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qdz.gait import bezier
from qdz.gait.collocation import hermite_simpson_defects, node_times

#: Round-off bound for polynomial identities evaluated in float64 (values of order 1, a few dozen
#: operations each): 1e-12 is ~4500 ulps, far below any real error (1e-6 and up).
ROUNDOFF = 1e-12
#: Central finite differences with step 1e-5 have truncation error ~h^2 |f'''| ~ 1e-10 and
#: cancellation error ~eps / h ~ 1e-11 for these polynomials; 1e-7 bounds both with margin.
FD_TOL = 1e-7
FD_STEP = 1e-5


def monomial_coefficients(k: int, degree: int) -> np.ndarray:
    """Bezier coefficients of s^k in degree ``degree``: alpha_j = C(j, k) / C(M, k)."""
    return np.array([math.comb(j, k) / math.comb(degree, k) for j in range(degree + 1)])


@pytest.mark.parametrize("degree", [3, 5, 7])
def test_bezier_reproduces_monomials_and_their_derivatives(degree):
    s = np.linspace(0.0, 1.0, 13)
    for k in range(degree + 1):
        b, db, ddb = bezier.evaluate_with_derivatives(monomial_coefficients(k, degree), s)
        np.testing.assert_allclose(b, s**k, atol=ROUNDOFF, err_msg=f"s^{k}")
        np.testing.assert_allclose(
            db, k * s ** max(k - 1, 0) if k else 0 * s, atol=ROUNDOFF, err_msg=f"d s^{k}"
        )
        want = k * (k - 1) * s ** max(k - 2, 0) if k >= 2 else 0 * s
        np.testing.assert_allclose(ddb, want, atol=ROUNDOFF, err_msg=f"d2 s^{k}")


def test_bezier_endpoint_properties_and_shapes():
    rng = np.random.default_rng(0)
    alpha = rng.normal(size=(4, 6))
    np.testing.assert_allclose(bezier.evaluate(alpha, 0.0), alpha[:, 0], atol=ROUNDOFF)
    np.testing.assert_allclose(bezier.evaluate(alpha, 1.0), alpha[:, -1], atol=ROUNDOFF)
    _, db0, _ = bezier.evaluate_with_derivatives(alpha, 0.0)
    np.testing.assert_allclose(db0, 5 * (alpha[:, 1] - alpha[:, 0]), atol=ROUNDOFF)
    assert bezier.evaluate(alpha, np.linspace(0, 1, 7)).shape == (4, 7)
    assert bezier.evaluate(alpha[0], 0.3).shape == ()


def test_bezier_derivatives_match_finite_differences_and_autodiff():
    rng = np.random.default_rng(1)
    alpha = rng.normal(size=(3, 6))
    T = 0.37
    t = np.array([0.01, 0.1, 0.2, 0.3, 0.36])
    b, db, ddb = bezier.time_derivatives(alpha, t, T)
    fd1 = (
        bezier.evaluate(alpha, (t + FD_STEP) / T) - bezier.evaluate(alpha, (t - FD_STEP) / T)
    ) / (2 * FD_STEP)
    fd2 = (
        bezier.time_derivatives(alpha, t + FD_STEP, T)[1]
        - bezier.time_derivatives(alpha, t - FD_STEP, T)[1]
    ) / (2 * FD_STEP)
    np.testing.assert_allclose(db, fd1, atol=FD_TOL * max(1.0, np.abs(fd1).max()))
    np.testing.assert_allclose(ddb, fd2, atol=FD_TOL * max(1.0, np.abs(fd2).max()) * 10)
    # and against forward-mode AD in s, for all coefficients at once
    ad = jax.vmap(jax.jacfwd(lambda s: bezier.evaluate(alpha, s)))(jnp.asarray(t / T))
    np.testing.assert_allclose(db * T, ad.T, atol=ROUNDOFF * 100)


def test_bezier_numpy_in_numpy_out_equals_jax():
    """Given NumPy arrays the Bezier functions compute in NumPy (the initial guess: no device
    programs), given JAX arrays or inside jit in JAX; the two agree to round-off."""
    rng = np.random.default_rng(3)
    alpha, s = rng.normal(size=(6, 6)), np.linspace(0.0, 1.0, 11)
    host = bezier.evaluate_with_derivatives(alpha, s)
    device = bezier.evaluate_with_derivatives(jnp.asarray(alpha), jnp.asarray(s))
    traced = jax.jit(bezier.evaluate_with_derivatives)(alpha, s)
    for h, d, t in zip(host, device, traced):
        assert type(h) is np.ndarray and isinstance(d, jax.Array) and isinstance(t, jax.Array)
        np.testing.assert_allclose(h, d, rtol=0, atol=ROUNDOFF * np.max(np.abs(d)))
        np.testing.assert_allclose(h, t, rtol=0, atol=ROUNDOFF * np.max(np.abs(t)))


def test_bezier_fit_recovers_a_bezier_polynomial():
    rng = np.random.default_rng(2)
    alpha = rng.normal(size=(2, 6))
    s = np.linspace(0, 1, 21)
    np.testing.assert_allclose(
        bezier.fit(np.asarray(bezier.evaluate(alpha, s)).T, s, 5), alpha, atol=1e-10
    )


def test_hermite_simpson_defects_vanish_on_a_cubic():
    T = 0.4
    t = np.asarray(node_times(T, 11))
    c = np.array([0.3, -1.2, 2.5, 4.0])  # x = c0 + c1 t + c2 t^2 + c3 t^3
    x = np.polyval(c[::-1], t)[:, None]
    v = np.polyval(np.polyder(c[::-1]), t)[:, None]
    integ, interp = hermite_simpson_defects(jnp.asarray(x), jnp.asarray(v), T)
    assert np.max(np.abs(integ)) < ROUNDOFF and np.max(np.abs(interp)) < ROUNDOFF


def test_hermite_simpson_defects_converge_at_their_order():
    """On x = sin(w t): Simpson's integration defect is O(h^5) per interval, the Hermite
    interpolation defect O(h^4).  The measured orders must be within 0.3 of those (the pre-
    asymptotic range of these step sizes)."""
    T, w = 1.0, 3.0
    errs = []
    for N in (4, 8, 16, 32):
        t = np.asarray(node_times(T, 2 * N + 1))
        integ, interp = hermite_simpson_defects(
            jnp.asarray(np.sin(w * t))[:, None], jnp.asarray(w * np.cos(w * t))[:, None], T
        )
        errs.append((np.max(np.abs(integ)), np.max(np.abs(interp))))
    errs = np.array(errs)
    orders = np.log2(errs[:-1] / errs[1:])
    assert np.all(orders[:, 0] > 5 - 0.3), orders
    assert np.all(orders[:, 1] > 4 - 0.3), orders
