"""The solver's types: the status enum, the options, the linearization, the loop state and the
result."""

from __future__ import annotations

import enum
import warnings

import jax
import jax.numpy as jnp
from flax import struct

#: A warm start's first inner tolerance (on the scaled stationarity): the gait specs' tolerance is
#: 1e-4, and the neighbour's multipliers are within the step's first-order change of the new
#: point's, so the first outer update comes as soon as the Gauss–Newton steps have absorbed the
#: step, and each later one tightens it by 10 (:func:`qdz.solver.lm.outer_update`).
WARM_OMEGA = 1e-3
#: A :class:`WarmStart`'s ``max_inner`` that caps nothing: its inner solves end after
#: ``Options.max_inner`` iterations, as a cold start's.
NO_INNER_CAP = 2**31 - 1


#: The feasibility phase's default cap (``Options.max_feasibility``): least squares on the
#: constraints alone, ignoring the objective, decides the basin the longer it runs.  On the
#: textbook suite (67 Hock-Schittkowski problems, two starts each) a cap of 5 solves 64 from both
#: starts against 61 with 100 (HS39, HS61 and HS64 besides), in 7,596 iterations against 8,084;
#: 3 loses HS20, 10 and 20 lose a start of HS64 (docs/decisions.md#feasibility-phase).  The gait
#: specs set their own (10).
MAX_FEASIBILITY = 5


class Status(enum.IntEnum):
    """Per-lane solver status (the ``status`` field of :class:`Result`)."""

    SUCCESS = 0
    MAX_ITERATIONS = 1
    INFEASIBLE = 2
    NONFINITE = 3
    STALLED = 4
    RUNNING = 5


def status_name(status) -> str:
    """The readable name of a status code (an int or a 0-d array)."""
    return Status(int(status)).name


@struct.dataclass
class Options:
    """Solver options.  Tolerances and penalties are traced (a sweep over them compiles once); the
    iteration caps are static (``pytree_node=False``).

    Attributes:
      tol_violation: max |c|, max(g, 0) and bound violation at a solution.
      tol_stationarity: ||grad_z L||_inf / max(1, ||grad f||_inf) at a solution.
      mu0: initial penalty.
      mu_growth: penalty factor when the violation does not shrink fast enough.
      mu_max: penalty cap (INFEASIBLE is declared only at the cap).
      eta: required violation reduction per outer iteration to keep mu.
      infeasible_progress: relative violation reduction at the cap below which INFEASIBLE.
      tol_infeasible: a lane stuck at the cap with a violation at or below this ends STALLED, not
        INFEASIBLE (gait 4 stuck at 4.7e-8 is feasible: IPOPT reaches 4e-9).
      delta0: initial LM damping.
      delta_max: LM damping at which the inner solve gives up.
      delta_min: the smallest LM damping (relative to the curvature's diagonal).
      omega0: initial inner stationarity tolerance (on ||grad Phi||_inf).
      delta_shrink: the smallest factor by which delta shrinks after a full accepted step.
      max_iter: cap on LM iterations in total (static).
      max_inner: cap on LM iterations per outer iteration (static).
      max_feasibility: cap on LM iterations of the feasibility phase (static; see above).
      feasibility_first: start with the feasibility phase (static).
      max_outer: cap on outer iterations (static).
      max_tries: cap on damping increases within one iteration (static).
      retry: where an iteration's retries (a rejected step tried again with more damping) run
        (static): 'in-step' (the default: a loop inside :func:`step`) or 'next-step' (one
        damping per call of :func:`step`: a rejected attempt's next damping is tried by the next
        call, which linearizes again at the same z).  The iterates and the iteration and
        factorization counts are the same, bit for bit on the CPU; only the cost differs.  A
        single solve pays a linearization more per retry with 'next-step' (gait 4 on the CPU:
        +25 %).  Under vmap a retry loop runs until the batch's last lane is done retrying, and
        in a GPU sweep of hundreds of lanes some lane needs 5-7 dampings at nearly every
        iteration; 'next-step' makes one attempt per lane per call instead.  On one H200's pool
        of 512 lanes it solves the 32 x 32 sweep only 1.12x faster, with a longer compile, so the
        loop stays the default (docs/decisions.md#solver-retry-default).
      backtrack: halvings of a rejected step tried before the damping grows (static; 0: none).
      geodesic_alpha: the largest 2 ||a|| / ||v|| (in the damping's norm) at which a geodesic
        acceleration a is used (Transtrum & Sethna's 0.75; see the module docstring).
      curvature: 'gauss-newton' or 'exact' (static; see the module docstring).
      geodesic: add the geodesic acceleration to each LM step (static; module docstring).
      geodesic_derivative: R''(v, v) by 'difference' (a central second difference of R's
        values) or 'forward-mode' (forward over forward mode through the dynamics) (static).
    """

    tol_violation: float = 1e-8
    tol_stationarity: float = 1e-6
    mu0: float = 10.0
    mu_growth: float = 10.0
    mu_max: float = 1e10
    eta: float = 0.25
    infeasible_progress: float = 1e-2
    tol_infeasible: float = 1e-4
    delta0: float = 1e-3
    delta_max: float = 1e12
    delta_min: float = 1e-12
    omega0: float = 1e-2
    delta_shrink: float = 1.0 / 3.0
    max_iter: int = struct.field(pytree_node=False, default=1000)
    max_inner: int = struct.field(pytree_node=False, default=100)
    max_feasibility: int = struct.field(pytree_node=False, default=MAX_FEASIBILITY)
    max_outer: int = struct.field(pytree_node=False, default=40)
    max_tries: int = struct.field(pytree_node=False, default=8)
    retry: str = struct.field(pytree_node=False, default="in-step")
    backtrack: int = struct.field(pytree_node=False, default=0)
    geodesic_alpha: float = 0.75
    curvature: str = struct.field(pytree_node=False, default="gauss-newton")
    feasibility_first: bool = struct.field(pytree_node=False, default=True)
    geodesic: bool = struct.field(pytree_node=False, default=False)
    geodesic_derivative: str = struct.field(pytree_node=False, default="difference")


@struct.dataclass
class Linearization:
    """What :meth:`_Problem.linearize` hands the iteration: the merit Phi at z, its gradient and
    curvature, the pieces of the LM step, and those of the termination tests.

    Shapes for n variables, m_r residual rows, m_e equalities and m_i inequalities (g then has
    m_i + 2 n rows: the inequalities, then the lower and the upper bounds).  ``r`` and ``Jr`` are
    None for a scalar objective.

    Attributes:
      f: () the objective f(z) (not weighted by the phase's objective weight).
      r: (m_r,) the residual r(z), or None.
      c: (m_e,) the equalities c(z).
      g: (m_i + 2 n,) the inequalities g(z), then the bounds as g <= 0 (-1 where infinite).
      grad: (n,) grad Phi: the weighted objective's gradient plus J^T of the multiplier estimates.
      H: (n, n) the merit's curvature (Gauss–Newton, or with the constraints' curvature).
      viol: () the max violation at z.
      finite: () bool, f, c, g, grad and the Jacobians (or H's diagonal) are finite.
      merit: () Phi(z).
      Jc: (m_e, n) the equalities' Jacobian.
      Jgi: (m_i, n) the inequalities' Jacobian (without the bounds' rows, which are -I and +I).
      Jr: (m_r, n) the residual's Jacobian, or None.
      act_i: (m_i,) 1.0 on the inequality rows active in the merit (g + nu / mu > 0), else 0.0.
      stationarity: () the scaled ||grad_z L||_inf, the smaller of the AL's multipliers' and the
        least-squares certificate's (:func:`qdz.solver.certificate.kkt_certificate`).
      merit_gradient: () ||grad Phi||_inf.
      lam_new: (m_e,) the outer update's lambda + mu c.
      nu_new: (m_i + 2 n,) the outer update's max(0, nu + mu g) (zero on the masked rows).
      ls_lam: (m_e,) the certificate's least-squares lambda (zero where not certified).
      ls_nu: (m_i + 2 n,) the certificate's admissible nu, likewise.

    ``lin["key"]`` (the dict the linearization was) still reads a field, with a
    DeprecationWarning: use ``lin.key``."""

    f: jax.Array
    r: jax.Array | None
    c: jax.Array
    g: jax.Array
    grad: jax.Array
    H: jax.Array
    viol: jax.Array
    finite: jax.Array
    merit: jax.Array
    Jc: jax.Array
    Jgi: jax.Array
    Jr: jax.Array | None
    act_i: jax.Array
    stationarity: jax.Array
    merit_gradient: jax.Array
    lam_new: jax.Array
    nu_new: jax.Array
    ls_lam: jax.Array
    ls_nu: jax.Array

    def __getitem__(self, key: str):
        warnings.warn(
            f"lin[{key!r}] is deprecated: the linearization is a dataclass, read lin.{key}",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(self, key)


@struct.dataclass
class State:
    """Solver state of one problem (n variables, m_e equalities, m_i inequalities + bounds).

    Attributes:
      z: (n,) current iterate.
      lam: (m_e,) equality multipliers.
      nu: (m_i,) inequality and bound multipliers (>= 0).
      mu: () penalty.
      delta: () LM damping.
      delta_factor: () growth factor for the next rejection (Nielsen's rule).
      omega: () current inner tolerance.
      violation: () max violation at z (+inf before the first step has evaluated it).
      violation_ref: () violation at the last outer update.
      objective: () f(z) (NaN before the first step).
      eq_values: (m_e,) c(z) (NaN before the first step).
      ineq_values: (m_i - 2 n,) g(z) without the bounds (NaN before the first step).
      stationarity: () scaled ||grad_z L||_inf at z.
      accepted: () bool, whether the current inner solve accepted any step.
      inner: () int, LM iterations in the current outer iteration.
      outer: () int, outer iterations done.
      iterations: () int, LM iterations done in total.
      factorizations: () int, LM systems factorized in total (one per damping tried).
      tries: () int, dampings tried so far in the current iteration (``retry='next-step'``:
        an iteration that has not yet accepted a step spans several calls of :func:`step`; 0
        between iterations, and always with ``retry='in-step'``).
      status: () int, a :class:`Status` code (RUNNING until done).
      phase: () int, 0 while finding a feasible point (objective left out), 1 after.
      inner_cap: () int, the LM iterations after which an inner solve ends: ``max_inner``, for
        a warm start the smaller of it and :attr:`WarmStart.max_inner`.
    """

    z: jax.Array
    lam: jax.Array
    nu: jax.Array
    mu: jax.Array
    delta: jax.Array
    delta_factor: jax.Array
    omega: jax.Array
    violation: jax.Array
    violation_ref: jax.Array
    objective: jax.Array
    eq_values: jax.Array
    ineq_values: jax.Array
    stationarity: jax.Array
    accepted: jax.Array
    inner: jax.Array
    outer: jax.Array
    iterations: jax.Array
    factorizations: jax.Array
    status: jax.Array
    phase: jax.Array
    tries: jax.Array
    inner_cap: jax.Array


@struct.dataclass
class WarmStart:
    """A start from a solved neighbour, besides its z: the multipliers and the penalty the
    augmented Lagrangian continues from (:func:`qdz.solver.lm.init`).

    A warm-started solve skips the feasibility phase (the start is taken to be near a solution,
    not to need one found) and keeps the neighbour's penalty, so that a start at a solution ends
    at the first linearization and a start near one needs the few Gauss–Newton steps of the last
    outer iterations, not the whole penalty schedule again (docs/decisions.md#warm-start-state).
    :func:`qdz.solver.solve_problem` restarts one that fails cold from the same z0
    (:data:`qdz.solver.driver.WARM_BUDGET`).

    Attributes:
      lam: (m_e,) equality multipliers (:attr:`Result.multipliers_eq`).
      nu: (m_i + 2 n,) inequality and bound multipliers (:attr:`Result.multipliers_ineq`), >= 0.
      mu: () penalty (:attr:`Result.penalty`); NaN: no warm start, this problem (this lane of
        a batch) starts cold, exactly as without ``warm`` (:meth:`cold`).
      omega: () the first inner solve's stationarity tolerance.
      max_inner: () int, the LM iterations after which each of its inner solves ends (at most
        ``Options.max_inner``; :data:`NO_INNER_CAP`, the default: ``max_inner`` itself; a
        batch's warm start gives it a (B,) array as every other field, :meth:`of` does).  A
        start very near its solution sets fewer: an inner solve still running after a few dozen
        steps there is crawling, and the outer update ends it (tangent starts,
        :data:`qdz.workflows.tangent_starts.TANGENT_MAX_INNER`).  After a cold fallback the cold
        start's ``max_inner`` holds.
    """

    lam: jax.Array
    nu: jax.Array
    mu: jax.Array
    omega: jax.Array
    max_inner: jax.Array | int = NO_INNER_CAP

    @classmethod
    def of(
        cls, result: Result, omega: float = WARM_OMEGA, max_inner: int = NO_INNER_CAP
    ) -> WarmStart:
        """The warm start a (converged) result hands its neighbours (batched or not)."""
        mu = result.penalty
        return cls(
            lam=result.multipliers_eq,
            nu=result.multipliers_ineq,
            mu=mu,
            omega=jnp.full(jnp.shape(mu), omega, jnp.result_type(mu)),
            max_inner=jnp.full(jnp.shape(mu), max_inner, jnp.int32),
        )

    @classmethod
    def cold(cls, m_eq: int, m_ineq: int, dtype=float) -> WarmStart:
        """No warm start (NaN penalty), for the cold lanes of a batch that warm-starts others;
        ``m_ineq`` counts the inequalities and the 2 n bound rows."""
        nan = jnp.full((), jnp.nan, dtype)
        return cls(
            lam=jnp.zeros(m_eq, dtype),
            nu=jnp.zeros(m_ineq, dtype),
            mu=nan,
            omega=nan,
            max_inner=jnp.full((), NO_INNER_CAP, jnp.int32),
        )


@struct.dataclass
class Result:
    """Solver result (under vmap every field gains a leading batch axis).

    Attributes:
      z: (n,) solution.
      objective: () f(z).
      max_violation: () largest equality, inequality or bound violation.
      stationarity: () scaled ||grad_z L||_inf.
      eq_values: (m_e,) the equalities c(z), evaluated where max_violation was.
      ineq_values: (m_i,) the inequalities g(z) (without the bounds), likewise.
      multipliers_eq: (m_e,) lambda.
      multipliers_ineq: (m_i + 2 n,) nu for the inequalities, then the lower and upper bounds
        (zero where a bound is infinite).
      iterations: () int, LM (inner) iterations in total.
      outer_iterations: () int.
      factorizations: () int, LM systems factorized (each rejected damping costs one more).
      penalty: () final mu.
      status: () int :class:`Status` code; :func:`status_name` gives its name.
      converged: () bool, status == SUCCESS.
      wall_time: () seconds for the whole call (the batch, under vmap); NaN inside jit.
    """

    z: jax.Array
    objective: jax.Array
    max_violation: jax.Array
    stationarity: jax.Array
    eq_values: jax.Array
    ineq_values: jax.Array
    multipliers_eq: jax.Array
    multipliers_ineq: jax.Array
    iterations: jax.Array
    outer_iterations: jax.Array
    factorizations: jax.Array
    penalty: jax.Array
    status: jax.Array
    converged: jax.Array
    wall_time: jax.Array

    def status_name(self) -> str:
        return status_name(self.status)
