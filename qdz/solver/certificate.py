"""The KKT certificate: least-squares multipliers on the active set and the stationarity test,
and the Cholesky solves they and the LM step share."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

#: Relative ridges on the least-squares system of :func:`kkt_certificate`, each tried, the best
#: certificate kept.  The gait NLP has exactly dependent equality rows (the system is singular),
#: where a ridge picks near-minimum-norm multipliers, and also nearly dependent ones (the amble's
#: impact rows: singular values 1e-10 of the largest), whose multipliers a ridge of 1e-12 cuts off
#: and 1e-16 resolves: at IPOPT's amble solution the certificate is 1.6e-2 with 1e-12 alone, 8.8e-5
#: with 1e-16 (docs/decisions.md#solver-certificate-ridges).  A smaller ridge cannot flatter the
#: test: the residual is recomputed with the multipliers used, plus a bound on the rounding of
#: that product.
LS_RIDGES = (1e-12, 1e-14, 1e-16)
#: Steps of iterated Tikhonov refinement of each ridge's multipliers, on its own factorization
#: (:func:`_ls_multipliers`).  The ridged normal equations square J's conditioning; where rows are
#: nearly dependent they leave the fit a residual and can give an active inequality's multiplier
#: the wrong sign, which the certificate charges.  At the amble's valley floor (stationary to
#: 3.3e-7 by an SVD least squares) one solve per ridge certifies 2.3e-4 and the lane stalls at
#: max_outer; two steps certify ~1e-5 (docs/decisions.md#solver-certificate-refinement).  Each
#: step costs one solve with the factorization at hand, no factorization.
LS_REFINE = 2
#: The geodesic acceleration's second difference probes GEODESIC_PROBE times the LM step, at least
#: GEODESIC_PROBE_MIN in typical units (:meth:`_Problem.second_difference`).  0.1: Transtrum &
#: Sethna's choice for the step; 1e-4: the rounding 4 eps |P| / k^2 of a probe that short is ~1e-8
#: of |P| times (step / probe)^2, below the acceleration test's resolution.
GEODESIC_PROBE = 0.1
GEODESIC_PROBE_MIN = 1e-4
#: An inequality or bound within ACTIVE_FACTOR * tol_violation of its limit counts as active in the
#: certificate; its multiplier then carries a complementarity error of at most that times itself.
ACTIVE_FACTOR = 100.0
#: Two active inequality rows whose gradients are opposite to this relative accuracy form a pair
#: (an equality written as two inequalities, like clearance_min = clearance_max): their
#: multipliers may take either sign, since their sum is what acts.
PAIR_TOL = 1e-10


def _lanewise_on_cpu(fn):
    """``fn`` under ``vmap``: on the CPU the lanes one after another (``lax.map``), on other back
    ends one batched call.  The reason: jaxlib's batched CPU LAPACK kernels split the batch over
    XLA's intra-op thread pool and wait for the parts from a pool thread; when two of them run at
    once (the solver's LM step and its multiplier estimate are independent) every pool thread can
    end up waiting, and on a 2-core machine the vmapped gait solve then hangs for good (all
    threads parked in ``jax::ParallelBatchMap``, seen with gdb; jax 0.10.2).  A per-lane call does
    not use the pool."""
    wrapped = jax.custom_batching.custom_vmap(fn)

    @wrapped.def_vmap
    def _vmap(axis_size, in_batched, *args):
        args = [
            a if batched else jnp.broadcast_to(a, (axis_size,) + a.shape)
            for a, batched in zip(args, in_batched)
        ]

        def one_by_one(*args):
            return jax.lax.map(lambda a: fn(*a), args)

        return jax.lax.platform_dependent(*args, cpu=one_by_one, default=jax.vmap(fn)), True

    return functools.wraps(fn)(wrapped)


def _shifted(A, shift):
    """A + diag(shift) (A when shift is None)."""
    if shift is None:
        return A
    i = jnp.arange(A.shape[0])
    return A.at[i, i].add(shift)


@_lanewise_on_cpu
def cholesky_factor(A):
    """The lower Cholesky factor of a symmetric positive definite A (n, n) (NaN where A is not
    positive definite); per lane on the CPU under ``vmap`` (:func:`_lanewise_on_cpu`)."""
    return jax.scipy.linalg.cho_factor(A, lower=True)[0]


@_lanewise_on_cpu
def cholesky_solve_factored(L, b):
    """A^-1 b from A's lower Cholesky factor L (:func:`cholesky_factor`), b (n,) or (n, k)."""
    return jax.scipy.linalg.cho_solve((L, True), b)


def cholesky_solve(A, b):
    """A^-1 b for a symmetric positive definite A (n, n), b (n,) or (n, k), by Cholesky (NaN where A
    is not positive definite)."""
    return cholesky_solve_factored(cholesky_factor(A), b)


def kkt_certificate(grad_f, Jc, Jgi, gi, z, lower, upper, act_tol):
    """See :func:`_ls_multipliers` (the certificate alone)."""
    return _ls_multipliers(grad_f, Jc, Jgi, gi, z, lower, upper, act_tol)[0]


def _ls_multipliers(
    grad_f,
    Jc,
    Jgi,
    gi,
    z,
    lower,
    upper,
    act_tol,
    gram_eq=None,
    ineq_gram=None,
    factor=None,
    solve_factored=None,
):
    """(certificate, lambda (m_e,), nu (m_i + 2 n,)).  The certificate is an upper bound on
    min ||grad f + J_c^T lambda + J_g^T nu - nu_lo + nu_hi||_inf over free lambda and nonnegative
    nu, nu_lo, nu_hi supported on the active rows (g_i > -act_tol, bounds within act_tol): the
    stationarity of the best multipliers, independent of the AL's estimates.

    Least squares over the equality and active inequality rows restricted to the coordinates that
    no active bound holds (a bound's multiplier absorbs its coordinate exactly, if its sign is
    right); then every sign violation is charged to the bound: a bound multiplier of the wrong
    sign leaves its coordinate's residual, and an inequality multiplier m_i < 0 without an active
    opposite partner adds |m_i| ||J_i||_inf (the cost of setting it to zero).

    The multipliers are those least-squares ones made admissible (negative inequality and bound
    multipliers set to zero), in the layout of the solver's nu: inequalities, lower, upper bounds.
    They start the optimality phase after the feasibility phase (:func:`step`).

    The ridged least-squares multipliers lambda = -(A A^T + eps I)^-1 A g (A: the rows with the
    held coordinates zeroed, g the kept gradient) are computed in the primal space, as
    lambda = -A (A^T A + eps I)^-1 g (the same vector: A (A^T A + eps)^-1 = (A A^T + eps)^-1 A).
    A^T A is the Gauss–Newton matrix the step assembles anyway (``gram_eq`` = J_c^T J_c and
    ``ineq_gram(w)`` = J_g^T diag(w) J_g, blockwise for the gait NLP; dense products when not
    given), so the certificate costs one n x n factorization per ridge (:data:`LS_RIDGES`)
    instead of forming and factorizing the (m_e + m_i)-square A A^T: for the gait NLP about
    1.3 GFLOP less per ridge.  ``factor`` / ``solve_factored`` factorize and solve that system
    (default a dense Cholesky; the solver passes its block elimination).

    Each ridge's multipliers are then refined by :data:`LS_REFINE` steps of iterated Tikhonov on
    the same factorization, lambda <- lambda - A (A^T A + eps I)^-1 r with r = g + A^T lambda: the
    residual's component along a singular direction sigma of A shrinks by eps / (sigma^2 + eps) a
    step, so the ridge's bias falls to its power k + 1 while the ridge still damps the directions
    below sqrt(eps)."""
    me, mi = Jc.shape[0], Jgi.shape[0]
    act = gi > -act_tol
    lo_act = jnp.isfinite(lower) & (z - lower <= act_tol)
    hi_act = jnp.isfinite(upper) & (upper - z <= act_tol)
    keep = (~(lo_act | hi_act)).astype(z.dtype)
    rows = jnp.concatenate([Jc, jnp.where(act[:, None], Jgi, 0.0)])
    A = rows * keep[None, :]
    if gram_eq is None:
        gram_eq = Jc.T @ Jc
    if ineq_gram is None:

        def ineq_gram(w):
            return (Jgi * w[:, None]).T @ Jgi

    AtA = (gram_eq + ineq_gram(act.astype(z.dtype))) * keep[:, None] * keep[None, :]
    factor = cholesky_factor if factor is None else factor
    solve_factored = cholesky_solve_factored if solve_factored is None else solve_factored
    # The ridges relative to the largest diagonal entry of A A^T (the rows' squared norms).
    top = jnp.maximum(jnp.max(jnp.sum(A * A, axis=1), initial=0.0), 1.0)
    norms = jnp.max(jnp.abs(Jgi), axis=1, initial=0.0)
    partnered = _partnered(Jgi, act)
    # |fl(rows^T lam) - rows^T lam| <= gamma |rows|^T |lam| (the standard bound for a sum of m
    # terms).
    gamma = (me + mi) * jnp.finfo(z.dtype).eps
    g_kept = grad_f * keep

    def certify(lam):
        return _certify(lam, grad_f, rows, keep, lo_act, hi_act, act, partnered, norms, me, gamma)

    return _best_of_ridges(AtA, A, top, g_kept, factor, solve_factored, certify)


def _best_of_ridges(AtA, A, top, g_kept, factor, solve_factored, certify):
    """The smallest ``certify(lambda)`` over the ridges :data:`LS_RIDGES` (relative to ``top``),
    lambda = -A (A^T A + eps I)^-1 g refined by :data:`LS_REFINE` Tikhonov steps (see
    :func:`_ls_multipliers`)."""
    n = AtA.shape[0]
    best = None
    for rel in LS_RIDGES:
        F = factor(AtA + rel * top * jnp.eye(n, dtype=AtA.dtype))
        lam = -(A @ solve_factored(F, g_kept))
        for _ in range(LS_REFINE):
            lam = lam - A @ solve_factored(F, g_kept + A.T @ lam)
        cand = certify(lam)
        best = (
            cand
            if best is None
            else jax.tree.map(lambda a, b: jnp.where(cand[0] < best[0], a, b), cand, best)
        )
    return best


def _partnered(Jgi, act):
    """(m_i,) bool: the active inequality rows with an active opposite partner (an equality
    written as two inequalities: gradients opposite to :data:`PAIR_TOL`), found by two fixed
    random projections of the rows (exact negatives agree in both)."""
    n, mi = Jgi.shape[1], Jgi.shape[0]
    proj = Jgi @ jax.random.normal(jax.random.PRNGKey(0), (n, 2), Jgi.dtype)
    opposite = jnp.all(
        jnp.abs(proj[:, None, :] + proj[None, :, :])
        <= PAIR_TOL * (jnp.abs(proj[:, None, :]) + jnp.abs(proj[None, :, :]) + 1e-300),
        axis=-1,
    )
    return jnp.any(opposite & act[:, None] & act[None, :] & ~jnp.eye(mi, dtype=bool), axis=1)


def _certify(lam, grad_f, rows, keep, lo_act, hi_act, act, partnered, norms, me, gamma):
    """(certificate, lambda, nu) for the multipliers ``lam`` (see :func:`_ls_multipliers`)."""
    r = grad_f + rows.T @ lam
    err = gamma * (jnp.abs(rows).T @ jnp.abs(lam))  # bounds r's rounding: the test never flatters
    free = jnp.max((jnp.abs(r) + err) * keep, initial=0.0)
    # A lower bound's row is -e_i (multiplier r_i must be >= 0), an upper bound's +e_i (-r_i >= 0).
    wrong = jnp.where(
        lo_act & hi_act,
        0.0,
        jnp.where(
            lo_act, jnp.maximum(0.0, err - r), jnp.where(hi_act, jnp.maximum(0.0, r + err), 0.0)
        ),
    )
    bounds = jnp.max(wrong, initial=0.0)
    m = lam[me:]
    ineq = jnp.sum(jnp.where(act & ~partnered, jnp.maximum(0.0, -m), 0.0) * norms)
    out = jnp.maximum(free, bounds) + ineq
    nu = jnp.concatenate(
        [
            jnp.where(act, jnp.maximum(m, 0.0), 0.0),
            jnp.where(lo_act, jnp.maximum(r, 0.0), 0.0),
            jnp.where(hi_act, jnp.maximum(-r, 0.0), 0.0),
        ]
    )
    ok = jnp.isfinite(out)
    return (jnp.where(ok, out, jnp.inf), jnp.where(ok, lam[:me], 0.0), jnp.where(ok, nu, 0.0))
