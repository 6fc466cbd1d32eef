"""One iteration of the augmented-Lagrangian / Levenberg–Marquardt loop: :func:`init`,
:func:`step` and :func:`terminate` (the drivers own the loop, :mod:`qdz.solver.driver`).

:func:`step` linearizes at the iterate (:meth:`qdz.solver.problem._Problem.linearize`) and is
made of separate functions:

* :func:`lm_step`: the LM step, retried with more damping until it is accepted
  (:func:`grow_damping`); each :func:`attempt` factorizes once, adds the geodesic acceleration
  (:func:`geodesic_acceleration`) and tries the step and its halvings (:func:`backtrack`);
* :func:`shrink_damping`: the damping after an accepted step (Nielsen's rule);
* :func:`outer_update`: the multiplier and penalty update and the tests that end the solve;
* :func:`feasibility_start`: the augmented Lagrangian's start after the feasibility phase;
* :func:`merge`: which of those states the iteration returns, with its status.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from qdz.solver.lanes import lane_while
from qdz.solver.problem import _merit, _Problem, _violation
from qdz.solver.types import Linearization, Options, State, Status, WarmStart

RETRIES = ("in-step", "next-step")
#: The values each string option of :class:`Options` may take.
CHOICES = {
    "curvature": ("gauss-newton", "exact"),
    "geodesic_derivative": ("difference", "forward-mode"),
    "retry": RETRIES,
}
#: A step accepted by the ratio test: rho, actual over predicted decrease of the merit, above it.
ACCEPT_RATIO = 1e-4
#: A lane whose inner solve finds no step where ||J^T r||_inf <= LOCAL_INFEASIBILITY_RTOL ||r||_inf
#: (r the violated rows) is at a stationary point of its violation: INFEASIBLE
#: (:func:`locally_infeasible`).  With rows of unit scale a unit step then lowers the violation by
#: at most 1e-6 of itself to first order.  Not ``tol_stationarity``: the AL stops short of the
#: violation's own stationary point by the multipliers' lag, and c = x^2 + 1 ends at
#: x = -5.4e-8 (||J^T r|| = 1.1e-7 of ||r||) under the textbook suite's tol_stationarity 1e-7.
LOCAL_INFEASIBILITY_RTOL = 1e-6
#: A step no larger than TINY_STEP (1 + ||z||_inf) in every coordinate ends the inner solve.
TINY_STEP = 1e-15


class Iterate(NamedTuple):
    """What the parts of one :func:`step` read: the problem, the state, its linearization, the
    inequalities g_ineq (m_i,) at z, the finite rows' mask (m_i + 2 n,) of g, and the objective's
    weight wf () (0 in the feasibility phase, else 1)."""

    problem: _Problem
    s: State
    lin: Linearization
    gi: jax.Array
    mask: jax.Array
    wf: jax.Array


@struct.dataclass
class Attempt:
    """One LM attempt at one damping, for n variables, m_e equalities and m_i inequalities.

    Attributes:
      dz: (n,) the step taken (a rejected attempt: its full step, the stall test's size).
      rho: () actual over predicted decrease of the merit.
      accept: () bool, the step is accepted.
      factor_ok: () bool, the LM system was positive definite (the step is finite).
      full: () bool, the full step was taken (not a halving).
      f: () f at z + dz.  violation: () the max violation there.
      c: (m_e,) c at z + dz.  gi: (m_i,) g_ineq there (zeros when no trial was made)."""

    dz: jax.Array
    rho: jax.Array
    accept: jax.Array
    factor_ok: jax.Array
    full: jax.Array
    f: jax.Array
    violation: jax.Array
    c: jax.Array
    gi: jax.Array


@struct.dataclass
class Retries:
    """The retry loop's carry: ``tries`` () int dampings tried, the next ``delta`` () and the
    next rejection's growth ``factor`` (), and the last :class:`Attempt`."""

    tries: jax.Array
    delta: jax.Array
    factor: jax.Array
    attempt: Attempt


@struct.dataclass
class Trial:
    """The backtracking loop's carry: ``k`` () int trials made, the last step length ``t`` (),
    and that trial's rho, ok (accepted), f, violation, c and g_ineq (as in :class:`Attempt`)."""

    k: jax.Array
    t: jax.Array
    rho: jax.Array
    ok: jax.Array
    f: jax.Array
    violation: jax.Array
    c: jax.Array
    gi: jax.Array


def init(problem: _Problem, z0, options: Options, warm: WarmStart | None = None) -> State:
    """The initial state at z0: multipliers zero and penalty mu0, or with ``warm`` the
    neighbour's multipliers and penalty, the feasibility phase skipped, the first inner
    tolerance ``warm.omega`` (:class:`qdz.solver.types.WarmStart`) and every inner solve capped
    at ``warm.max_inner`` iterations (at most ``max_inner``).  Nothing is evaluated here:
    the first :func:`step` linearizes at z0 and finds f, the violation and whether they are
    finite there (NONFINITE), so the state's ``violation`` is +inf and its ``objective`` NaN
    until then.  That is one evaluation of the constraints fewer in the compiled program (two in
    a pool's): on the gait NLP a fifth of the program's instructions."""
    z0 = jnp.asarray(z0, dtype=jnp.result_type(float))
    c, g = jax.eval_shape(problem.cg, z0)
    mi = g.shape[0] - 2 * z0.shape[-1]  # g holds the inequalities, then the 2 n bound rows
    zero = jnp.zeros((), jnp.int32)
    lam = jnp.zeros(c.shape, z0.dtype)
    nu = jnp.zeros(g.shape, z0.dtype)
    mu = jnp.asarray(options.mu0, z0.dtype)
    omega = jnp.asarray(options.omega0, z0.dtype)
    phase = jnp.asarray(0 if options.feasibility_first else 1, jnp.int32)
    inner_cap = jnp.asarray(options.max_inner, jnp.int32)
    if warm is not None:
        # A lane whose warm penalty is NaN keeps the cold values above (a batch of warm and cold
        # lanes shares one program).
        on = jnp.isfinite(jnp.asarray(warm.mu, z0.dtype))
        lam = jnp.where(on, jnp.broadcast_to(jnp.asarray(warm.lam, z0.dtype), c.shape), lam)
        # A bound's multiplier is zero where the bound is infinite (the merit masks those rows).
        nu_warm = jnp.maximum(jnp.asarray(warm.nu, z0.dtype), 0.0)
        nu = jnp.where(on, jnp.where(problem.gmask(z0), nu_warm, 0.0), nu)
        mu_warm = jnp.clip(jnp.asarray(warm.mu, z0.dtype), options.mu0, options.mu_max)
        mu = jnp.where(on, mu_warm, mu)
        omega_warm = jnp.maximum(jnp.asarray(warm.omega, z0.dtype), options.tol_stationarity)
        omega = jnp.where(on, omega_warm, omega)
        phase = jnp.where(on, 1, phase).astype(jnp.int32)
        cap = jnp.minimum(jnp.asarray(warm.max_inner, jnp.int32), options.max_inner)
        inner_cap = jnp.where(on, cap, inner_cap)
    return State(
        z=z0,
        lam=lam,
        nu=nu,
        mu=mu,
        delta=jnp.asarray(options.delta0, z0.dtype),
        delta_factor=jnp.asarray(2.0, z0.dtype),
        omega=omega,
        violation=jnp.asarray(jnp.inf, z0.dtype),
        violation_ref=jnp.asarray(jnp.inf, z0.dtype),
        objective=jnp.asarray(jnp.nan, z0.dtype),
        eq_values=jnp.full(c.shape, jnp.nan, z0.dtype),
        ineq_values=jnp.full((mi,), jnp.nan, z0.dtype),
        stationarity=jnp.asarray(jnp.inf, z0.dtype),
        accepted=jnp.asarray(False),
        inner=zero,
        outer=zero,
        iterations=zero,
        factorizations=zero,
        status=jnp.asarray(Status.RUNNING, jnp.int32),
        phase=phase,
        tries=zero,
        inner_cap=inner_cap,
    )


def check_options(options: Options) -> None:
    """ValueError for a string option outside :data:`CHOICES` that :func:`step` reads."""
    if options.geodesic_derivative not in CHOICES["geodesic_derivative"]:
        raise ValueError(
            "geodesic_derivative must be 'difference' or 'forward-mode', "
            f"got {options.geodesic_derivative!r}"
        )
    if options.retry not in RETRIES:
        raise ValueError(f"retry must be one of {', '.join(RETRIES)}, got {options.retry!r}")


def step(problem: _Problem, state: State, options: Options) -> State:
    """One iteration: an LM step on the merit, or, when the inner solve is done, an outer update.
    With ``options.retry == 'next-step'`` one damping of an iteration (see :class:`Options`):
    a rejected attempt that the iteration would retry returns the state with the next damping,
    the iteration not yet counted."""
    check_options(options)
    s = state
    mask = problem.gmask(s.z)
    wf = (s.phase == 1).astype(s.z.dtype)
    lin = problem.linearize(
        s.z, s.lam, s.nu, s.mu, mask, options.curvature, options.tol_violation, wf
    )
    it = Iterate(problem, s, lin, lin.g[: lin.act_i.shape[0]], mask, wf)
    scale = damping_scale(problem, lin.H)
    feasible = lin.viol <= options.tol_violation
    ends_inner = ends_inner_solve(s, lin, feasible, options)
    retries, more = lm_step(it, scale, ends_inner, options)
    att = retries.attempt
    # A step that moves no coordinate of z ends the inner solve as well.
    tiny = jnp.max(jnp.abs(att.dz), initial=0.0) <= TINY_STEP * (
        1.0 + jnp.max(jnp.abs(s.z), initial=0.0)
    )
    delta, factor = shrink_damping(retries, options)
    lm = s.replace(
        z=jnp.where(att.accept, s.z + att.dz, s.z),
        delta=delta,
        delta_factor=factor,
        accepted=s.accepted | att.accept,
        inner=s.inner + 1,
        iterations=s.iterations + 1,
    )
    outer, converged = outer_update(s, lin, options)
    start = feasibility_start(s, lin, feasible, converged, options)
    # An inner solve that ends in the feasibility phase (0) starts the augmented Lagrangian.
    outer = jax.tree.map(lambda a, b: jnp.where(s.phase == 0, a, b), start, outer)
    return merge(it, lm, outer, ends_inner | (tiny & att.factor_ok), retries, more, options)


def terminate(state: State) -> jax.Array:
    """True when the lane is done."""
    return state.status != Status.RUNNING


def damping_scale(problem: _Problem, H) -> jax.Array:
    """(n,) the damping's diagonal D = max(|H_ii|, 1 / typical_i^2): the LM system is
    H + delta D."""
    dH = jnp.abs(jnp.diag(H))
    return jnp.maximum(dH, 1.0 / problem.typical**2)


def ends_inner_solve(s: State, lin: Linearization, feasible, options: Options) -> jax.Array:
    """Whether this iteration ends the inner solve, known from the linearization alone: then it
    makes an outer update instead of a step, and no LM system is solved for it.  In the
    feasibility phase (phase 0) at a feasible point or after ``max_feasibility`` iterations, then
    at stationarity ``omega``; always after ``s.inner_cap`` iterations (``max_inner``, or a warm
    start's own :attr:`~qdz.solver.types.WarmStart.max_inner`) or at ``delta_max``.  With
    ``retry='next-step'`` it is decided at the iteration's first call, with its damping (a later
    call's ``s.delta`` is a retry's)."""
    ends = (
        jnp.where(
            s.phase == 0,
            feasible | (s.inner >= options.max_feasibility),
            lin.stationarity <= s.omega,
        )
        | (s.inner >= s.inner_cap)
        | (s.delta >= options.delta_max)
    )
    if options.retry == "next-step":
        ends = ends & (s.tries == 0)
    return ends


def lm_step(it: Iterate, scale, ends_inner, options: Options) -> tuple[Retries, jax.Array | None]:
    """The LM step, retried with more damping (:func:`grow_damping`) until accepted, at most
    ``max_tries`` dampings and below ``delta_max``; none when ``ends_inner``.  Returns the retry
    loop's last carry and, with ``retry='next-step'`` (one attempt per call), whether the
    iteration is to be retried by the next call (else None).  Under vmap the retries run only on
    the lanes still retrying (:mod:`qdz.solver.lanes`), not on the whole batch."""
    s, lin = it.s, it.lin

    def again(r: Retries):
        return (
            ~r.attempt.accept
            & (r.tries < options.max_tries)
            & (r.delta < options.delta_max)
            & ~ends_inner
        )

    def retry(r: Retries) -> Retries:
        att = attempt(it, scale, r.delta, options)
        delta, factor = grow_damping(att.accept, r.delta, r.factor)
        return Retries(r.tries + 1, delta, factor, att)

    zero = jnp.zeros_like(s.z)
    first = Retries(
        jnp.zeros((), jnp.int32),
        s.delta,
        s.delta_factor,
        Attempt(
            zero,
            jnp.zeros_like(s.delta),
            jnp.asarray(False),
            jnp.asarray(False),
            jnp.asarray(True),
            lin.f,
            lin.viol,
            lin.c,
            it.gi,
        ),
    )
    if options.retry == "next-step":  # one attempt (none when the iteration makes an outer update)
        out = lane_while(lambda r: (r.tries == 0) & ~ends_inner, retry, first)
        # The loop's own test, on the iteration's tries so far.
        return out, again(out.replace(tries=s.tries + out.tries))
    return lane_while(again, retry, first), None


def grow_damping(accept, delta, factor):
    """(delta, factor) for the next attempt: kept after an accepted step; after a rejected one
    delta grows by ``factor``, which doubles on each consecutive rejection."""
    return jnp.where(accept, delta, delta * factor), jnp.where(accept, factor, factor * 2.0)


def shrink_damping(r: Retries, options: Options):
    """(delta, factor) after the iteration's attempts: after an accepted full step delta shrinks
    by max(``delta_shrink``, 1 - (2 rho - 1)^3) (Nielsen's rule), not below ``delta_min``, and the
    growth factor resets to 2; a shortened step keeps delta; a rejected iteration keeps the grown
    delta and factor of :func:`grow_damping`."""
    att = r.attempt
    delta_acc = jnp.where(
        att.full,
        r.delta * jnp.maximum(options.delta_shrink, 1.0 - (2.0 * att.rho - 1.0) ** 3),
        r.delta,
    )
    delta = jnp.where(att.accept, jnp.maximum(delta_acc, options.delta_min), r.delta)
    return delta, jnp.where(att.accept, 2.0, r.factor)


def attempt(it: Iterate, scale, delta, options: Options) -> Attempt:
    """One factorization of H + delta D and the step it gives: v = -(H + delta D)^-1 grad Phi,
    with the geodesic acceleration a (``options.geodesic``), tried along t v + t^2 / 2 a at
    t = 1, 1/2, ... (:func:`backtrack`).  A failed factorization is a rejected step."""
    # H + delta diag(scale), formed inside the factorization: the elimination reads only H's
    # blocks, so the 721 x 721 sum is never materialized (the same sums, bit for bit).
    problem, H, grad = it.problem, it.lin.H, it.lin.grad
    F = problem.factor(H, delta * scale)
    v = -problem.solve_factored(F, grad)
    factor_ok = jnp.all(jnp.isfinite(v))
    v = jnp.where(factor_ok, v, 0.0)
    gv, vHv = grad @ v, v @ H @ v
    if options.geodesic:
        a, ga, vHa, aHa = geodesic_acceleration(it, F, v, scale, options)
    else:
        a = jnp.zeros_like(v)
        ga = vHa = aHa = jnp.zeros_like(gv)
    model = (gv, ga, vHv, vHa, aHa)
    tr = backtrack(it, v, a, model, factor_ok, options)
    t = jnp.where(tr.ok, tr.t, 1.0)  # a rejected attempt reports its full step (the stall test's)
    return Attempt(
        t * v + 0.5 * t**2 * a, tr.rho, tr.ok, factor_ok, t == 1.0, tr.f, tr.violation, tr.c, tr.gi
    )


def geodesic_acceleration(it: Iterate, F, v, scale, options: Options):
    """(a, grad . a, v^T H a, a^T H a): the geodesic acceleration a = -A^-1 J_R^T R''(v, v) on the
    step's factorization F of A (the module docstring of :mod:`qdz.solver`), zero where
    2 ||a||_D > ``geodesic_alpha`` ||v||_D or a is not finite."""
    problem, s, lin = it.problem, it.s, it.lin
    if options.geodesic_derivative == "difference":
        at_z = (lin.r, lin.c, it.gi)  # (r, c, g_ineq) at z
        r2, c2, g2 = problem.second_difference(s.z, v, at_z)
    else:
        r2, c2, g2 = problem.second_directional(s.z, v)
    rhs = s.mu * (lin.Jc.T @ c2 + lin.Jgi.T @ (lin.act_i * g2))
    if r2 is not None:
        rhs = rhs + it.wf * (lin.Jr.T @ r2)
    a = -problem.solve_factored(F, rhs)  # the same factorization
    norm_v = jnp.sqrt(jnp.sum(scale * v * v))
    use = jnp.all(jnp.isfinite(a)) & (
        2.0 * jnp.sqrt(jnp.sum(scale * a * a)) <= options.geodesic_alpha * norm_v
    )
    a = jnp.where(use, a, 0.0)
    H = lin.H
    return a, lin.grad @ a, (H @ v) @ a, a @ H @ a


def backtrack(it: Iterate, v, a, model, factor_ok, options: Options) -> Trial:
    """The full step t = 1 along t v + t^2 / 2 a, then up to ``backtrack`` halvings of t (merit
    evaluations, no new factorization), the first acceptable one kept: one trial in the program,
    not a separate batch of halvings.  Under vmap only the lanes whose step is still rejected
    evaluate the next halving (:mod:`qdz.solver.lanes`).  ``model``: (grad . v, grad . a, v^T H v,
    v^T H a, a^T H a), the quadratic model's coefficients."""

    def shorter(tr: Trial) -> Trial:
        t = jnp.where(tr.k == 0, 1.0, 0.5 * tr.t)
        return Trial(tr.k + 1, t, *trial(it, v, a, model, factor_ok, t))

    def rejected(tr: Trial):
        return (tr.k == 0) | (~tr.ok & factor_ok & (tr.k <= options.backtrack))

    gv = model[0]
    zero = jnp.zeros_like(gv)
    first = Trial(
        jnp.zeros((), jnp.int32),
        jnp.ones_like(gv),
        zero,
        jnp.asarray(False),
        zero,
        zero,
        jnp.zeros_like(it.lin.c),
        jnp.zeros_like(it.gi),
    )
    return lane_while(rejected, shorter, first)


def trial(it: Iterate, v, a, model, factor_ok, t):
    """(rho, ok, f, violation, c, g_ineq) of the step dz = t v + t^2 / 2 a: the ratio rho of the
    merit's actual to the quadratic model's predicted decrease, -(grad . dz + dz^T H dz / 2), and
    whether the step is accepted (rho > :data:`ACCEPT_RATIO`)."""
    problem, s, lin, mask = it.problem, it.s, it.lin, it.mask
    gv, ga, vHv, vHa, aHa = model
    dz = t * v + 0.5 * t**2 * a
    f_t = problem.f(s.z + dz)
    c_t, g_t = problem.cg(s.z + dz)
    merit_trial = _merit(it.wf * f_t, c_t, g_t, s.lam, s.nu, s.mu, mask)
    predicted = -(t * gv + 0.5 * t**2 * ga + 0.5 * (t**2 * vHv + t**3 * vHa + 0.25 * t**4 * aHa))
    rho = (lin.merit - merit_trial) / jnp.where(predicted > 0, predicted, jnp.inf)
    ok = factor_ok & jnp.isfinite(merit_trial) & (predicted > 0) & (rho > ACCEPT_RATIO)
    return rho, ok, f_t, _violation(c_t, g_t, mask), c_t, g_t[: lin.act_i.shape[0]]


def violation_gradient(lin: Linearization) -> jax.Array:
    """(n,) the gradient of half the squared violation, J_c^T c + J_g^T max(g, 0), at the
    linearization's z (a bound's row is -e_i for the lower, +e_i for the upper; an infinite
    bound's g is -1, so it adds nothing)."""
    n = lin.grad.shape[0]
    mi = lin.Jgi.shape[0]
    gp = jnp.maximum(lin.g, 0.0)
    return lin.Jc.T @ lin.c + lin.Jgi.T @ gp[:mi] - gp[mi : mi + n] + gp[mi + n :]


def locally_infeasible(lin: Linearization, options: Options) -> jax.Array:
    """Whether z is a stationary point of the violation that does not satisfy the constraints:
    the violation above ``tol_infeasible`` and ||J^T r||_inf at most
    :data:`LOCAL_INFEASIBILITY_RTOL` times ||r||_inf (r: the equalities and the violated
    inequalities and bounds), so that no step reduces the violation to first order.  IPOPT's
    "local infeasibility"; where the inner solve then finds no step, the lane ends INFEASIBLE
    rather than STALLED (c = x^2 + 1 near x = 0: the least violation, where J_c -> 0)."""
    r = jnp.concatenate([lin.c, jnp.maximum(lin.g, 0.0)])
    r_norm = jnp.max(jnp.abs(r), initial=0.0)
    grad = jnp.max(jnp.abs(violation_gradient(lin)), initial=0.0)
    return (lin.viol > options.tol_infeasible) & (grad <= LOCAL_INFEASIBILITY_RTOL * r_norm)


def outer_update(s: State, lin: Linearization, options: Options) -> tuple[State, jax.Array]:
    """(the state after an outer update, converged).  lambda += mu c, nu = max(0, nu + mu g); mu
    grows by ``mu_growth`` (to ``mu_max``) while the violation is above tolerance and fell below
    ``eta`` times the last one; omega tightens by 10.  The status: SUCCESS at a KKT point,
    INFEASIBLE or STALLED when stuck at the penalty cap (STALLED at a violation at most
    ``tol_infeasible``); when the inner solve found no acceptable step, INFEASIBLE at a
    stationary point of the violation (:func:`locally_infeasible`), else STALLED."""
    viol = lin.viol
    converged = (viol <= options.tol_violation) & (lin.stationarity <= options.tol_stationarity)
    at_cap = s.mu >= options.mu_max
    stagnant = viol > (1.0 - options.infeasible_progress) * s.violation_ref
    stuck = at_cap & stagnant & (viol > options.tol_violation)
    no_step = (s.delta >= options.delta_max) & ~s.accepted & ~converged
    # Stuck at a violation this small is ill-conditioning near a feasible point, not evidence of
    # infeasibility: it ends STALLED, not INFEASIBLE.
    infeasible = (stuck & (viol > options.tol_infeasible)) | (
        no_step & locally_infeasible(lin, options)
    )
    stalled = (no_step | stuck) & ~infeasible
    # The penalty grows only while the iterate is infeasible: once the violation is within
    # tolerance, a larger mu buys nothing and makes the inner problem and the multiplier estimate
    # lambda + mu c ill-conditioned (the outer updates then refine the multipliers at fixed mu).
    grow = (viol > options.eta * s.violation_ref) & (viol > options.tol_violation)
    outer = s.replace(
        lam=lin.lam_new,
        nu=lin.nu_new,
        mu=jnp.where(grow, jnp.minimum(s.mu * options.mu_growth, options.mu_max), s.mu),
        omega=jnp.maximum(s.omega * 0.1, options.tol_stationarity),
        violation_ref=jnp.where(grow, jnp.minimum(viol, s.violation_ref), viol),
        accepted=jnp.asarray(False),
        inner=jnp.zeros((), jnp.int32),
        outer=s.outer + 1,
        delta=jnp.minimum(s.delta, options.delta0),
        delta_factor=jnp.asarray(2.0, s.delta.dtype),
    )
    status = jnp.select(
        [converged, infeasible, stalled],
        [Status.SUCCESS, Status.INFEASIBLE, Status.STALLED],
        Status.RUNNING,
    )
    return outer.replace(status=jnp.asarray(status, jnp.int32)), converged


def feasibility_start(s: State, lin: Linearization, feasible, converged, options: Options) -> State:
    """The end of the feasibility phase (least squares on the constraints alone): the augmented
    Lagrangian starts from the feasible point with the least-squares multipliers of the
    certificate (or from where the phase stagnated, with its multipliers)."""
    return s.replace(
        lam=jnp.where(feasible, lin.ls_lam, s.lam),
        nu=jnp.where(feasible, lin.ls_nu, s.nu),
        phase=jnp.ones((), jnp.int32),
        omega=jnp.asarray(options.omega0, s.omega.dtype),
        violation_ref=lin.viol,
        accepted=jnp.asarray(False),
        inner=jnp.zeros((), jnp.int32),
        outer=s.outer + 1,
        delta=jnp.minimum(s.delta, options.delta0),
        delta_factor=jnp.asarray(2.0, s.delta.dtype),
        status=jnp.asarray(jnp.where(converged, Status.SUCCESS, Status.RUNNING), jnp.int32),
    )


def merge(
    it: Iterate,
    lm: State,
    outer: State,
    inner_done,
    r: Retries,
    more,
    options: Options,
) -> State:
    """The iteration's new state: the outer update's where the inner solve is done, else the LM
    step's; f, the violation and the constraint values at the new z (the accepted trial's, whose
    merit evaluated them, else z's own); NONFINITE and MAX_ITERATIONS.  With ``more`` (a rejected
    attempt the iteration retries, ``retry='next-step'``) only the damping and the counts move
    on.  A lane that is done stays frozen."""
    s, lin, att = it.s, it.lin, r.attempt
    new = jax.tree.map(lambda a, b: jnp.where(inner_done, a, b), outer, lm)
    moved = att.accept & ~inner_done
    new = new.replace(
        violation=jnp.where(moved, att.violation, lin.viol),
        objective=jnp.where(moved, att.f, lin.f),
        eq_values=jnp.where(moved, att.c, lin.c),
        ineq_values=jnp.where(moved, att.gi, it.gi),
        stationarity=lin.stationarity,
        factorizations=s.factorizations + r.tries,
    )
    capped = (new.iterations >= options.max_iter) | (new.outer >= options.max_outer)
    status = jnp.where(
        ~lin.finite,
        Status.NONFINITE,
        jnp.where((new.status == Status.RUNNING) & capped, Status.MAX_ITERATIONS, new.status),
    )
    new = new.replace(status=jnp.asarray(status, jnp.int32), tries=jnp.zeros((), jnp.int32))
    if more is not None:
        pending = s.replace(
            delta=r.delta,
            delta_factor=r.factor,
            tries=s.tries + r.tries,
            factorizations=s.factorizations + r.tries,
        )
        new = jax.tree.map(lambda a, b: jnp.where(more, a, b), pending, new)
    return jax.tree.map(lambda old, nw: jnp.where(s.status == Status.RUNNING, nw, old), s, new)
