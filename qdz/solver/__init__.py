"""A jitted, vmappable augmented-Lagrangian / Levenberg–Marquardt solver.

Problem::

    minimize f(z, p)   subject to   c(z, p) = 0,   g(z, p) <= 0,   lower <= z <= upper

with f either a scalar ``objective`` (exact Hessian from JAX) or ``0.5 * ||r(z, p)||^2`` given by a
``residual`` r (Gauss–Newton curvature, which is what the gait NLP uses).

Algorithm (Powell–Hestenes–Rockafellar augmented Lagrangian around Levenberg–Marquardt):

* Bounds are inequalities like any other (only finite ones count).  With multipliers lambda (for
  c) and nu >= 0 (for g and the bounds) and penalty mu, the inner merit function is
  ``Phi(z) = f + mu/2 ||c + lambda/mu||^2 + mu/2 ||max(0, g + nu/mu)||^2``: the PHR augmented
  Lagrangian up to a constant.  In least-squares form Phi = 0.5 ||R||^2 with
  R = [r; sqrt(mu) (c + lambda/mu); sqrt(mu) max(0, g + nu/mu)], so the inner problem is itself a
  nonlinear least-squares problem and Gauss–Newton applies to all of it.
* Inner solve: Levenberg–Marquardt steps (H + delta diag(max(|H_ii|, 1))) dz = -grad Phi with
  H = H_f + mu (J_c^T J_c + J_A^T J_A) (J_A: the active inequality and bound rows), where H_f is
  the objective's Hessian, or J_r^T J_r for a least-squares objective (Gauss–Newton): the default
  ``curvature='gauss-newton'``.  ``curvature='exact'`` adds the constraint curvature at the
  current multipliers, sum_i lambda_i grad^2 c_i + sum_active nu_j grad^2 g_j (from the
  ``lagrangian_hessian`` hook, or ``jax.hessian``); the penalty's own curvature mu c . grad^2 c
  is left out (far from feasibility it makes the step indefinite).  On the gait NLP this does
  not pay: it costs 10x per linearization and converges no faster, so Gauss–Newton is the
  default (docs/decisions.md#solver-gauss-newton-default).  The system is solved by Cholesky,
  or, when the problem declares its sparsity (a :class:`JacobianStructure` with the residual's
  groups, as the gait NLP does), by block elimination (:mod:`qdz.solver.elimination`: the same
  factorization in another order).  H may be indefinite: a failed factorization counts as a
  rejected step.  Within one iteration the step is retried with a larger delta (up to
  ``max_tries`` times) until it is accepted, so that each linearization is used until it yields
  a step (``retry='next-step'``: the same retries, one per call of :func:`step`, for vmapped lanes
  that would otherwise wait for the batch's slowest retry loop).  A step is accepted when the
  ratio rho of actual to predicted decrease exceeds 1e-4.
  With ``backtrack`` = k > 0, a rejected step's halvings dz/2, ..., dz/2^k are tried in turn (a
  merit evaluation each, no new factorization) and the first acceptable one is taken.  After a
  full step delta shrinks by max(``delta_shrink``, 1 - (2 rho - 1)^3) (Nielsen's rule; his cap is
  1/3); a shortened step keeps delta; when no step is acceptable delta grows by a factor that
  doubles on each consecutive rejection.  Why the gait specs set k = 3 and a cap of 1/100
  (docs/decisions.md#solver-backtracking): on the gait NLP the damping that yields an
  acceptable step swings over five decades within a few iterations (a narrow curved valley of
  the merit, left by nearly dependent impact rows).  Under Nielsen's rule every rejection there
  costs a refactorization and multiplies delta by up to 2^15, and the ten iterations that bring
  it back down at 1/3 each make almost no progress; halving the step keeps delta small and costs
  about 0.4 ms a merit instead of a 5.5 ms factorization.  The inner solve ends when
  ||grad Phi||_inf <= omega_k, after ``max_inner`` steps, or when delta exceeds ``delta_max``
  (no acceptable step); an iteration that ends it this way (known from the linearization)
  solves no LM system.
* Geodesic acceleration (``geodesic``; Transtrum & Sethna, "Improvements to the
  Levenberg-Marquardt algorithm for nonlinear least-squares minimization", 2012): in a narrow
  curved valley of Phi an LM step v is accurate only over a short distance, because the residual
  R bends along it (on the gait NLP the steps are then accepted undamped and still converge
  linearly; the constraints' exact curvature does not change that).
  The acceleration a = -(H + delta D)^-1 J_R^T R''(v, v), with R''(v, v) the second directional
  derivative of R along v (through r, c and the active g; the bounds are linear), is the next term
  of the path R follows.  R''(v, v) comes by default from a central second difference of R's values
  along v (``geodesic_derivative='difference'``, as Transtrum & Sethna suggest: two more
  evaluations, no second-order program through the dynamics), else by forward over forward mode
  (``'forward-mode'``).  The step is v + a / 2, solved with v's factorization, and its halvings
  follow the parabola t v + t^2 a / 2.  a is used only when
  2 ||a|| <= ``geodesic_alpha`` ||v|| in the damping's norm (else the plain step v), and the
  acceptance ratio rho compares with the quadratic model's decrease at the step taken.  For a
  scalar objective only the constraints' part of R is accelerated.
* Feasibility phase (``feasibility_first``): the iterations start on the constraints alone (the
  objective weighted 0) until the iterate is feasible or ``max_feasibility`` LM iterations have
  passed; the augmented Lagrangian then starts there, with the least-squares multipliers of
  :func:`kkt_certificate` when the point is feasible.
* Outer update: lambda += mu c, nu = max(0, nu + mu g); if the violation did not fall below
  ``eta`` times the last one and is above ``tol_violation``, mu *= ``mu_growth`` (capped at
  ``mu_max``).  omega_k tightens by a
  factor 10 per outer iteration down to ``tol_stationarity``.
* Termination: SUCCESS when max violation <= ``tol_violation`` and the stationarity
  ||grad_z L||_inf / max(1, ||grad f||_inf) <= ``tol_stationarity`` (a small objective change
  alone is not enough: on a flat cost it also happens far from a stationary point).  L is
  evaluated with two multiplier estimates and the smaller residual counts (either certifies an
  approximate KKT point): the AL's (lambda + mu c, nu), and, once the iterate is feasible, the
  best multipliers on the active set (:func:`kkt_certificate`: least squares, every sign
  violation charged to the bound).  At a large penalty lambda + mu c is noisy (mu times a c at
  round-off level), and equalities written as two opposite inequalities (T_min = T_max,
  clearance min = max) split their multiplier arbitrarily, which kept the gait NLP from
  certifying points that are KKT points to 1e-8;
  INFEASIBLE when mu is at its
  cap and an outer iteration reduced the violation by less than ``infeasible_progress`` (1 %),
  with the violation above ``tol_infeasible``, or when an outer iteration's inner solve found
  no acceptable step at a stationary point of the violation (||J^T r|| <= 1e-6 ||r||,
  ``LOCAL_INFEASIBILITY_RTOL``, the violation above ``tol_infeasible``: local infeasibility);
  STALLED when the same happens at a smaller violation, or when the inner solve found no step
  elsewhere;
  NONFINITE when f, c, g or a Jacobian is not finite at the current iterate; MAX_ITERATIONS
  after ``max_iter`` LM iterations or ``max_outer`` outer iterations.

Everything is one ``lax.while_loop`` over :func:`step`, which under ``vmap`` runs until every lane
is done; a lane that is done is frozen (its state no longer changes), so a NaN in one lane changes
no other lane's result.  Iteration caps are static Python ints (part of the compiled program);
tolerances and all problem data are traced, so a sweep over them compiles once.

The package, by stage (in the manner of optimistix: the loop's ``init`` / ``step`` /
``terminate`` apart from the drivers that run it):

* :mod:`~qdz.solver.types`: :class:`Status`, :class:`Options`, :class:`Linearization`,
  :class:`State` and :class:`Result`;
* :mod:`~qdz.solver.problem`: the problem's functions (:class:`_Problem`), its Jacobian
  structure (:class:`RowGroups`, :class:`JacobianStructure`) and its linearization;
* :mod:`~qdz.solver.certificate`: the KKT certificate and the Cholesky solves;
* :mod:`~qdz.solver.lm`: one iteration (:func:`init`, :func:`step`, :func:`terminate`) and its
  parts: the LM step, the damping rules, the outer update and the feasibility start;
* :mod:`~qdz.solver.driver`: :func:`problem`, :func:`solve`, :func:`solve_problem`,
  :func:`solve_pool` and :func:`solve_with_history`;
* :mod:`~qdz.solver.elimination` (block elimination), :mod:`~qdz.solver.lanes` (branches and
  loops on the lanes that need them under vmap), :mod:`~qdz.solver.ipopt` (the IPOPT baseline)
  and :mod:`~qdz.solver.implicit` (derivatives of a solution).

Every name is importable from ``qdz.solver``.
"""

from __future__ import annotations

from qdz.solver.certificate import (  # noqa: F401
    ACTIVE_FACTOR,
    GEODESIC_PROBE,
    GEODESIC_PROBE_MIN,
    LS_REFINE,
    LS_RIDGES,
    PAIR_TOL,
    _certify,
    _lanewise_on_cpu,
    _ls_multipliers,
    _shifted,
    cholesky_factor,
    cholesky_solve,
    cholesky_solve_factored,
    kkt_certificate,
)
from qdz.solver.driver import (  # noqa: F401
    JAC_KEYS,
    PROBLEM_ARGS,
    _result,
    problem,
    solve,
    solve_pool,
    solve_problem,
    solve_with_history,
)
from qdz.solver.lm import (  # noqa: F401
    CHOICES,
    RETRIES,
    Attempt,
    Retries,
    feasibility_start,
    grow_damping,
    init,
    lm_step,
    outer_update,
    shrink_damping,
    step,
    terminate,
)
from qdz.solver.problem import (  # noqa: F401
    JacobianStructure,
    RowGroups,
    _merit,
    _Problem,
    _violation,
)
from qdz.solver.types import (  # noqa: F401
    Linearization,
    Options,
    Result,
    State,
    Status,
    WarmStart,
    status_name,
)
