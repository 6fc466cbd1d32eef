"""Bezier polynomials for the virtual constraints (paper eq. 15, FROST's output parametrization).

A degree-M Bezier polynomial in the phase s in [0, 1] with coefficients alpha_0..alpha_M is

    B(s) = sum_k alpha_k  C(M, k) s^k (1 - s)^(M - k),

so B(0) = alpha_0, B(1) = alpha_M, B'(0) = M (alpha_1 - alpha_0), B'(1) = M (alpha_M - alpha_{M-1}).
Derivatives are Bezier polynomials of the forward differences of the coefficients:
B'(s) = M sum_k (alpha_{k+1} - alpha_k) b_{k, M-1}(s).  Time derivatives for s = t / T follow by the
chain rule: dB/dt = B'(s) / T, d2B/dt2 = B''(s) / T^2.

All functions take coefficients of shape (..., M + 1) (one row per output) and are jit/vmap-able;
given only NumPy arrays they compute in NumPy.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np


def array_namespace(*xs):
    """The array namespace for the arguments: ``jax.numpy`` when any is a JAX array (a tracer
    inside jit too), else NumPy, so that an initial guess or a composed gait computes in NumPy
    instead of dispatching a small device program for every eager operation (each compiled, or
    read back from the persistent compilation cache, in a fresh process: ~1.2 s of the first
    gait's guess, ~0.5 s of composing it; docs/decisions.md#numpy-eager)."""
    return jnp if any(isinstance(x, jax.Array) for x in xs) else np


def basis(degree: int, s):
    """Bernstein basis b_{k, M}(s) for k = 0..M: shape s.shape + (M + 1,)."""
    xp = array_namespace(s)
    s = xp.asarray(s, dtype=float)[..., None]
    k = np.arange(degree + 1)
    return (
        xp.asarray([math.comb(degree, int(i)) for i in k], float) * s**k * (1.0 - s) ** (degree - k)
    )


def evaluate(alpha, s):
    """B(s): alpha (..., M + 1), s scalar or (P,) -> (..., ) or (..., P)."""
    xp = array_namespace(alpha, s)
    alpha = xp.asarray(alpha, dtype=float)
    b = basis(alpha.shape[-1] - 1, s)
    return xp.einsum("...k,pk->...p", alpha, xp.atleast_2d(b)).reshape(
        alpha.shape[:-1] + np.shape(s)
    )


def derivative_coefficients(alpha):
    """Coefficients (..., M) of dB/ds, a degree M - 1 Bezier polynomial."""
    xp = array_namespace(alpha)
    alpha = xp.asarray(alpha, dtype=float)
    return (alpha.shape[-1] - 1) * xp.diff(alpha, axis=-1)


def evaluate_with_derivatives(alpha, s):
    """(B, dB/ds, d2B/ds2) at s; each has the shape of :func:`evaluate`.  Needs M >= 2."""
    a1 = derivative_coefficients(alpha)
    a2 = derivative_coefficients(a1)
    return evaluate(alpha, s), evaluate(a1, s), evaluate(a2, s)


def time_derivatives(alpha, t, T):
    """Reference B(t / T) and its first and second time derivatives at times t."""
    b, db, ddb = evaluate_with_derivatives(alpha, array_namespace(t, T).asarray(t) / T)
    return b, db / T, ddb / T**2


def fit(values, s, degree: int) -> np.ndarray:
    """Least-squares Bezier coefficients (n_out, M + 1) of samples ``values`` (P, n_out) at phases
    ``s`` (P,) (numpy; used for initial guesses)."""
    b = np.asarray(basis(degree, np.asarray(s, float)))
    coef, *_ = np.linalg.lstsq(b, np.asarray(values, float), rcond=None)
    return coef.T
