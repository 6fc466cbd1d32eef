"""The derivative of a solve's optimal value: the envelope theorem, for any problem of
:func:`qdz.solver.problem`.

At a KKT point (z*, lambda*, nu*) of ``min f(z, p) s.t. c(z, p) = 0, g(z, p) <= 0,
lower(p) <= z <= upper(p)``, the optimal value f*(p) = f(z*(p), p) has the derivative

    d f* / dp = d/dp L(z*, lambda*, nu*, p),    L = f + lambda . c + nu . g

(g: the inequalities, then the bounds as ``lower - z`` and ``z - upper``; nu >= 0; the solver's
sign convention, grad f + J_c^T lambda + J_g^T nu = 0).  The partial derivative holds z and the
multipliers fixed: their own changes multiply grad_z L = 0 and the complementary slackness
nu . g = 0.  Unlike dz*/dp (:mod:`qdz.solver.implicit`) it needs no uniqueness of z*: on a family
of equally good solutions (the gait NLP's, whose reduced Hessian is singular) f* is still one
number and its derivative still this one, provided the multipliers are.  It costs one gradient of
L with respect to the parameters: no factorization.

Accuracy: at a point stationary to ``tol_stationarity`` and feasible to ``tol_violation``, the
derivative carries errors of those orders times the parameter's reach into the constraints; a
tighter solve gives a tighter derivative.

:func:`solve_value` wraps a solve in a ``jax.custom_jvp`` so that ``jax.grad`` of any function of
the optimal value (a co-design objective over several gaits) works; under ``vmap`` lane by lane.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp

from qdz.solver.driver import solve_problem
from qdz.solver.types import Options, Result


def lagrangian(problem, z, lam, nu):
    """L = f + lam . c + nu . g at z (``nu`` in the solver's layout: the inequalities, then the
    lower and the upper bounds; an infinite bound's entry contributes nothing)."""
    c, g = problem.cg(z)
    nu = jnp.where(problem.gmask(z), nu, 0.0)
    return problem.f(z) + lam @ c + nu @ g


def value_gradient(build: Callable, params, z, lam, nu):
    """d f* / d params (a pytree like ``params``) at the KKT point (z, lam, nu) of
    ``build(params)`` (a :class:`qdz.solver.types.Result`'s ``z``, ``multipliers_eq`` and
    ``multipliers_ineq``): the envelope theorem (module docstring)."""
    return jax.grad(lambda p: lagrangian(build(p), z, lam, nu))(params)


def value_derivative(build: Callable, params, z, lam, nu, dparams):
    """d f* along ``dparams`` (a tangent like ``params``): :func:`value_gradient` in one
    direction, by forward mode."""
    return jax.jvp(lambda p: lagrangian(build(p), z, lam, nu), (params,), (dparams,))[1]


def solve_value(
    build: Callable, z0, params, options: Options | None = None
) -> tuple[jax.Array, Result]:
    """Solve ``build(z0, params)`` and return (f*, the :class:`Result`), f* differentiable with
    respect to ``params`` by the envelope theorem; the Result carries no derivatives.  ``build``
    must not let z0 change the problem's functions or bounds."""
    options = options or Options()
    fixed = jax.lax.stop_gradient(params)
    res = solve_problem(build(z0, fixed), z0, options)
    kkt = jax.lax.stop_gradient((res.z, res.multipliers_eq, res.multipliers_ineq))
    return _value(functools.partial(build, z0), params, kkt), res


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _value(at, params, kkt):
    z, lam, nu = kkt
    return at(params).f(z)


@_value.defjvp
def _value_jvp(at, primals, tangents):
    params, kkt = primals
    z, lam, nu = kkt
    value = at(params).f(z)
    return value, jax.jvp(lambda p: lagrangian(at(p), z, lam, nu), (params,), (tangents[0],))[1]
