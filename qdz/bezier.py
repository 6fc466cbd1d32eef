"""Bezier polynomials for the virtual constraints (paper eq. 15, FROST's output parametrization).

A degree-M Bezier polynomial in the phase s in [0, 1] with coefficients alpha_0..alpha_M is

    B(s) = sum_k alpha_k  C(M, k) s^k (1 - s)^(M - k),

so B(0) = alpha_0, B(1) = alpha_M, B'(0) = M (alpha_1 - alpha_0), B'(1) = M (alpha_M - alpha_{M-1}).
Derivatives are Bezier polynomials of the forward differences of the coefficients:
B'(s) = M sum_k (alpha_{k+1} - alpha_k) b_{k, M-1}(s).  Time derivatives for s = t / T follow by the
chain rule: dB/dt = B'(s) / T, d2B/dt2 = B''(s) / T^2.

All functions take coefficients of shape (..., M + 1) (one row per output) and are jit/vmap-able.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np


def basis(degree: int, s) -> jnp.ndarray:
    """Bernstein basis b_{k, M}(s) for k = 0..M: shape s.shape + (M + 1,)."""
    s = jnp.asarray(s)[..., None]
    k = np.arange(degree + 1)
    return jnp.asarray([math.comb(degree, int(i)) for i in k], float) * s ** k * (1.0 - s) ** (degree - k)


def evaluate(alpha, s):
    """B(s): alpha (..., M + 1), s scalar or (P,) -> (..., ) or (..., P)."""
    alpha = jnp.asarray(alpha)
    b = basis(alpha.shape[-1] - 1, s)
    return jnp.einsum("...k,pk->...p", alpha, jnp.atleast_2d(b)).reshape(alpha.shape[:-1] + jnp.shape(s))


def derivative_coefficients(alpha):
    """Coefficients (..., M) of dB/ds, a degree M - 1 Bezier polynomial."""
    alpha = jnp.asarray(alpha)
    return (alpha.shape[-1] - 1) * jnp.diff(alpha, axis=-1)


def evaluate_with_derivatives(alpha, s):
    """(B, dB/ds, d2B/ds2) at s; each has the shape of :func:`evaluate`.  Needs M >= 2."""
    a1 = derivative_coefficients(alpha)
    a2 = derivative_coefficients(a1)
    return evaluate(alpha, s), evaluate(a1, s), evaluate(a2, s)


def time_derivatives(alpha, t, T):
    """Reference B(t / T) and its first and second time derivatives at times t."""
    b, db, ddb = evaluate_with_derivatives(alpha, jnp.asarray(t) / T)
    return b, db / T, ddb / T ** 2


def fit(values, s, degree: int) -> np.ndarray:
    """Least-squares Bezier coefficients (n_out, M + 1) of samples ``values`` (P, n_out) at phases
    ``s`` (P,) (numpy; used for initial guesses)."""
    b = np.asarray(basis(degree, np.asarray(s, float)))
    coef, *_ = np.linalg.lstsq(b, np.asarray(values, float), rcond=None)
    return coef.T
