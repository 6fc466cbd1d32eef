"""IPOPT baseline (through cyipopt) for the same problems as :func:`qdz.solver.solve`.

Install with Debian's ``coinor-libipopt-dev liblapack-dev libblas-dev pkg-config`` and then
``pip install -e ".[ipopt]"``.  Derivatives are exact, from JAX: the constraint Jacobian and the
Hessian of the Lagrangian are jitted, and handed to IPOPT in sparse (coordinate) form.  Their
sparsity pattern is the union of the nonzeros at z0 and at two random perturbations of it (an
entry that vanishes at all three points by coincidence, rather than structurally, would be lost;
with continuous random perturbations that has probability zero).

The same tolerances are used as in :class:`qdz.solver.Options`: IPOPT's ``constr_viol_tol`` is
``tol_violation``, and its (scaled) overall ``tol`` is ``tol_stationarity``.
"""

from __future__ import annotations

import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from qdz.solver.types import Options

#: IPOPT's return codes that count as success (Solve_Succeeded, Solved_To_Acceptable_Level).
IPOPT_SUCCESS = (0, 1)
#: What to install when cyipopt is missing.
INSTALL = (
    "apt-get install coinor-libipopt-dev liblapack-dev libblas-dev pkg-config, "
    "then pip install -e '.[ipopt]'"
)
#: Finite stand-in for an infinite bound (IPOPT's default nlp_upper_bound_inf is 1e19).
IPOPT_INF = 1e20


def _cyipopt():
    """cyipopt, imported on first use: an optional dependency (the lazy import of this module)."""
    try:
        import cyipopt
    except ImportError:
        return None
    return cyipopt


def available() -> bool:
    return _cyipopt() is not None


def solve_ipopt(
    objective,
    z0,
    *,
    residual=None,
    eq=None,
    ineq=None,
    lower=None,
    upper=None,
    params=None,
    options: Options | None = None,
    max_iter: int = 3000,
    print_level: int = 0,
    jac: dict | None = None,
    hessian: str = "exact",
) -> dict:
    """Solve with IPOPT.  Arguments as :func:`qdz.solver.solve`, including the structured
    derivative hooks ``jac`` (``constraints``, ``constraints_jac``, ``lagrangian_hessian``,
    ``residual``), so that IPOPT sees exactly the derivatives qdz's solver sees.

    The Hessian handed to IPOPT is exact for a scalar objective; for a least-squares objective
    0.5 ||r||^2 its part is J_r^T J_r (exact when r is linear, as the gait NLP's is).  With
    ``hessian='limited-memory'`` IPOPT approximates it by L-BFGS instead (no second derivatives
    are compiled).

    Returns a dict: z, objective, max_violation, iterations, status ('SUCCESS' or IPOPT's
    message), ipopt_status (its code), converged, wall_time (s, derivatives compiled beforehand),
    compile_time (s: compiling the derivatives, on the first solve of these functions in the
    process, and probing their sparsity).
    """
    cyipopt = _cyipopt()
    if cyipopt is None:
        raise RuntimeError(f"IPOPT is not installed: {INSTALL}")
    options = options or Options()
    jac = jac or {}
    if (objective is None) == (residual is None):
        raise ValueError("give exactly one of objective and residual")
    z0 = np.asarray(z0, float)
    n = z0.size
    if hessian not in ("exact", "limited-memory"):
        raise ValueError(f"hessian must be 'exact' or 'limited-memory', got {hessian!r}")
    exact = hessian == "exact"
    t0 = time.perf_counter()
    fns, (m_e, m_i) = _callbacks(objective, residual, eq, ineq, jac, z0, params)
    fns = tuple(functools.partial(_call, fn, params) for fn in fns[:4]) + (
        functools.partial(_call_hessian, fns[4], params),
    )
    structure = _sparsity(fns[3], fns[4] if exact else None, z0, m_e + m_i)
    compile_time = time.perf_counter() - t0
    lb, ub = _bound(lower, n, -np.inf), _bound(upper, n, np.inf)
    problem = _NLP(fns, *structure)
    nlp = cyipopt.Problem(
        n=n,
        m=m_e + m_i,
        problem_obj=problem,
        lb=np.nan_to_num(lb, neginf=-IPOPT_INF, posinf=IPOPT_INF),
        ub=np.nan_to_num(ub, neginf=-IPOPT_INF, posinf=IPOPT_INF),
        cl=np.nan_to_num(np.r_[np.zeros(m_e), np.full(m_i, -np.inf)], neginf=-IPOPT_INF),
        cu=np.zeros(m_e + m_i),
    )
    _set_options(nlp, options, max_iter, print_level, exact)
    t1 = time.perf_counter()
    z, info = nlp.solve(z0)
    wall = time.perf_counter() - t1
    c = np.asarray(fns[2](z))
    viol = max(
        np.max(np.abs(c[:m_e]), initial=0.0),
        np.max(c[m_e:], initial=0.0),
        np.max(lb - z, initial=0.0),
        np.max(z - ub, initial=0.0),
    )
    return _report(z, info, viol, problem.iterations, wall, compile_time)


def _report(z, info: dict, viol, iterations: int, wall: float, compile_time: float) -> dict:
    """:func:`solve_ipopt`'s dict from IPOPT's ``info`` and the violation at z."""
    ok = info["status"] in IPOPT_SUCCESS
    return {
        "z": z,
        "objective": float(info["obj_val"]),
        "max_violation": float(viol),
        "iterations": iterations,
        "status": "SUCCESS" if ok else _text(info["status_msg"]),
        "ipopt_status": int(info["status"]),
        "converged": ok,
        "wall_time": wall,
        "compile_time": compile_time,
    }


def _bound(value, n: int, default: float) -> np.ndarray:
    """(n,) bounds from None (``default`` everywhere), a scalar or an array."""
    if value is None:
        return np.full(n, default)
    return np.broadcast_to(np.asarray(value, float), (n,)).copy()


def _sparsity(jac_j, hess_j, z0, m: int):
    """(jac rows, jac cols, hess rows, hess cols): the nonzeros of the constraint Jacobian and of
    the Lagrangian Hessian's lower triangle (none without ``hess_j``), the union over z0 and two
    random perturbations of it, at a random multiplier vector (the module docstring)."""
    n = z0.size
    rng = np.random.default_rng(0)
    probes = [z0] + [z0 + rng.normal(scale=0.1, size=n) * (1 + np.abs(z0)) for _ in range(2)]
    lam_probe = rng.normal(size=m)
    jac_nz = np.zeros((m, n), bool)
    hess_nz = np.zeros((n, n), bool)
    for z in probes:
        jac_nz |= np.asarray(jac_j(z)) != 0
        if hess_j is not None:
            hess_nz |= np.asarray(hess_j(z, 1.0, lam_probe)) != 0
    return (*np.nonzero(jac_nz), *np.nonzero(np.tril(hess_nz | hess_nz.T)))


def _set_options(nlp, options: Options, max_iter: int, print_level: int, exact: bool) -> None:
    """qdz's tolerances as IPOPT's (the module docstring), and the caps and output."""
    nlp.add_option("tol", float(options.tol_stationarity))
    nlp.add_option("constr_viol_tol", float(options.tol_violation))
    nlp.add_option("max_iter", int(max_iter))
    nlp.add_option("print_level", int(print_level))
    nlp.add_option("sb", "yes")
    if not exact:
        nlp.add_option("hessian_approximation", "limited-memory")


class _NLP:
    """cyipopt's problem object: the jitted callbacks (f, grad f, constraints, their Jacobian,
    the Lagrangian Hessian) of z and the sparsity structure they are handed over in."""

    def __init__(self, fns, jr, jc, hr, hc):
        self.f, self.grad, self.cons, self.jac, self.hess = fns
        self.jr, self.jc, self.hr, self.hc = jr, jc, hr, hc
        self.iterations = 0

    def intermediate(self, alg_mod, iter_count, *args):
        self.iterations = int(iter_count)
        return True

    def objective(self, z):
        return float(self.f(z))

    def gradient(self, z):
        return np.asarray(self.grad(z))

    def constraints(self, z):
        return np.asarray(self.cons(z))

    def jacobian(self, z):
        return np.asarray(self.jac(z))[self.jr, self.jc]

    def jacobianstructure(self):
        return self.jr, self.jc

    def hessian(self, z, lam, sigma):
        return np.asarray(self.hess(z, sigma, np.asarray(lam)))[self.hr, self.hc]

    def hessianstructure(self):
        return self.hr, self.hc


#: Jitted callbacks per problem (its functions and hooks), so that repeated solves of one NLP, or of
#: specs that differ only in params, compile once per process.
_CALLBACKS: dict = {}


def _call(fn, params, z):
    return fn(z, params)


def _call_hessian(fn, params, z, sigma, lam):
    return fn(z, params, sigma, lam)


def _callbacks(objective, residual, eq, ineq, jac, z0, params):
    """((f, grad f, constraints, their Jacobian, Lagrangian Hessian), (m_e, m_i)), jitted, with
    params an argument."""
    key = (objective, residual, eq, ineq, tuple(sorted(jac.items(), key=lambda kv: kv[0])))
    if key in _CALLBACKS:
        return _CALLBACKS[key]

    def f(z, params):
        return (
            0.5 * jnp.sum(residual(z, params) ** 2)
            if residual is not None
            else objective(z, params)
        )

    if "constraints" in jac:

        def cons(z, params):
            c, g = jac["constraints"](z, params)
            return jnp.concatenate([c, g])

        c0, g0 = jax.eval_shape(lambda z: jac["constraints"](z, params), z0)
        m_e, m_i = c0.shape[0], g0.shape[0]
    else:
        m_e = int(np.size(eq(z0, params))) if eq is not None else 0
        m_i = int(np.size(ineq(z0, params))) if ineq is not None else 0

        def cons(z, params):
            parts = ([eq(z, params)] if eq is not None else []) + (
                [ineq(z, params)] if ineq is not None else []
            )
            return jnp.concatenate(parts) if parts else jnp.zeros(0)

    m = m_e + m_i

    if "constraints_jac" in jac:

        def cons_jac(z, params):
            _, _, Jc, Jg = jac["constraints_jac"](z, params)
            return jnp.concatenate([Jc, Jg])
    else:
        cons_jac = jax.jacfwd(cons)

    def hess_f(z, params):
        if residual is None:
            return jax.hessian(f)(z, params)
        Jr = jac["residual"](z, params) if "residual" in jac else jax.jacfwd(residual)(z, params)
        return Jr.T @ Jr

    def hess_lagrangian(z, params, sigma, lam):
        H = sigma * hess_f(z, params)
        if m == 0:
            return H
        if "lagrangian_hessian" in jac:
            return H + jac["lagrangian_hessian"](z, params, lam[:m_e], lam[m_e:])
        return H + jax.hessian(lambda x: lam @ cons(x, params))(z)

    out = (
        (
            jax.jit(f),
            jax.jit(jax.grad(f)),
            jax.jit(cons),
            jax.jit(cons_jac),
            jax.jit(hess_lagrangian),
        ),
        (m_e, m_i),
    )
    _CALLBACKS[key] = out
    return out


def _text(msg) -> str:
    return msg.decode() if isinstance(msg, bytes) else str(msg)
