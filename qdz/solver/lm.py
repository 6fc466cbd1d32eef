"""One iteration of the augmented-Lagrangian / Levenberg–Marquardt loop: init, step, terminate."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from qdz.solver.lanes import lane_while
from qdz.solver.problem import _merit, _Problem, _violation
from qdz.solver.types import Options, State, Status


def init(problem: _Problem, z0, options: Options) -> State:
    """The initial state at z0 (multipliers zero, penalty mu0).  Nothing is evaluated here: the
    first :func:`step` linearizes at z0 and finds f, the violation and whether they are finite
    there (NONFINITE), so the state's ``violation`` is +inf and its ``objective`` NaN until then.
    One evaluation of the constraints fewer in the compiled program (two in a pool's): on the gait
    NLP it was a fifth of the program's instructions (BENCHMARKS.md, session 24)."""
    z0 = jnp.asarray(z0, dtype=jnp.result_type(float))
    c, g = jax.eval_shape(problem.cg, z0)
    mi = g.shape[0] - 2 * z0.shape[-1]  # g holds the inequalities, then the 2 n bound rows
    lam = jnp.zeros(c.shape, z0.dtype)
    nu = jnp.zeros(g.shape, z0.dtype)
    mu = jnp.asarray(options.mu0, z0.dtype)
    zero = jnp.zeros((), jnp.int32)
    return State(
        z=z0,
        lam=lam,
        nu=nu,
        mu=mu,
        delta=jnp.asarray(options.delta0, z0.dtype),
        delta_factor=jnp.asarray(2.0, z0.dtype),
        omega=jnp.asarray(options.omega0, z0.dtype),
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
        phase=jnp.asarray(0 if options.feasibility_first else 1, jnp.int32),
        tries=zero,
    )


RETRIES = ("in-step", "next-step")
#: The values each string option of :class:`Options` may take.
CHOICES = {
    "curvature": ("gauss-newton", "exact"),
    "geodesic_derivative": ("difference", "forward-mode"),
    "retry": RETRIES,
}


def step(problem: _Problem, state: State, options: Options) -> State:
    """One iteration: an LM step on the merit, or, when the inner solve is done, an outer update.
    With ``options.retry == 'next-step'`` one damping of an iteration (see :class:`Options`):
    a rejected attempt that the iteration would retry returns the state with the next damping,
    the iteration not yet counted."""
    if options.geodesic_derivative not in ("difference", "forward-mode"):
        raise ValueError(
            "geodesic_derivative must be 'difference' or 'forward-mode', "
            f"got {options.geodesic_derivative!r}"
        )
    if options.retry not in RETRIES:
        raise ValueError(f"retry must be one of {', '.join(RETRIES)}, got {options.retry!r}")
    next_step = options.retry == "next-step"
    s = state
    mask = problem.gmask(s.z)
    wf = (s.phase == 1).astype(s.z.dtype)
    lin = problem.linearize(
        s.z, s.lam, s.nu, s.mu, mask, options.curvature, options.tol_violation, wf
    )
    grad, H = lin["grad"], lin["H"]
    mi = lin["act_i"].shape[0]  # the inequalities without the bounds
    gi = lin["g"][:mi]

    # ---- LM step, retried with more damping until accepted (at most max_tries) ----------------
    dH = jnp.abs(jnp.diag(H))
    scale = jnp.maximum(dH, 1.0 / problem.typical**2)

    def attempt(delta):
        # H + delta diag(scale), formed inside the factorization: the elimination reads only
        # H's blocks, so the 721 x 721 sum is never materialized (the same sums, bit for bit).
        F = problem.factor(H, delta * scale)
        v = -problem.solve_factored(F, grad)
        factor_ok = jnp.all(jnp.isfinite(v))
        v = jnp.where(factor_ok, v, 0.0)
        gv, vHv = grad @ v, v @ H @ v
        if options.geodesic:
            # Geodesic acceleration: the step t v + t^2 / 2 a follows the merit's residual R along
            # its second directional derivative, a = -A^-1 J_R^T R''(v, v) (module docstring).
            if options.geodesic_derivative == "difference":
                at_z = (lin["r"], lin["c"], gi)  # (r, c, g_ineq) at z
                r2, c2, g2 = problem.second_difference(s.z, v, at_z)
            else:
                r2, c2, g2 = problem.second_directional(s.z, v)
            rhs = s.mu * (lin["Jc"].T @ c2 + lin["Jgi"].T @ (lin["act_i"] * g2))
            if r2 is not None:
                rhs = rhs + wf * (lin["Jr"].T @ r2)
            a = -problem.solve_factored(F, rhs)  # the same factorization
            norm_v = jnp.sqrt(jnp.sum(scale * v * v))
            use = jnp.all(jnp.isfinite(a)) & (
                2.0 * jnp.sqrt(jnp.sum(scale * a * a)) <= options.geodesic_alpha * norm_v
            )
            a = jnp.where(use, a, 0.0)
            ga, vHa, aHa = grad @ a, (H @ v) @ a, a @ H @ a
        else:
            a = jnp.zeros_like(v)
            ga = vHa = aHa = jnp.zeros_like(gv)

        def trial(t):  # rho, acceptance, f and violation of the step t v + t^2 / 2 a
            dz = t * v + 0.5 * t**2 * a
            f_t = problem.f(s.z + dz)
            c_t, g_t = problem.cg(s.z + dz)
            merit_trial = _merit(wf * f_t, c_t, g_t, s.lam, s.nu, s.mu, mask)
            # The quadratic model's decrease at dz: -(grad . dz + dz^T H dz / 2).
            predicted = -(
                t * gv + 0.5 * t**2 * ga + 0.5 * (t**2 * vHv + t**3 * vHa + 0.25 * t**4 * aHa)
            )
            rho = (lin["merit"] - merit_trial) / jnp.where(predicted > 0, predicted, jnp.inf)
            ok = factor_ok & jnp.isfinite(merit_trial) & (predicted > 0) & (rho > 1e-4)
            return rho, ok, f_t, _violation(c_t, g_t, mask), c_t, g_t[:mi]

        # The full step, then up to ``backtrack`` halvings along the same path (merit evaluations,
        # no new factorization), the first acceptable one kept: one trial in the program, not a
        # separate batch of halvings (BENCHMARKS.md, session 13).  Under vmap only the lanes whose
        # step is still rejected evaluate the next halving (qdz.lanes).
        def shorter(carry):
            k, t, *_ = carry
            t = jnp.where(k == 0, 1.0, 0.5 * t)
            return (k + 1, t, *trial(t))

        def rejected(carry):
            k, _, _, ok, *_ = carry
            return (k == 0) | (~ok & factor_ok & (k <= options.backtrack))

        zero = jnp.zeros_like(gv)
        _, t, rho, ok, f_t, viol_t, c_t, gi_t = lane_while(
            rejected,
            shorter,
            (
                jnp.zeros((), jnp.int32),
                jnp.ones_like(gv),
                zero,
                jnp.asarray(False),
                zero,
                zero,
                jnp.zeros_like(lin["c"]),
                jnp.zeros_like(gi),
            ),
        )
        t = jnp.where(
            ok, t, 1.0
        )  # a rejected attempt reports its full step (the stall test's size)
        return t * v + 0.5 * t**2 * a, rho, ok, factor_ok, t == 1.0, f_t, viol_t, c_t, gi_t

    def retry(carry):
        tries, delta, factor, *_ = carry
        dz, rho, accept, factor_ok, full, f_t, viol_t, c_t, gi_t = attempt(delta)
        next_delta = jnp.where(accept, delta, delta * factor)
        next_factor = jnp.where(accept, factor, factor * 2.0)
        return (
            tries + 1,
            next_delta,
            next_factor,
            dz,
            rho,
            accept,
            factor_ok,
            full,
            f_t,
            viol_t,
            c_t,
            gi_t,
        )

    # An iteration that ends the inner solve (known from the linearization alone) makes an outer
    # update instead of a step: no LM system is solved for it.
    feasible = lin["viol"] <= options.tol_violation
    ends_inner = (
        jnp.where(
            s.phase == 0,
            feasible | (s.inner >= options.max_feasibility),
            lin["stationarity"] <= s.omega,
        )
        | (s.inner >= options.max_inner)
        | (s.delta >= options.delta_max)
    )
    if next_step:  # decided at the iteration's first call, with its damping (s.delta is a retry's)
        ends_inner = ends_inner & (s.tries == 0)

    def again(carry):
        tries, delta, _, _, _, accept, *_ = carry
        return ~accept & (tries < options.max_tries) & (delta < options.delta_max) & ~ends_inner

    zero = jnp.zeros_like(s.z)
    init_carry = (
        jnp.zeros((), jnp.int32),
        s.delta,
        s.delta_factor,
        zero,
        jnp.zeros_like(s.delta),
        jnp.asarray(False),
        jnp.asarray(False),
        jnp.asarray(True),
        lin["f"],
        lin["viol"],
        lin["c"],
        gi,
    )
    if next_step:  # one attempt (none when the iteration makes an outer update)
        out = lane_while(lambda c: (c[0] == 0) & ~ends_inner, retry, init_carry)
        more = again(
            (s.tries + out[0],) + out[1:]
        )  # the loop's own test, on the iteration's tries so far
    else:  # under vmap the retries run only on the lanes still retrying (qdz.lanes), not the whole batch
        out = lane_while(again, retry, init_carry)
    tries, delta, factor, dz, rho, accept, factor_ok, full, f_t, viol_t, c_t, gi_t = out
    tiny = jnp.max(jnp.abs(dz), initial=0.0) <= 1e-15 * (1.0 + jnp.max(jnp.abs(s.z), initial=0.0))
    # Nielsen's rule after a full step; a shortened step keeps the damping.
    delta_acc = jnp.where(
        full, delta * jnp.maximum(options.delta_shrink, 1.0 - (2.0 * rho - 1.0) ** 3), delta
    )
    new_delta = jnp.where(accept, jnp.maximum(delta_acc, options.delta_min), delta)
    new_factor = jnp.where(accept, 2.0, factor)
    lm = s.replace(
        z=jnp.where(accept, s.z + dz, s.z),
        delta=new_delta,
        delta_factor=new_factor,
        accepted=s.accepted | accept,
        inner=s.inner + 1,
        iterations=s.iterations + 1,
    )

    # ---- outer update -------------------------------------------------------------------------
    viol = lin["viol"]
    f = lin["f"]
    converged = (viol <= options.tol_violation) & (lin["stationarity"] <= options.tol_stationarity)
    at_cap = s.mu >= options.mu_max
    stagnant = viol > (1.0 - options.infeasible_progress) * s.violation_ref
    stuck = at_cap & stagnant & (viol > options.tol_violation)
    # Stuck at a violation this small is ill-conditioning near a feasible point, not evidence of
    # infeasibility: it ends STALLED, not INFEASIBLE.
    infeasible = stuck & (viol > options.tol_infeasible)
    stalled = ((s.delta >= options.delta_max) & ~s.accepted & ~converged) | (stuck & ~infeasible)
    # The penalty grows only while the iterate is infeasible: once the violation is within
    # tolerance, a larger mu buys nothing and makes the inner problem and the multiplier estimate
    # lambda + mu c ill-conditioned (the outer updates then refine the multipliers at fixed mu).
    grow = (viol > options.eta * s.violation_ref) & (viol > options.tol_violation)
    outer = s.replace(
        lam=lin["lam_new"],
        nu=lin["nu_new"],
        mu=jnp.where(grow, jnp.minimum(s.mu * options.mu_growth, options.mu_max), s.mu),
        omega=jnp.maximum(s.omega * 0.1, options.tol_stationarity),
        violation_ref=jnp.where(grow, jnp.minimum(viol, s.violation_ref), viol),
        accepted=jnp.asarray(False),
        inner=jnp.zeros((), jnp.int32),
        outer=s.outer + 1,
        delta=jnp.minimum(s.delta, options.delta0),
        delta_factor=jnp.asarray(2.0, s.delta.dtype),
    )
    outer_status = jnp.select(
        [converged, infeasible, stalled],
        [Status.SUCCESS, Status.INFEASIBLE, Status.STALLED],
        Status.RUNNING,
    )
    outer = outer.replace(status=jnp.asarray(outer_status, jnp.int32))

    # ---- feasibility phase: least squares on the constraints alone, then the AL starts from the
    # feasible point with the least-squares multipliers (or from where the phase stagnated).
    start = s.replace(
        lam=jnp.where(feasible, lin["ls_lam"], s.lam),
        nu=jnp.where(feasible, lin["ls_nu"], s.nu),
        phase=jnp.ones((), jnp.int32),
        omega=jnp.asarray(options.omega0, s.omega.dtype),
        violation_ref=viol,
        accepted=jnp.asarray(False),
        inner=jnp.zeros((), jnp.int32),
        outer=s.outer + 1,
        delta=jnp.minimum(s.delta, options.delta0),
        delta_factor=jnp.asarray(2.0, s.delta.dtype),
        status=jnp.asarray(jnp.where(converged, Status.SUCCESS, Status.RUNNING), jnp.int32),
    )
    outer = jax.tree.map(lambda a, b: jnp.where(s.phase == 0, a, b), start, outer)

    inner_done = ends_inner | (tiny & factor_ok)
    new = jax.tree.map(lambda a, b: jnp.where(inner_done, a, b), outer, lm)
    # f and the violation at the new z: the accepted trial's (its merit evaluated them), else z's own.
    moved = accept & ~inner_done
    new = new.replace(
        violation=jnp.where(moved, viol_t, viol),
        objective=jnp.where(moved, f_t, f),
        eq_values=jnp.where(moved, c_t, lin["c"]),
        ineq_values=jnp.where(moved, gi_t, gi),
        stationarity=lin["stationarity"],
        factorizations=s.factorizations + tries,
    )
    capped = (new.iterations >= options.max_iter) | (new.outer >= options.max_outer)
    status = jnp.where(
        ~lin["finite"],
        Status.NONFINITE,
        jnp.where((new.status == Status.RUNNING) & capped, Status.MAX_ITERATIONS, new.status),
    )
    new = new.replace(status=jnp.asarray(status, jnp.int32), tries=jnp.zeros((), jnp.int32))
    if (
        next_step
    ):  # a rejected attempt the iteration retries: only the damping (and the count) moves on
        pending = s.replace(
            delta=delta,
            delta_factor=factor,
            tries=s.tries + tries,
            factorizations=s.factorizations + tries,
        )
        new = jax.tree.map(lambda a, b: jnp.where(more, a, b), pending, new)
    # A lane that is done stays frozen.
    return jax.tree.map(lambda old, nw: jnp.where(s.status == Status.RUNNING, nw, old), s, new)


def terminate(state: State) -> jax.Array:
    """True when the lane is done."""
    return state.status != Status.RUNNING
