"""Implicit derivatives of a converged solve: the derivative of z*(p) by the implicit function
theorem on the KKT conditions, for any problem of :func:`qdz.solver.problem`.

At a solution z* of ``min f(z, p) s.t. c(z, p) = 0, g(z, p) <= 0, lower(p) <= z <= upper(p)``
with the active set fixed, the first-order conditions

    grad_z L(z, p) = grad f + J_c^T lambda + J_A^T nu_A = 0,    c(z, p) = 0,    g_A(z, p) = 0

(A: the active inequalities and bounds) define z*(p) where the KKT matrix [H_L  A^T; A  0] is
nonsingular on the relevant subspace.  Differentiating along a parameter direction dp:

    H_L dz + A^T dmu = -b,   A dz = -a,   b = d/dp (grad_z L) . dp,   a = d/dp (rows of A) . dp

with H_L the exact Hessian of the Lagrangian (the objective's Hessian plus the constraint
curvature at the multipliers, from the problem's ``lagrangian_hessian`` hook).

Dependent rows.  The gait NLP has exactly and nearly dependent active rows (the decomposed
impact's momentum rows; an equality written as two opposite inequalities, T_min = T_max), so A
has no full row rank and [H A^T; A 0] is singular even where z* is unique.  The system is solved
by a null-space method on an SVD A = U S V^T: the rows' range is kept where s_i > RANK_RTOL s_max,

    dz = V_r (-S_r^-1 U_r^T a) + N w,   (N^T H_L N) w = -N^T (b + H_L dz_r),   N = V's other columns

which needs no multiplier derivative and no LICQ.  The dropped part of a (the component of a
along the near-null left singular vectors) is reported per direction as ``inconsistency``: zero
where the dependent rows move together, as exactly dependent rows do.

Uniqueness.  The reduced Hessian N^T H_L N is the second-order sufficient condition's matrix: z* is
a strict, locally unique minimizer (and the derivative exists) where it is positive definite.
Its smallest eigenvalue relative to ||H_L||_F (within sqrt(n) of the largest |eigenvalue|) is
reported (``min_curvature``) and flags SINGULAR below CURVATURE_RTOL, INDEFINITE below
-CURVATURE_RTOL.  A constraint within ``active`` of its limit whose least-squares multiplier is
not clearly positive (below MULTIPLIER_RTOL of the multiplier scale) is weakly active: the
one-sided derivatives differ and WEAKLY_ACTIVE is flagged.  A flagged point's tangents are NaN
(``nan_on_flag``; the flag says why), so a flagged derivative cannot pass for a number.

:func:`solve_implicit` wraps the solve in a ``jax.custom_jvp`` on the parameters: ``jax.jvp``,
``jax.jacfwd`` and (JAX transposes the linear tangent rule) ``jax.grad`` / ``jax.vjp`` of any
function of z* work, and under ``vmap`` each lane has its own factorization.  Dense linear
algebra: at the gait NLP's ~720 variables one SVD and one symmetric eigendecomposition of
n x n matrices, per solve, shared by every tangent.
"""

from __future__ import annotations

import enum
import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from qdz.solver.driver import solve_problem
from qdz.solver.types import Options, Result, Status

#: The Hessian of a prediction's KKT system (:func:`predict`): the objective's alone.  On the
#: 32 x 32 frequency x clearance map, 24 points within 2 grid steps of a seed then converge in 7
#: iterations (median; p95 43), against 49 (p95 121) with no curvature at all, and the
#: analysis compiles in 88 s against several minutes with the constraints' curvature, which
#: does no better (docs/decisions.md#tangent-sweep).
PREDICTION_CURVATURE = "objective"
#: Singular values of the active-constraint Jacobian below RANK_RTOL times the largest count as
#: zero (dependent rows).  The gait NLP's rows are scaled to ~1 and its exactly dependent rows give
#: singular values at round-off, ~1e-16 of the largest; its nearly dependent impact rows give
#: ~1e-10 to 1e-8 (the solver's certificate resolves them at ridges down to 1e-16).  1e-12 keeps
#: them as constraints and drops only the round-off-level directions.
RANK_RTOL = 1e-12
#: The reduced Hessian's smallest eigenvalue below CURVATURE_RTOL times ||H_L||_F counts as zero
#: (a family of solutions: SINGULAR).  Eigenvalues of a matrix of norm ~1 computed in float64
#: carry an error ~1e-15 of it, plus the SVD's null-space error (RANK_RTOL of the rows) leaking
#: H's large entries: 1e-10 stays clear of both.
CURVATURE_RTOL = 1e-10
#: An inequality or bound within ``active`` (an absolute gap, default ACTIVE_GAP) of its limit is
#: near; near rows are solved as equalities.  1e-5: ten times the gait specs' tol_violation
#: (1e-6), so that every row the solver holds at its limit is caught.
ACTIVE_GAP = 1e-5
#: A near row's multiplier below MULTIPLIER_RTOL times the largest multiplier (and at least
#: MULTIPLIER_ATOL) is weakly active.  A strongly active multiplier is well above the noise of a
#: least-squares multiplier of a point that is stationary to the solver's tolerance: 1e-6.
MULTIPLIER_RTOL = 1e-6
MULTIPLIER_ATOL = 1e-12


class Flag(enum.IntFlag):
    """Why a derivative is not given (bits of :attr:`KKTInfo.flags`; 0: none)."""

    NOT_CONVERGED = 1  # the solve's status is not SUCCESS
    WEAKLY_ACTIVE = 2  # a near row with a multiplier ~0: one-sided derivatives differ
    SINGULAR = 4  # the reduced Hessian is singular: z* is one point of a family
    INDEFINITE = 8  # the reduced Hessian has a negative eigenvalue: not a strict minimum
    NONFINITE = 16  # the KKT matrices are not finite


def flag_names(flags) -> list[str]:
    """The names of the bits set in ``flags`` (an int or a 0-d array)."""
    return [f.name for f in Flag if int(flags) & f]


@struct.dataclass
class Thresholds:
    """The tolerances of the KKT analysis (traced; see the module constants for each one's why)."""

    active: float = ACTIVE_GAP
    rank: float = RANK_RTOL
    curvature: float = CURVATURE_RTOL
    multiplier: float = MULTIPLIER_RTOL


@struct.dataclass
class KKTInfo:
    """The KKT analysis at a solution (under vmap every field gains a batch axis).

    Attributes:
      flags: () int, :class:`Flag` bits (0: the derivative exists and is given).
      min_curvature: () the reduced Hessian's smallest eigenvalue over ``hessian_norm`` (+inf
        with no null space: z* is a vertex, fixed by its active rows).
      curvatures: (n,) the reduced Hessian's eigenvalues, ascending, relative as above; +inf
        past ``null_dim``.
      hessian_norm: () ||H_L||_F, the scale of the curvatures.
      null_dim: () int, dimension of the active rows' null space.
      rank: () int, rank of the active rows (RANK_RTOL).
      active: () int, near inequality and bound rows (equalities not counted).
      weak: () int, near rows with multipliers below MULTIPLIER_RTOL.
      stationarity: () ||grad f + A^T mu||_inf / max(1, ||grad f||_inf) at the least-squares
        multipliers mu on the near set.
      lam: (m_e,) equality multipliers; nu: (m_i + 2 n,) inequality and bound multipliers (the
        solver's layout), least squares on the near set.
    """

    flags: jax.Array
    min_curvature: jax.Array
    curvatures: jax.Array
    hessian_norm: jax.Array
    null_dim: jax.Array
    rank: jax.Array
    active: jax.Array
    weak: jax.Array
    stationarity: jax.Array
    lam: jax.Array
    nu: jax.Array

    def flag_names(self) -> list[str]:
        return flag_names(self.flags)


@struct.dataclass
class _System:
    """The factorized KKT system at z* (primal values only; shared by every tangent)."""

    info: KKTInfo
    near_i: jax.Array  # (m_i,) bool
    bound: jax.Array  # (n,) bool, a bound row is in A
    upper: jax.Array  # (n,) bool, that row is the upper bound's
    U: jax.Array  # (m, n)
    s: jax.Array  # (n,)
    Vt: jax.Array  # (n, n)
    range_: jax.Array  # (n,) bool
    H: jax.Array  # (n, n)
    Minv: jax.Array  # (n, n) the reduced Hessian's inverse in V's coordinates (0 off the null)


def _lanewise(fn):
    """``fn`` under ``vmap`` as one call per lane (``lax.map``): jaxlib's batched CPU LAPACK
    kernels can deadlock XLA's intra-op pool on a 2-core machine when two run at once (see
    :func:`qdz.solver.cholesky_factor`); a per-lane call does not use the pool."""
    wrapped = jax.custom_batching.custom_vmap(fn)

    @wrapped.def_vmap
    def _vmap(axis_size, in_batched, *args):
        args = [
            a if b else jnp.broadcast_to(a, (axis_size,) + jnp.shape(a))
            for a, b in zip(args, in_batched)
        ]
        out = jax.lax.map(lambda a: fn(*a), args)
        return out, jax.tree.map(lambda _: True, out)

    return functools.wraps(fn)(wrapped)


@_lanewise
def _svd(A, grad_f, rank_rtol):
    """SVD of A, its numerical range (RANK_RTOL) and the least-squares multipliers mu of
    A^T mu = -grad_f (minimum norm).  Returns (U, s, Vt, range, mu)."""
    U, s, Vt = jnp.linalg.svd(A, full_matrices=False)
    range_ = s > rank_rtol * jnp.max(s, initial=0.0)
    s_inv = jnp.where(range_, 1.0 / jnp.where(range_, s, 1.0), 0.0)
    mu = -(U * s_inv[None, :]) @ (Vt @ grad_f)
    return U, s, Vt, range_, mu


@_lanewise
def _reduced(Vt, range_, H, curvature_rtol):
    """The reduced Hessian N^T H N in V's coordinates (N: V's null columns): its eigenvalues
    ascending (+inf past the null space's dimension) and its pseudo-inverse (zero off the null
    block).  Eigenvalues within ``curvature_rtol`` ||H||_F of zero (a SINGULAR system's family
    directions) are left out of the inverse: a flagged system's tangent is then the
    minimum-norm one along the family, a usable predictor (:func:`predict`), not 1 / round-off."""
    n = H.shape[0]
    null = ~range_
    Hv = Vt @ H @ Vt.T
    Hv = 0.5 * (Hv + Hv.T)
    # The range coordinates get a diagonal above every null eigenvalue (2 ||Hv||_F + 1 bounds
    # them): the matrix is then block diagonal, its first null_dim eigenvalues the reduced ones.
    big = 2.0 * jnp.sqrt(jnp.sum(Hv * Hv)) + 1.0
    both = null[:, None] & null[None, :]
    M = jnp.where(both, Hv, 0.0) + jnp.diag(jnp.where(null, 0.0, big))
    evals, W = jnp.linalg.eigh(M)
    live = jnp.arange(n) < jnp.sum(null)
    h_norm = jnp.sqrt(jnp.sum(H * H))
    invertible = live & (jnp.abs(evals) > curvature_rtol * h_norm)
    inv = jnp.where(invertible, 1.0 / jnp.where(invertible, evals, 1.0), 0.0)
    Minv = jnp.where(both, (W * inv[None, :]) @ W.T, 0.0)
    return jnp.where(live, evals, jnp.inf), Minv


def _rows(Jc, Jgi, near_i, bound):
    """A (m_e + m_i + n, n): the equality rows, the near inequality rows and a unit row per bound
    in A (zero rows elsewhere)."""
    B = jnp.diag(bound.astype(Jc.dtype))
    return jnp.concatenate([Jc, jnp.where(near_i[:, None], Jgi, 0.0), B])


#: The Hessians a KKT system may be built with: the Lagrangian's ('exact', derivatives), or the
#: objective's alone ('objective', predictions: :func:`predict`).
CURVATURES = ("exact", "objective")


def kkt_system(
    build: Callable,
    params,
    z,
    converged=True,
    thresholds: Thresholds | None = None,
    curvature: str = "exact",
):
    """The factorized KKT system at a solution z of ``build(params)`` (see the module docstring);
    ``converged``: the solve's success (a () bool), else NOT_CONVERGED is flagged.  ``curvature``
    (:data:`CURVATURES`): 'exact' for derivatives; 'objective' leaves the constraints' curvature
    out of H_L (a prediction's Hessian, :func:`predict`)."""
    if curvature not in CURVATURES:
        raise ValueError(f"curvature must be one of {CURVATURES}, got {curvature!r}")
    thr = thresholds or Thresholds()
    pr = build(params)
    rows = _near_rows(pr, z, thr)
    U, s, Vt, range_, mu = rows.svd
    # The bound rows do not bend (no curvature).
    H = jax.hessian(pr.f)(z)
    if curvature == "exact":
        H = H + pr.constraint_curvature(z, rows.lam, rows.nu[: rows.mi])
    H = 0.5 * (H + H.T)
    evals, Minv = _reduced(Vt, range_, H, thr.curvature)
    return _analyse(
        pr,
        z,
        thr,
        rows.grad_f,
        rows.A,
        mu,
        rows.lam,
        rows.nu,
        evals,
        H,
        converged,
        rows.near,
        rows.use_hi,
        rows.mi,
        (U, s, Vt, range_, Minv),
    )


@struct.dataclass
class _NearRows:
    """The rows of a KKT analysis at z: A (the equalities, the near inequalities and a unit row
    per near bound), grad f, A's SVD with the least-squares multipliers mu of A^T mu = -grad f
    (``svd``: U, s, Vt, range, mu), and mu in the solver's layout: ``lam`` (m_e,), ``nu``
    (m_i + 2 n,: the inequalities, the lower and the upper bounds).  ``near`` (m_i + 2 n,) the
    near set, ``use_hi`` (n,) a near bound's side, ``mi`` the inequality count."""

    A: jax.Array
    grad_f: jax.Array
    svd: tuple
    lam: jax.Array
    nu: jax.Array
    near: jax.Array
    use_hi: jax.Array
    mi: int = struct.field(pytree_node=False)


def _near_rows(pr, z, thr: Thresholds) -> _NearRows:
    n = z.size
    c, gi, Jc, Jgi = pr.linear_constraints(z)
    g = jnp.concatenate([gi, pr.bound_g(z)])
    me = c.shape[0]
    mi = g.shape[0] - 2 * n
    near = pr.gmask(z) & (g >= -thr.active)
    near_i = near[:mi]
    lo_near, hi_near = near[mi : mi + n], near[mi + n :]
    bound = lo_near | hi_near
    grad_f = jax.grad(pr.f)(z)
    A = _rows(Jc, Jgi, near_i, bound)
    svd = _svd(A, grad_f, thr.rank)
    mu = svd[4]
    lam, nu_i, nu_b = mu[:me], jnp.where(near_i, mu[me : me + mi], 0.0), mu[me + mi :]
    # A bound's row is +e_i: its multiplier is nu_hi for an upper bound and -nu_lo for a lower.
    use_hi = hi_near & (~lo_near | (nu_b >= 0))
    nu = jnp.concatenate(
        [
            nu_i,
            jnp.where(bound & ~use_hi, -nu_b, 0.0),
            jnp.where(bound & use_hi, nu_b, 0.0),
        ]
    )
    return _NearRows(A=A, grad_f=grad_f, svd=svd, lam=lam, nu=nu, near=near, use_hi=use_hi, mi=mi)


def least_squares_multipliers(problem, z, thresholds: Thresholds | None = None):
    """(lam (m_e,), nu (m_i + 2 n,)): the multipliers that best satisfy stationarity at z on its
    near set (least squares, minimum norm; the ones :class:`KKTInfo` reports), in the solver's
    layout.  At a solve's z they are the KKT point's to the primal accuracy, where the solver's
    own (its last augmented-Lagrangian update) carry its stationarity tolerance: what an envelope
    derivative (:mod:`qdz.solver.value`) is taken with.  One SVD; no Hessian."""
    rows = _near_rows(problem, z, thresholds or Thresholds())
    return rows.lam, rows.nu


def _pairs(Ji, near_i):
    """(m_i,) bool: near inequality rows with an opposite near partner (an equality written as two
    inequalities, clearance_min = clearance_max): their multipliers may take either sign."""
    R = jax.random.normal(jax.random.PRNGKey(0), (Ji.shape[1], 2), Ji.dtype)
    proj = Ji @ R
    scale = jnp.abs(proj[:, None, :]) + jnp.abs(proj[None, :, :]) + 1e-300
    opposite = jnp.all(jnp.abs(proj[:, None, :] + proj[None, :, :]) <= 1e-10 * scale, axis=-1)
    other = opposite & near_i[:, None] & near_i[None, :] & ~jnp.eye(Ji.shape[0], dtype=bool)
    return jnp.any(other, axis=1)


def _analyse(pr, z, thr, grad_f, A, mu, lam, nu, evals, H, converged, near, use_hi, mi, fac):
    U, s, Vt, range_, Minv = fac
    n = z.size
    me = lam.shape[0]
    near_i = near[:mi]
    lo_near, hi_near = near[mi : mi + n], near[mi + n :]
    bound = lo_near | hi_near
    gscale = jnp.maximum(1.0, jnp.max(jnp.abs(grad_f), initial=0.0))
    stationarity = jnp.max(jnp.abs(grad_f + A.T @ mu), initial=0.0) / gscale
    # Signed multipliers of the near rows (>= 0 expected); a two-sided row (lower = upper, or a
    # pair of opposite inequalities) acts as an equality and is never weak.
    paired = _pairs(A[me : me + mi], near_i)
    two_sided = lo_near & hi_near
    m_ineq = jnp.where(near_i & ~paired, mu[me : me + mi], jnp.inf)
    m_bound = jnp.where(bound & ~two_sided, jnp.where(use_hi, 1.0, -1.0) * mu[me + mi :], jnp.inf)
    signed = jnp.concatenate([m_ineq, m_bound])
    finite = jnp.isfinite(signed)
    top = jnp.max(jnp.where(finite, jnp.abs(signed), 0.0), initial=0.0)
    top = jnp.maximum(top, jnp.max(jnp.abs(lam), initial=0.0))
    weak = finite & (signed <= jnp.maximum(thr.multiplier * top, MULTIPLIER_ATOL))
    h_scale = jnp.maximum(jnp.sqrt(jnp.sum(H * H)), 1e-300)
    rel = evals / h_scale
    min_curv = rel[0]
    ok_num = jnp.all(jnp.isfinite(A)) & jnp.all(jnp.isfinite(H))
    flags = (
        jnp.where(converged, 0, int(Flag.NOT_CONVERGED))
        | jnp.where(jnp.any(weak), int(Flag.WEAKLY_ACTIVE), 0)
        | jnp.where(jnp.abs(min_curv) <= thr.curvature, int(Flag.SINGULAR), 0)
        | jnp.where(min_curv < -thr.curvature, int(Flag.INDEFINITE), 0)
        | jnp.where(ok_num, 0, int(Flag.NONFINITE))
    )
    info = KKTInfo(
        flags=flags.astype(jnp.int32),
        min_curvature=min_curv,
        curvatures=rel,
        hessian_norm=h_scale,
        null_dim=jnp.sum(~range_),
        rank=jnp.sum(range_),
        active=jnp.sum(near_i) + jnp.sum(bound),
        weak=jnp.sum(weak),
        stationarity=stationarity,
        lam=lam,
        nu=nu,
    )
    return _System(
        info=info,
        near_i=near_i,
        bound=bound,
        upper=use_hi,
        U=U,
        s=s,
        Vt=Vt,
        range_=range_,
        H=H,
        Minv=Minv,
    )


def tangent(build: Callable, params, z, system: _System, dparams, nan_on_flag: bool = True):
    """(dz (n,), inconsistency ()) along ``dparams`` (a tangent of ``params``) from
    :func:`kkt_system`'s factorization.  ``inconsistency``: ||A dz + a|| / max(||a||, 1e-300),
    the part of the active rows' motion that dependent rows cannot follow (~0 where the
    derivative is right).  With ``nan_on_flag`` a flagged system gives NaN."""
    st = system
    info = st.info
    mi = st.near_i.shape[0]

    def stationarity_and_rows(p):
        """(grad_z L, the rows of A's values) at (z, p), from one linearization."""
        pr = build(p)
        c, gi, Jc, Jgi = pr.linear_constraints(z)
        grad = jax.grad(pr.f)(z) + Jc.T @ info.lam + Jgi.T @ info.nu[:mi]
        # A bound row +e_i stands for z_i - bound_i(p).
        lo = jnp.where(jnp.isfinite(pr.lower), pr.lower, 0.0)
        hi = jnp.where(jnp.isfinite(pr.upper), pr.upper, 0.0)
        bounds = jnp.where(st.bound, z - jnp.where(st.upper, hi, lo), 0.0)
        return grad, jnp.concatenate([c, jnp.where(st.near_i, gi, 0.0), bounds])

    _, (b, a) = jax.jvp(stationarity_and_rows, (params,), (dparams,))
    s_inv = jnp.where(st.range_, 1.0 / jnp.where(st.range_, st.s, 1.0), 0.0)
    y_range = -s_inv * (st.U.T @ a)
    dz_range = st.Vt.T @ y_range
    rhs = -(st.Vt @ (b + st.H @ dz_range))
    dz = dz_range + st.Vt.T @ (st.Minv @ rhs)
    resid = st.U @ (st.s * (st.Vt @ dz)) + a
    inconsistency = jnp.sqrt(jnp.sum(resid**2)) / jnp.maximum(jnp.sqrt(jnp.sum(a**2)), 1e-300)
    if nan_on_flag:
        dz = jnp.where(info.flags == 0, dz, jnp.nan)
    return dz, inconsistency


def predict(
    build: Callable,
    params,
    z,
    dparams,
    converged=True,
    thresholds: Thresholds | None = None,
    curvature: str = PREDICTION_CURVATURE,
) -> tuple[jax.Array, KKTInfo]:
    """(z + dz, the :class:`KKTInfo` at z): the first-order prediction of the solution of
    ``build(params + dparams)`` from a solution z of ``build(params)``, a tangent warm start.

    Unlike a derivative, a prediction needs no uniqueness: on a SINGULAR system (a family of
    equally good solutions) the tangent is the minimum-norm one along the family (the reduced
    Hessian's pseudo-inverse, :func:`_reduced`), which keeps the predicted point on the
    first-order continuation of the family.  With the neighbour's multipliers and penalty
    (:class:`qdz.solver.types.WarmStart`) it starts gait 1 of the paper 5 mm of clearance away in
    2 iterations and 20 mm away in 5, against 48 and 75 from the neighbour's z alone
    (docs/decisions.md#tangent-warm-start).

    ``curvature`` (:data:`CURVATURES`): the Hessian of the prediction's KKT system, by default
    the objective's alone (:data:`PREDICTION_CURVATURE`)."""
    system = kkt_system(build, params, z, converged, thresholds, curvature)
    dz, _ = tangent(build, params, z, system, dparams, nan_on_flag=False)
    return z + dz, system.info


def solve_implicit(
    build: Callable,
    z0,
    params,
    options: Options | None = None,
    thresholds: Thresholds | None = None,
    nan_on_flag: bool = True,
) -> tuple[jax.Array, Result, KKTInfo]:
    """Solve ``build(z0, params)`` (a problem of :func:`qdz.solver.problem`; ``build`` must not
    let z0 change the problem's functions or bounds) and return (z*, the :class:`Result`, the
    :class:`KKTInfo`), with z* differentiable with respect to ``params`` by the implicit function
    theorem (module docstring).  The Result and the info carry no derivatives.  Works under jit
    and vmap; ``jax.jvp``, ``jax.jacfwd``, ``jax.grad`` and ``jax.vjp`` of functions of z* with
    respect to ``params`` all work.  Tangents of a flagged solution are NaN with
    ``nan_on_flag`` (the info's ``flags`` say why)."""
    options = options or Options()
    thr = thresholds or Thresholds()
    fixed = jax.lax.stop_gradient(params)
    res = solve_problem(build(z0, fixed), z0, options)

    def at(p):
        return build(z0, p)

    system = kkt_system(at, fixed, res.z, res.status == Status.SUCCESS, thr)
    z = _implicit(at, nan_on_flag, params, jax.lax.stop_gradient((res.z, system)))
    return z, res, system.info


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1))
def _implicit(build, nan_on_flag, params, fixed):
    """z* (``fixed`` = (z*, its :func:`kkt_system`)), with the implicit tangent along params."""
    return fixed[0]


@_implicit.defjvp
def _implicit_jvp(build, nan_on_flag, primals, tangents):
    params, (z, system) = primals
    dz, _ = tangent(build, params, z, system, tangents[0], nan_on_flag)
    return z, dz


def jacobian(build: Callable, params, z, converged=True, thresholds=None) -> tuple[Any, Any, Any]:
    """(dz/dp as a pytree like ``params`` with leaves (n, *leaf.shape), the inconsistency per
    parameter entry likewise, the :class:`KKTInfo`): the full derivative of a solution z of
    ``build(params)`` from one factorization, the tangents of every parameter entry vmapped.
    Not NaN-ed: read the info's flags."""
    system = kkt_system(build, params, z, converged, thresholds)
    leaves, tree = jax.tree.flatten(params)
    sizes = [int(jnp.size(x)) for x in leaves]
    total = sum(sizes)
    eye = jnp.eye(total, dtype=z.dtype)

    def along(e):
        parts, at = [], 0
        for x, k in zip(leaves, sizes):
            parts.append(e[at : at + k].reshape(jnp.shape(x)).astype(jnp.result_type(x)))
            at += k
        return tangent(build, params, z, system, jax.tree.unflatten(tree, parts), False)

    dz, inc = jax.vmap(along)(eye)  # (total, n), (total,)
    out_dz, out_inc, at = [], [], 0
    for x, k in zip(leaves, sizes):
        out_dz.append(jnp.moveaxis(dz[at : at + k], 0, -1).reshape((z.size,) + jnp.shape(x)))
        out_inc.append(inc[at : at + k].reshape(jnp.shape(x)))
        at += k
    return jax.tree.unflatten(tree, out_dz), jax.tree.unflatten(tree, out_inc), system.info
