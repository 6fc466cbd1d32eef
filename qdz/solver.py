"""A jitted, vmappable augmented-Lagrangian / Levenberg–Marquardt solver (DESIGN.md section 4).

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
  is left out (far from feasibility it makes the step indefinite).  On the gait NLP this did
  not pay (BENCHMARKS.md): it costs 10x per linearization and converged no faster, so
  Gauss–Newton is the default.  The system is solved by Cholesky, or, when the problem declares
  its sparsity (a :class:`JacobianStructure` with the residual's groups, as the gait NLP does),
  by block elimination (:mod:`qdz.elimination`: the same factorization in another order).  H may
  be indefinite: a failed factorization counts as a rejected step.  Within one iteration the step is retried with a larger delta (up to
  ``max_tries`` times) until it is accepted, so that each linearization is used until it yields
  a step (``retry='next-step'``: the same retries, one per call of :func:`step`, for vmapped lanes
  that would otherwise wait for the batch's slowest retry loop).  A step is accepted when the
  ratio rho of actual to predicted decrease exceeds 1e-4.
  With ``backtrack`` = k > 0, a rejected step's halvings dz/2, ..., dz/2^k are tried in turn (a
  merit evaluation each, no new factorization) and the first acceptable one is taken.  After a
  full step delta shrinks by max(``delta_shrink``, 1 - (2 rho - 1)^3) (Nielsen's rule; his cap is
  1/3); a shortened step keeps delta; when no step is acceptable delta grows by a factor that
  doubles on each consecutive rejection.  Why the gait specs set k = 3 and a cap of 1/100
  (BENCHMARKS.md, session 8): on the gait NLP the damping that yields an acceptable step swings
  over five decades within a few iterations (a narrow curved valley of the merit, left by nearly
  dependent impact rows).  Under Nielsen's rule every rejection there cost a refactorization and
  multiplied delta by up to 2^15, and the ten iterations that brought it back down at 1/3 each made
  almost no progress; halving the step keeps delta small and costs about 0.4 ms a merit instead of
  a 5.5 ms factorization.  The inner solve ends when ||grad Phi||_inf <=
  omega_k, after ``max_inner`` steps, or when delta exceeds ``delta_max`` (no acceptable step);
  an iteration that ends it this way (known from the linearization) solves no LM system.
* Geodesic acceleration (``geodesic``; Transtrum & Sethna, "Improvements to the
  Levenberg-Marquardt algorithm for nonlinear least-squares minimization", 2012): in a narrow
  curved valley of Phi an LM step v is accurate only over a short distance, because the residual
  R bends along it (on the gait NLP the steps are then accepted undamped and still converge
  linearly; the constraints' exact curvature does not change that: BENCHMARKS.md, session 12).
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
  with the violation above ``tol_infeasible``; STALLED when the same happens at a smaller
  violation, or when an outer iteration's inner solve found no acceptable step at all; NONFINITE when f,
  c, g or a Jacobian is not finite at the current iterate; MAX_ITERATIONS after ``max_iter`` LM
  iterations or ``max_outer`` outer iterations.

Everything is one ``lax.while_loop`` over :func:`step`, which under ``vmap`` runs until every lane
is done; a lane that is done is frozen (its state no longer changes), so a NaN in one lane changes
no other lane's result.  Iteration caps are static Python ints (part of the compiled program);
tolerances and all problem data are traced, so a sweep over them compiles once.
"""

from __future__ import annotations

import enum
import functools
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from .lanes import lane_cond, lane_while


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
        of 512 lanes it solved the 32 x 32 sweep 1.12x faster, with a longer compile
        (BENCHMARKS.md, session 31), so the loop stays the default.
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
    max_feasibility: int = struct.field(pytree_node=False, default=100)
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


def _violation(c, g, mask):
    """Max |c| and max(g, 0) over the finite rows of g."""
    return jnp.maximum(jnp.max(jnp.abs(c), initial=0.0), jnp.max(jnp.where(mask, g, 0.0), initial=0.0))


def _merit(f, c, g, lam, nu, mu, mask):
    """The PHR augmented Lagrangian Phi (module docstring) from f, c and g."""
    return f + 0.5 * mu * (jnp.sum((c + lam / mu) ** 2)
                           + jnp.sum(jnp.where(mask, jnp.maximum(0.0, g + nu / mu), 0.0) ** 2))


class RowGroups:
    """The row groups of one Jacobian: each group is (rows, columns) with the group's rows zero
    outside its columns, and every row in at most one group.  Groups of the same shape are
    stacked into one bucket, so that a bucket's sum_g J_g^T W_g J_g is one batched product and
    no group pays for another's padding (BENCHMARKS.md, session 20: padded to one common shape,
    the gait NLP's 17 equality groups cost 34 MFLOP and a 411,000-entry scatter an iteration).

    Attributes:
      groups: tuple of (rows (r,), cols (c,)) int arrays, in the order given.
      buckets: tuple of (rows (nb, r), cols (nb, c)) int arrays, one per distinct shape."""

    def __init__(self, groups):
        self.groups = tuple((np.asarray(r, np.int64).reshape(-1), np.asarray(c, np.int64).reshape(-1))
                            for r, c in groups if np.size(r) > 0)
        shapes: dict[tuple[int, int], list] = {}
        for r, c in self.groups:
            shapes.setdefault((r.size, c.size), []).append((r, c))
        self.buckets = tuple((np.stack([r for r, _ in gs]), np.stack([c for _, c in gs])) for gs in shapes.values())

    def __iter__(self):
        return iter(self.groups)


class JacobianStructure:
    """Block sparsity of the constraint Jacobians: groups of rows, each with the columns outside
    of which its rows are zero (every row in exactly one group; :class:`RowGroups`).  With it the
    Gauss–Newton matrix J^T W J is assembled group by group, sum_g J_g^T W_g J_g over each group's
    columns, instead of as one dense product: for the gait NLP's 705 x 721 equality Jacobian about
    3 MFLOP instead of 370 (session 20; 34 MFLOP with its earlier groups, a node's rows over all
    of its node's and the shared variables' columns).  Groups of one shape form a bucket: one
    batched product and, over all buckets, one scatter-add.

    With ``residual`` groups too (the least-squares objective's Jacobian J_r), every matrix the
    solver factorizes (J_r^T J_r + mu J^T W J + diagonals, and the constraint curvature, whose
    rows' Hessians live inside their groups' columns x columns) has its nonzeros inside the
    union of the groups' column blocks, and :attr:`elimination` solves it by block elimination
    (:mod:`qdz.elimination`) instead of a dense Cholesky.  The elimination is planned on
    :meth:`pattern`, which a problem may widen with ``pattern_groups`` (column sets whose squares
    are added to it): fine row groups make the Gram cheap, but would split the variables of a
    node into many supervariables of different adjacency and fragment the plan; the gait NLP
    plans on its coarse node blocks and assembles by its fine rows.

    Compared by identity (a static part of the compiled program)."""

    def __init__(self, eq, ineq, n, residual=None, pattern_groups=()):
        self.eq, self.ineq, self.n, self.residual = eq, ineq, n, residual
        self.pattern_groups = tuple(np.asarray(c, np.int64).reshape(-1) for c in pattern_groups)
        self.elimination = None
        if residual is not None:
            from .elimination import Elimination
            self.elimination = Elimination.plan(self.pattern())

    @classmethod
    def create(cls, eq_groups, ineq_groups, n: int, residual_groups=None, pattern_groups=()) -> "JacobianStructure":
        """From lists of (rows, cols) integer arrays, for the equality and inequality rows (and,
        optionally, the objective's residual rows: then the solves use block elimination, planned
        on the groups' pattern widened by ``pattern_groups``, a list of column arrays)."""
        return cls(RowGroups(eq_groups), RowGroups(ineq_groups), n,
                   RowGroups(residual_groups) if residual_groups is not None else None, pattern_groups)

    def pattern(self) -> np.ndarray:
        """(n, n) bool: the union of the groups' columns x columns, of ``pattern_groups``' and the
        diagonal."""
        P = np.eye(self.n, dtype=bool)
        for groups in (self.eq, self.ineq, self.residual):
            for _, c in groups or ():
                P[np.ix_(c, c)] = True
        for c in self.pattern_groups:
            P[np.ix_(c, c)] = True
        return P

    def solve(self, A, b):
        """A^-1 b for an SPD A with its nonzeros inside :meth:`pattern` (NaN where A is not
        positive definite): block elimination when planned, else a dense Cholesky."""
        return self.solve_factored(self.factor(A), b)

    def factor(self, A, shift=None):
        """The factorization of A + diag(``shift``) (shift (n,), default none) for
        :meth:`solve_factored` (block elimination when planned)."""
        if self.elimination is None:
            return cholesky_factor(_shifted(A, shift))
        return self.elimination.factor(A, cholesky_factor, cholesky_solve_factored, shift)

    def solve_factored(self, F, b):
        """A^-1 b from :meth:`factor`'s F: no factorization, a few triangular solves."""
        if self.elimination is None:
            return cholesky_solve_factored(F, b)
        return self.elimination.solve_factored(F, b, cholesky_solve_factored)

    @staticmethod
    def _blocks(J, w, groups: RowGroups):
        """[(flat indices into an (n, n) matrix, values)] of each bucket's J_g^T diag(w_g) J_g."""
        n = J.shape[1]
        out = []
        for rows, cols in groups.buckets:
            sub = J[rows[:, :, None], cols[:, None, :]]
            blocks = jnp.einsum("grc,grd->gcd", sub * w[rows][:, :, None], sub)
            out.append(((cols[:, :, None] * n + cols[:, None, :]).reshape(-1), blocks.reshape(-1)))
        return out

    def gram_sum(self, terms, n, diag):
        """sum of J^T diag(w) J over ``terms`` [(J, w, groups), ...] plus diag(``diag``), (n, n),
        assembled with one scatter-add."""
        idx, vals = [np.arange(n) * (n + 1)], [diag]
        for J, w, groups in terms:
            if groups is None or J.shape[0] == 0:
                continue
            for i, v in self._blocks(J, w, groups):
                idx.append(i)
                vals.append(v)
        flat = jnp.zeros(n * n, diag.dtype).at[np.concatenate(idx)].add(jnp.concatenate(vals))
        return flat.reshape(n, n)

    @staticmethod
    def transpose_dot(J, v, groups: RowGroups):
        """J^T v (n,) from the row groups (J zero outside them), v (rows of J,)."""
        n = J.shape[1]
        if groups is None or J.shape[0] == 0 or not groups.buckets:
            return jnp.zeros(n, J.dtype)
        idx, vals = [], []
        for rows, cols in groups.buckets:
            idx.append(cols.reshape(-1))
            vals.append(jnp.einsum("grc,gr->gc", J[rows[:, :, None], cols[:, None, :]], v[rows]).reshape(-1))
        return jnp.zeros(n, J.dtype).at[np.concatenate(idx)].add(jnp.concatenate(vals))

    def gram(self, J, w, groups: RowGroups, n):
        """J^T diag(w) J (n, n) from the row groups (J zero outside them)."""
        return self.gram_sum([(J, w, groups)], n, jnp.zeros(n, J.dtype))


@struct.dataclass
class _Problem:
    """The problem's functions (static) and data (traced)."""

    params: Any
    lower: jax.Array
    upper: jax.Array
    typical: jax.Array
    objective: Callable | None = struct.field(pytree_node=False, default=None)
    residual: Callable | None = struct.field(pytree_node=False, default=None)
    eq: Callable | None = struct.field(pytree_node=False, default=None)
    ineq: Callable | None = struct.field(pytree_node=False, default=None)
    residual_jac: Callable | None = struct.field(pytree_node=False, default=None)
    eq_jac: Callable | None = struct.field(pytree_node=False, default=None)
    ineq_jac: Callable | None = struct.field(pytree_node=False, default=None)
    constraints: Callable | None = struct.field(pytree_node=False, default=None)
    constraints_jac: Callable | None = struct.field(pytree_node=False, default=None)
    lagrangian_hessian: Callable | None = struct.field(pytree_node=False, default=None)
    structure: JacobianStructure | None = struct.field(pytree_node=False, default=None)

    # -- pieces -------------------------------------------------------------------------------
    def f(self, z):
        if self.residual is not None:
            r = self.residual(z, self.params)
            return 0.5 * r @ r
        return self.objective(z, self.params)

    def c(self, z):
        return self.eq(z, self.params) if self.eq is not None else jnp.zeros(0, z.dtype)

    def _ineq(self, z):
        return self.ineq(z, self.params) if self.ineq is not None else jnp.zeros(0, z.dtype)

    def bound_g(self, z):
        """Finite bounds as g <= 0: (lower - z, z - upper); infinite bounds give -1 (masked)."""
        lo_ok, hi_ok = jnp.isfinite(self.lower), jnp.isfinite(self.upper)
        return jnp.concatenate([jnp.where(lo_ok, self.lower - z, -1.0), jnp.where(hi_ok, z - self.upper, -1.0)])

    def cg(self, z):
        """(c, g): equalities and the inequalities followed by the bounds."""
        c, gi = self._c_gi(z)
        return c, jnp.concatenate([gi, self.bound_g(z)])

    def _c_gi(self, z):
        """(c, g_ineq): the equalities and the inequalities without the bounds."""
        if self.constraints is not None:
            return self.constraints(z, self.params)
        return self.c(z), self._ineq(z)

    def g(self, z):
        return self.cg(z)[1]

    def gmask(self, z):
        m = jax.eval_shape(self._ineq, z).shape[0]
        return jnp.concatenate([jnp.ones(m, bool), jnp.isfinite(self.lower), jnp.isfinite(self.upper)])

    def solve(self, A, b):
        """A^-1 b for the SPD systems of the step and the certificate (see
        :meth:`JacobianStructure.solve`)."""
        return self.solve_factored(self.factor(A), b)

    def factor(self, A, shift=None):
        """The factorization of A + diag(``shift``) (block elimination when the structure has a
        plan, else Cholesky)."""
        if self.structure is not None and self.residual is not None:
            return self.structure.factor(A, shift)
        return cholesky_factor(_shifted(A, shift))

    def solve_factored(self, F, b):
        """A^-1 b from :meth:`factor`'s F."""
        if self.structure is not None and self.residual is not None:
            return self.structure.solve_factored(F, b)
        return cholesky_solve_factored(F, b)

    def jac(self, fn_jac, fn, z):
        return fn_jac(z, self.params) if fn_jac is not None else jax.jacfwd(fn)(z)

    def linear_constraints(self, z):
        """(c, g_ineq, J_c, J_g_ineq) at z; bounds are left out (their Jacobian is +-I)."""
        if self.constraints_jac is not None:
            return self.constraints_jac(z, self.params)
        c, gi = self.c(z), self._ineq(z)
        Jc = self.jac(self.eq_jac, self.c, z) if self.eq is not None else jnp.zeros((0, z.size))
        Jg = self.jac(self.ineq_jac, self._ineq, z) if self.ineq is not None else jnp.zeros((0, z.size))
        return c, gi, Jc, Jg

    # -- the augmented merit ------------------------------------------------------------------
    def merit(self, z, lam, nu, mu, mask, wf=1.0):
        c, g = self.cg(z)
        return _merit(wf * self.f(z), c, g, lam, nu, mu, mask)

    def _pieces(self, x):
        """(r, c, g_ineq) at x: the residual (None for a scalar objective), the equalities and the
        inequalities without the bounds: the parts of the merit's residual R that can bend."""
        r = self.residual(x, self.params) if self.residual is not None else None
        return (r, *self._c_gi(x))

    def second_directional(self, z, v):
        """(r'', c'', g_ineq'') along v: d^2/dt^2 of :meth:`_pieces` at z + t v, t = 0 (forward
        over forward mode)."""
        def tangent(x):
            return jax.jvp(self._pieces, (x,), (v,))[1]

        return jax.jvp(tangent, (z,), (v,))[1]

    def second_difference(self, z, v, at_z):
        """(r'', c'', g_ineq'') along v by a central second difference, from ``at_z`` (the pieces at
        z) and two more evaluations at z +- k v: (P(z + k v) + P(z - k v) - 2 P(z)) / k^2.

        The probe k v reaches GEODESIC_PROBE times the step's largest move in typical units, but
        at least GEODESIC_PROBE_MIN typical units.  The truncation error is k^2 / 12 times the
        fourth directional derivative along v (plus O(k^4)), the rounding ~4 eps |P| / k^2.  Only
        values: no second-order program through the dynamics (BENCHMARKS.md, session 13)."""
        sigma = jnp.max(jnp.abs(v) / self.typical, initial=0.0)
        reach = jnp.maximum(GEODESIC_PROBE * sigma, GEODESIC_PROBE_MIN)
        k = reach / jnp.where(sigma > 0, sigma, 1.0)
        plus, minus = self._pieces(z + k * v), self._pieces(z - k * v)
        return jax.tree.map(lambda p, m, o: (p + m - 2.0 * o) / k ** 2, plus, minus, at_z)

    def constraint_curvature(self, z, w_eq, w_ineq):
        """Hessian of w_eq . c(z) + w_ineq . g_ineq(z) (the bounds are linear)."""
        if self.lagrangian_hessian is not None:
            return self.lagrangian_hessian(z, self.params, w_eq, w_ineq)
        return jax.hessian(lambda x: w_eq @ self.c(x) + w_ineq @ self._ineq(x))(z)

    def linearize(self, z, lam, nu, mu, mask, curvature="gauss-newton", tol_violation=0.0, wf=1.0):
        """Merit, its gradient and curvature, and the pieces for termination at z.

        The bounds' rows of J_g are -I (lower) and +I (upper): their contributions to the gradient
        and to J_g^T J_g (a diagonal) are added directly instead of through dense rows.  ``wf``
        weighs the objective in the merit and the step (0 in the feasibility phase); the
        stationarity is always that of the true Lagrangian."""
        n = z.size
        c, gi, Jc, Jgi = self.linear_constraints(z)
        g = jnp.concatenate([gi, self.bound_g(z)])
        mi = gi.shape[0]
        active = mask & (g + nu / mu > 0)
        lam_new = lam + mu * c
        nu_new = jnp.where(active, nu + mu * g, 0.0)
        bound_diag = active[mi:mi + n].astype(z.dtype) + active[mi + n:].astype(z.dtype)

        if self.residual is not None:
            r = self.residual(z, self.params)
            Jr = self.jac(self.residual_jac, lambda x: self.residual(x, self.params), z)
            f = 0.5 * r @ r
            grad_f = Jr.T @ r
            st = self.structure
            # With the residual's groups J_r^T J_r joins the constraints' blockwise Gram below.
            H = None if st is not None and st.residual is not None else Jr.T @ Jr
            finite = jnp.all(jnp.isfinite(r))
        else:
            f, grad_f = jax.value_and_grad(self.f)(z)
            H = jax.hessian(self.f)(z)
            finite = jnp.isfinite(f) & jnp.all(jnp.isfinite(grad_f))
        if curvature == "exact":
            # Weighted by the current multiplier estimates, not by lambda + mu c: the penalty's own
            # curvature mu c . grad^2 c vanishes at a feasible point and, kept far from one, makes
            # the feasibility part of the step an indefinite Newton step instead of Gauss–Newton.
            curv = self.constraint_curvature(z, lam, jnp.where(active[:mi], nu[:mi], 0.0))
            H = curv if H is None else H + curv
        elif curvature != "gauss-newton":
            raise ValueError(f"curvature must be 'exact' or 'gauss-newton', got {curvature!r}")
        act_i = active[:mi].astype(z.dtype)
        if self.structure is not None:
            st = self.structure

            def ineq_gram(w):
                return st.gram(Jgi, w, st.ineq, n)

            def eq_gram():
                return st.gram(Jc, jnp.ones_like(c), st.eq, n)

            # One scatter for every term: wf J_r^T J_r + mu (J_c^T J_c + J_g^T A J_g + bounds).
            terms = [(Jc, jnp.full_like(c, mu), st.eq), (Jgi, mu * act_i, st.ineq)]
            if self.residual is not None and st.residual is not None:
                terms.append((Jr, jnp.full((Jr.shape[0],), wf, z.dtype), st.residual))
            gram = st.gram_sum(terms, n, mu * bound_diag)
            H = gram if H is None else gram + wf * H
        else:
            def ineq_gram(w):
                return (Jgi * w[:, None]).T @ Jgi

            def eq_gram():
                return Jc.T @ Jc

            H = wf * H + mu * (eq_gram() + ineq_gram(act_i) + jnp.diag(bound_diag))
        if self.structure is not None:
            # J^T v by the row groups: ~3,000 products instead of a pass over the dense 4 MB J_c.
            tdot = self.structure.transpose_dot
            constraint_grad = (tdot(Jc, lam_new, self.structure.eq)
                               + tdot(Jgi, nu_new[:mi], self.structure.ineq) - nu_new[mi:mi + n] + nu_new[mi + n:])
        else:
            constraint_grad = Jc.T @ lam_new + (Jgi.T @ nu_new[:mi] - nu_new[mi:mi + n] + nu_new[mi + n:])
        grad = wf * grad_f + constraint_grad
        viol = _violation(c, g, mask)
        finite = finite & jnp.all(jnp.isfinite(c)) & jnp.all(jnp.isfinite(g)) & jnp.all(jnp.isfinite(grad))
        if self.structure is not None and curvature == "gauss-newton":
            # H is then a Gram matrix of every row of J_c, J_g and J_r, each weighted >= 0, and each
            # entry J_rc of a row's group enters H_cc as w J_rc^2 (0 inf and 0 NaN are NaN too): the
            # diagonal stands for the 4 MB of Jacobians and for H (their scans cost ~1 ms an iteration).
            finite = finite & jnp.all(jnp.isfinite(jnp.diagonal(H)))
        else:
            finite = finite & jnp.all(jnp.isfinite(H)) & jnp.all(jnp.isfinite(Jc)) & jnp.all(jnp.isfinite(Jgi))
            if self.residual is not None:
                finite = finite & jnp.all(jnp.isfinite(Jr))
        gscale = jnp.maximum(1.0, jnp.max(jnp.abs(grad_f), initial=0.0))
        stationarity = jnp.max(jnp.abs(grad_f + constraint_grad), initial=0.0) / gscale
        ls_lam, ls_nu = jnp.zeros_like(c), jnp.zeros_like(g)
        if Jc.shape[0] + mi > 0:
            def certify():
                cert, lam_ls, nu_ls = _ls_multipliers(grad_f, Jc, Jgi, gi, z, self.lower, self.upper,
                                                      ACTIVE_FACTOR * tol_violation, eq_gram(), ineq_gram,
                                                      self.factor, self.solve_factored)
                return cert / gscale, lam_ls, nu_ls

            def skip():
                return jnp.asarray(jnp.inf, z.dtype), ls_lam, ls_nu

            # Under vmap only the feasible lanes are certified (qdz.lanes), not every lane.
            cert, ls_lam, ls_nu = lane_cond(viol <= tol_violation, lambda _: certify(), lambda _: skip(), None)
            stationarity = jnp.minimum(stationarity, cert)
        merit = _merit(wf * f, c, g, lam, nu, mu, mask)
        return dict(f=f, r=r if self.residual is not None else None, c=c, g=g, grad=grad, H=H, viol=viol,
                    finite=finite, merit=merit,
                    Jc=Jc, Jgi=Jgi, Jr=Jr if self.residual is not None else None, act_i=act_i,
                    stationarity=stationarity, merit_gradient=jnp.max(jnp.abs(grad), initial=0.0),
                    lam_new=lam_new, nu_new=jnp.maximum(0.0, nu + mu * g) * mask, ls_lam=ls_lam, ls_nu=ls_nu)


#: Relative ridges on the least-squares system of :func:`kkt_certificate`, each tried, the best
#: certificate kept.  The gait NLP has exactly dependent equality rows (the system is singular),
#: where a ridge picks near-minimum-norm multipliers, and also nearly dependent ones (the amble's
#: impact rows: singular values 1e-10 of the largest), whose multipliers a ridge of 1e-12 cuts off
#: and 1e-16 resolves: at IPOPT's amble solution the certificate is 1.6e-2 with 1e-12 alone, 8.8e-5
#: with 1e-16 (BENCHMARKS.md, session 8).  A smaller ridge cannot flatter the test: the residual is
#: recomputed with the multipliers used, plus a bound on the rounding of that product.
LS_RIDGES = (1e-12, 1e-14, 1e-16)
#: Steps of iterated Tikhonov refinement of each ridge's multipliers, on its own factorization
#: (:func:`_ls_multipliers`).  The ridged normal equations square J's conditioning; where rows are
#: nearly dependent they leave the fit a residual and can give an active inequality's multiplier
#: the wrong sign, which the certificate charges.  At the amble's valley floor (BENCHMARKS.md,
#: session 27: stationary to 3.3e-7 by an SVD least squares) one solve per ridge certified 2.3e-4
#: and the lane stalled at max_outer; two steps certify ~1e-5.  Each step costs one solve with the
#: factorization at hand, no factorization.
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
        args = [a if batched else jnp.broadcast_to(a, (axis_size,) + a.shape) for a, batched in zip(args, in_batched)]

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


def _ls_multipliers(grad_f, Jc, Jgi, gi, z, lower, upper, act_tol, gram_eq=None, ineq_gram=None,
                    factor=None, solve_factored=None):
    """(certificate, lambda (m_e,), nu (m_i + 2 n,)).  The certificate is an upper bound on min ||grad f + J_c^T lambda + J_g^T nu - nu_lo + nu_hi||_inf over free
    lambda and nonnegative nu, nu_lo, nu_hi supported on the active rows (g_i > -act_tol, bounds
    within act_tol): the stationarity of the best multipliers, independent of the AL's estimates.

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
    n, me, mi = z.size, Jc.shape[0], Jgi.shape[0]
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
    # Opposite pairs by two fixed random projections (exact negatives agree in both).
    proj = Jgi @ jax.random.normal(jax.random.PRNGKey(0), (n, 2), Jgi.dtype)
    opposite = jnp.all(jnp.abs(proj[:, None, :] + proj[None, :, :])
                       <= PAIR_TOL * (jnp.abs(proj[:, None, :]) + jnp.abs(proj[None, :, :]) + 1e-300), axis=-1)
    partnered = jnp.any(opposite & act[:, None] & act[None, :] & ~jnp.eye(mi, dtype=bool), axis=1)
    # |fl(rows^T lam) - rows^T lam| <= gamma |rows|^T |lam| (the standard bound for a sum of m terms).
    gamma = (me + mi) * jnp.finfo(z.dtype).eps
    g_kept = grad_f * keep
    best = None
    for rel in LS_RIDGES:
        F = factor(AtA + rel * top * jnp.eye(n, dtype=AtA.dtype))
        lam = -(A @ solve_factored(F, g_kept))
        for _ in range(LS_REFINE):
            lam = lam - A @ solve_factored(F, g_kept + A.T @ lam)
        cand = _certify(lam, grad_f, rows, keep, lo_act, hi_act, act, partnered, norms, me, gamma)
        best = cand if best is None else jax.tree.map(lambda a, b: jnp.where(cand[0] < best[0], a, b), cand, best)
    return best


def _certify(lam, grad_f, rows, keep, lo_act, hi_act, act, partnered, norms, me, gamma):
    """(certificate, lambda, nu) for the multipliers ``lam`` (see :func:`_ls_multipliers`)."""
    r = grad_f + rows.T @ lam
    err = gamma * (jnp.abs(rows).T @ jnp.abs(lam))  # bounds the rounding of r: the test never flatters
    free = jnp.max((jnp.abs(r) + err) * keep, initial=0.0)
    # A lower bound's row is -e_i (multiplier r_i must be >= 0), an upper bound's +e_i (-r_i >= 0).
    wrong = jnp.where(lo_act & hi_act, 0.0, jnp.where(lo_act, jnp.maximum(0.0, err - r),
                                                         jnp.where(hi_act, jnp.maximum(0.0, r + err), 0.0)))
    bounds = jnp.max(wrong, initial=0.0)
    m = lam[me:]
    ineq = jnp.sum(jnp.where(act & ~partnered, jnp.maximum(0.0, -m), 0.0) * norms)
    out = jnp.maximum(free, bounds) + ineq
    nu = jnp.concatenate([jnp.where(act, jnp.maximum(m, 0.0), 0.0), jnp.where(lo_act, jnp.maximum(r, 0.0), 0.0),
                          jnp.where(hi_act, jnp.maximum(-r, 0.0), 0.0)])
    ok = jnp.isfinite(out)
    return (jnp.where(ok, out, jnp.inf), jnp.where(ok, lam[:me], 0.0), jnp.where(ok, nu, 0.0))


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
    return State(z=z0, lam=lam, nu=nu, mu=mu, delta=jnp.asarray(options.delta0, z0.dtype),
                 delta_factor=jnp.asarray(2.0, z0.dtype), omega=jnp.asarray(options.omega0, z0.dtype),
                 violation=jnp.asarray(jnp.inf, z0.dtype), violation_ref=jnp.asarray(jnp.inf, z0.dtype),
                 objective=jnp.asarray(jnp.nan, z0.dtype), eq_values=jnp.full(c.shape, jnp.nan, z0.dtype),
                 ineq_values=jnp.full((mi,), jnp.nan, z0.dtype), stationarity=jnp.asarray(jnp.inf, z0.dtype),
                 accepted=jnp.asarray(False), inner=zero, outer=zero, iterations=zero, factorizations=zero,
                 status=jnp.asarray(Status.RUNNING, jnp.int32),
                 phase=jnp.asarray(0 if options.feasibility_first else 1, jnp.int32), tries=zero)


RETRIES = ("in-step", "next-step")
#: The values each string option of :class:`Options` may take.
CHOICES = {"curvature": ("gauss-newton", "exact"), "geodesic_derivative": ("difference", "forward-mode"),
           "retry": RETRIES}


def step(problem: _Problem, state: State, options: Options) -> State:
    """One iteration: an LM step on the merit, or, when the inner solve is done, an outer update.
    With ``options.retry == 'next-step'`` one damping of an iteration (see :class:`Options`):
    a rejected attempt that the iteration would retry returns the state with the next damping,
    the iteration not yet counted."""
    if options.geodesic_derivative not in ("difference", "forward-mode"):
        raise ValueError("geodesic_derivative must be 'difference' or 'forward-mode', "
                         f"got {options.geodesic_derivative!r}")
    if options.retry not in RETRIES:
        raise ValueError(f"retry must be one of {', '.join(RETRIES)}, got {options.retry!r}")
    next_step = options.retry == "next-step"
    s = state
    mask = problem.gmask(s.z)
    wf = (s.phase == 1).astype(s.z.dtype)
    lin = problem.linearize(s.z, s.lam, s.nu, s.mu, mask, options.curvature,
                            options.tol_violation, wf)
    grad, H = lin["grad"], lin["H"]
    mi = lin["act_i"].shape[0]  # the inequalities without the bounds
    gi = lin["g"][:mi]

    # ---- LM step, retried with more damping until accepted (at most max_tries) ----------------
    dH = jnp.abs(jnp.diag(H))
    scale = jnp.maximum(dH, 1.0 / problem.typical ** 2)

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
            use = jnp.all(jnp.isfinite(a)) & (2.0 * jnp.sqrt(jnp.sum(scale * a * a)) <= options.geodesic_alpha * norm_v)
            a = jnp.where(use, a, 0.0)
            ga, vHa, aHa = grad @ a, (H @ v) @ a, a @ H @ a
        else:
            a = jnp.zeros_like(v)
            ga = vHa = aHa = jnp.zeros_like(gv)

        def trial(t):  # rho, acceptance, f and violation of the step t v + t^2 / 2 a
            dz = t * v + 0.5 * t ** 2 * a
            f_t = problem.f(s.z + dz)
            c_t, g_t = problem.cg(s.z + dz)
            merit_trial = _merit(wf * f_t, c_t, g_t, s.lam, s.nu, s.mu, mask)
            # The quadratic model's decrease at dz: -(grad . dz + dz^T H dz / 2).
            predicted = -(t * gv + 0.5 * t ** 2 * ga
                          + 0.5 * (t ** 2 * vHv + t ** 3 * vHa + 0.25 * t ** 4 * aHa))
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
            rejected, shorter, (jnp.zeros((), jnp.int32), jnp.ones_like(gv), zero, jnp.asarray(False), zero, zero,
                                jnp.zeros_like(lin["c"]), jnp.zeros_like(gi)))
        t = jnp.where(ok, t, 1.0)  # a rejected attempt reports its full step (the stall test's size)
        return t * v + 0.5 * t ** 2 * a, rho, ok, factor_ok, t == 1.0, f_t, viol_t, c_t, gi_t

    def retry(carry):
        tries, delta, factor, *_ = carry
        dz, rho, accept, factor_ok, full, f_t, viol_t, c_t, gi_t = attempt(delta)
        next_delta = jnp.where(accept, delta, delta * factor)
        next_factor = jnp.where(accept, factor, factor * 2.0)
        return tries + 1, next_delta, next_factor, dz, rho, accept, factor_ok, full, f_t, viol_t, c_t, gi_t

    # An iteration that ends the inner solve (known from the linearization alone) makes an outer
    # update instead of a step: no LM system is solved for it.
    feasible = lin["viol"] <= options.tol_violation
    ends_inner = jnp.where(s.phase == 0, feasible | (s.inner >= options.max_feasibility),
                           lin["stationarity"] <= s.omega) | (s.inner >= options.max_inner) \
        | (s.delta >= options.delta_max)
    if next_step:  # decided at the iteration's first call, with its damping (s.delta is a retry's)
        ends_inner = ends_inner & (s.tries == 0)

    def again(carry):
        tries, delta, _, _, _, accept, *_ = carry
        return ~accept & (tries < options.max_tries) & (delta < options.delta_max) & ~ends_inner

    zero = jnp.zeros_like(s.z)
    init_carry = (jnp.zeros((), jnp.int32), s.delta, s.delta_factor, zero, jnp.zeros_like(s.delta),
                  jnp.asarray(False), jnp.asarray(False), jnp.asarray(True), lin["f"], lin["viol"], lin["c"], gi)
    if next_step:  # one attempt (none when the iteration makes an outer update)
        out = lane_while(lambda c: (c[0] == 0) & ~ends_inner, retry, init_carry)
        more = again((s.tries + out[0],) + out[1:])  # the loop's own test, on the iteration's tries so far
    else:  # under vmap the retries run only on the lanes still retrying (qdz.lanes), not the whole batch
        out = lane_while(again, retry, init_carry)
    tries, delta, factor, dz, rho, accept, factor_ok, full, f_t, viol_t, c_t, gi_t = out
    tiny = jnp.max(jnp.abs(dz), initial=0.0) <= 1e-15 * (1.0 + jnp.max(jnp.abs(s.z), initial=0.0))
    # Nielsen's rule after a full step; a shortened step keeps the damping.
    delta_acc = jnp.where(full, delta * jnp.maximum(options.delta_shrink, 1.0 - (2.0 * rho - 1.0) ** 3), delta)
    new_delta = jnp.where(accept, jnp.maximum(delta_acc, options.delta_min), delta)
    new_factor = jnp.where(accept, 2.0, factor)
    lm = s.replace(z=jnp.where(accept, s.z + dz, s.z), delta=new_delta, delta_factor=new_factor,
                   accepted=s.accepted | accept, inner=s.inner + 1, iterations=s.iterations + 1)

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
        lam=lin["lam_new"], nu=lin["nu_new"],
        mu=jnp.where(grow, jnp.minimum(s.mu * options.mu_growth, options.mu_max), s.mu),
        omega=jnp.maximum(s.omega * 0.1, options.tol_stationarity),
        violation_ref=jnp.where(grow, jnp.minimum(viol, s.violation_ref), viol),
        accepted=jnp.asarray(False), inner=jnp.zeros((), jnp.int32), outer=s.outer + 1,
        delta=jnp.minimum(s.delta, options.delta0),
        delta_factor=jnp.asarray(2.0, s.delta.dtype))
    outer_status = jnp.select([converged, infeasible, stalled], [Status.SUCCESS, Status.INFEASIBLE, Status.STALLED],
                              Status.RUNNING)
    outer = outer.replace(status=jnp.asarray(outer_status, jnp.int32))

    # ---- feasibility phase: least squares on the constraints alone, then the AL starts from the
    # feasible point with the least-squares multipliers (or from where the phase stagnated).
    start = s.replace(
        lam=jnp.where(feasible, lin["ls_lam"], s.lam), nu=jnp.where(feasible, lin["ls_nu"], s.nu),
        phase=jnp.ones((), jnp.int32), omega=jnp.asarray(options.omega0, s.omega.dtype), violation_ref=viol,
        accepted=jnp.asarray(False), inner=jnp.zeros((), jnp.int32), outer=s.outer + 1,
        delta=jnp.minimum(s.delta, options.delta0), delta_factor=jnp.asarray(2.0, s.delta.dtype),
        status=jnp.asarray(jnp.where(converged, Status.SUCCESS, Status.RUNNING), jnp.int32))
    outer = jax.tree.map(lambda a, b: jnp.where(s.phase == 0, a, b), start, outer)

    inner_done = ends_inner | (tiny & factor_ok)
    new = jax.tree.map(lambda a, b: jnp.where(inner_done, a, b), outer, lm)
    # f and the violation at the new z: the accepted trial's (its merit evaluated them), else z's own.
    moved = accept & ~inner_done
    new = new.replace(violation=jnp.where(moved, viol_t, viol), objective=jnp.where(moved, f_t, f),
                      eq_values=jnp.where(moved, c_t, lin["c"]), ineq_values=jnp.where(moved, gi_t, gi),
                      stationarity=lin["stationarity"],
                      factorizations=s.factorizations + tries)
    capped = (new.iterations >= options.max_iter) | (new.outer >= options.max_outer)
    status = jnp.where(~lin["finite"], Status.NONFINITE,
                       jnp.where((new.status == Status.RUNNING) & capped, Status.MAX_ITERATIONS, new.status))
    new = new.replace(status=jnp.asarray(status, jnp.int32), tries=jnp.zeros((), jnp.int32))
    if next_step:  # a rejected attempt the iteration retries: only the damping (and the count) moves on
        pending = s.replace(delta=delta, delta_factor=factor, tries=s.tries + tries,
                            factorizations=s.factorizations + tries)
        new = jax.tree.map(lambda a, b: jnp.where(more, a, b), pending, new)
    # A lane that is done stays frozen.
    return jax.tree.map(lambda old, nw: jnp.where(s.status == Status.RUNNING, nw, old), s, new)


def terminate(state: State) -> jax.Array:
    """True when the lane is done."""
    return state.status != Status.RUNNING


def _result(problem: _Problem, s: State, wall_time) -> Result:
    """The result of a final state; f and the violation at z are the state's (evaluated where z
    was: by the linearization at z, or by the trial step that was accepted), not evaluated again."""
    return Result(z=s.z, objective=s.objective, max_violation=s.violation, stationarity=s.stationarity,
                  eq_values=s.eq_values, ineq_values=s.ineq_values, multipliers_eq=s.lam, multipliers_ineq=s.nu,
                  iterations=s.iterations, outer_iterations=s.outer, factorizations=s.factorizations,
                  penalty=s.mu, status=s.status, converged=s.status == Status.SUCCESS,
                  wall_time=jnp.asarray(wall_time, s.z.dtype))


def _problem(objective, residual, eq, ineq, lower, upper, params, z0, jac, typical=None):
    if (objective is None) == (residual is None):
        raise ValueError("give exactly one of objective (a scalar) and residual (least squares)")
    n = jnp.shape(z0)[-1]
    lower = jnp.full(n, -jnp.inf) if lower is None else jnp.broadcast_to(jnp.asarray(lower, float), (n,))
    upper = jnp.full(n, jnp.inf) if upper is None else jnp.broadcast_to(jnp.asarray(upper, float), (n,))
    jac = jac or {}
    unknown = set(jac) - set(JAC_KEYS)
    if unknown:
        raise ValueError(f"jac keys must be among {', '.join(JAC_KEYS)}; got {sorted(unknown)}")
    typical = jnp.ones(n) if typical is None else jnp.broadcast_to(jnp.asarray(typical, float), (n,))
    return _Problem(params=params, lower=lower, upper=upper, typical=typical, objective=objective, residual=residual, eq=eq,
                    ineq=ineq, residual_jac=jac.get("residual"), eq_jac=jac.get("eq"), ineq_jac=jac.get("ineq"),
                    constraints=jac.get("constraints"), constraints_jac=jac.get("constraints_jac"),
                    lagrangian_hessian=jac.get("lagrangian_hessian"), structure=jac.get("structure"))


#: The structured-derivative hooks ``solve(..., jac=)`` accepts.
JAC_KEYS = ("residual", "eq", "ineq", "constraints", "constraints_jac", "lagrangian_hessian", "structure")


def problem(objective: Callable | None, z0, *, residual: Callable | None = None, eq: Callable | None = None,
            ineq: Callable | None = None, lower=None, upper=None, params=None, jac: dict | None = None,
            typical=None) -> _Problem:
    """The problem :func:`solve` would solve (same arguments, no options), for :func:`init`,
    :func:`step` and :func:`solve_pool`."""
    return _problem(objective, residual, eq, ineq, lower, upper, params, z0, jac, typical)


def solve(objective: Callable | None, z0, *, residual: Callable | None = None, eq: Callable | None = None,
          ineq: Callable | None = None, lower=None, upper=None, params=None, options: Options | None = None,
          jac: dict[str, Callable] | None = None, typical=None) -> Result:
    """Solve one problem (see the module docstring); works under ``jax.jit`` and ``jax.vmap``.

    Args:
      objective: ``f(z, params) -> ()``, or None when ``residual`` is given.
      z0: (n,) starting point.
      residual: ``r(z, params) -> (m_r,)``; the objective is then 0.5 ||r||^2 (Gauss–Newton).
      eq: ``c(z, params) -> (m_e,)``, constraints c = 0.
      ineq: ``g(z, params) -> (m_i,)``, constraints g <= 0.
      lower, upper: (n,) bounds or scalars; +-inf (the default) means none.
      params: any pytree passed to the functions (traced: vmap over it for a sweep).
      options: :class:`Options`.
      jac: optional structured derivatives, by key: ``'residual'``, ``'eq'``, ``'ineq'``:
        ``J(z, params) -> (m, n)`` (default ``jax.jacfwd``); ``'constraints'``:
        ``(z, params) -> (c, g)``, both constraint vectors from one evaluation; and
        ``'constraints_jac'``: ``(z, params) -> (c, g, J_c, J_g)``, values and Jacobians from one
        evaluation (an NLP whose equalities and inequalities share expensive terms gives these so
        that the terms are computed once per iterate); ``'lagrangian_hessian'``:
        ``(z, params, w_eq, w_ineq) -> (n, n)``, the Hessian of w_eq . c + w_ineq . g (default
        ``jax.hessian``; used with ``curvature='exact'``); ``'structure'``: a
        :class:`JacobianStructure` (not a function): the block sparsity of J_c and J_g, for a
        blockwise Gauss–Newton matrix.

    Returns:
      :class:`Result`.  ``wall_time`` is measured only for an eager (un-jitted) call.
    """
    return solve_problem(_problem(objective, residual, eq, ineq, lower, upper, params, z0, jac, typical), z0,
                         options or Options())


def solve_problem(problem: _Problem, z0, options: Options) -> Result:
    """:func:`solve` of a problem built by :func:`problem`."""
    traced = isinstance(jnp.asarray(z0), jax.core.Tracer)
    t0 = time.perf_counter()
    state = init(problem, z0, options)
    state = jax.lax.while_loop(lambda s: ~terminate(s), lambda s: step(problem, s, options), state)
    if traced:
        return _result(problem, state, jnp.nan)
    jax.block_until_ready(state)
    return _result(problem, state, time.perf_counter() - t0)


def solve_pool(build: Callable, z0s, params, options: Options, lanes: int, parents=None) -> Result:
    """Solve N problems on ``lanes`` vmapped lanes, each lane taking the next unsolved problem as
    soon as its own is done (a work pool), instead of all lanes running until the slowest is done.

    A batch vmapped in lockstep costs (lanes x the slowest lane's iterations); on the gait sweep
    that wasted ~44 % of the lane-iterations (BENCHMARKS.md).  Here the lanes are refilled inside
    the compiled loop (no host round trip): after each iteration the lanes that finished write
    their :class:`Result` into the output at their problem's index and are re-initialised
    (:func:`init`) with the next problems, so the cost is about (the sum of all iterations /
    lanes).  A lane's arithmetic does not depend on the other lanes, so each problem's result is
    the one a vmapped batch of the same lane count gives it.

    **Continuation** (``parents``): problem i may list other problems of the pool as its parents
    (indices, -1 for none).  It waits until all of them are done and then starts from the
    solution of the first one in its list that converged (a warm start), or from ``z0s[i]`` if
    none did.  A problem without parents starts at once from ``z0s[i]``.  Free lanes take the
    problems that may start, lowest index first.  Waiting for every parent, not just the first to
    converge, makes each start (and so each result) independent of the lane count and of which
    lane finishes first.  The parent graph must be acyclic (a parent's index need not be lower):
    a cycle would leave its problems unsolved forever, so :func:`qdz.sweep.continuation_parents`
    builds it from a grid's distances to its seed points.  Without ``parents`` every problem
    starts from its own z0, in index order.

    Args:
      build: ``(z0 (n,), params) -> problem`` for one problem (see :func:`problem`), called with
        the point each lane starts from; its functions (the problem's static part) must not
        depend on the arguments.
      z0s: (N, n) starting points.  params: a pytree with a leading axis N.
      options: :class:`Options` (shared).  lanes: static lane count (at most N are used).
      parents: optional (N, P) int array of parent indices, -1 padded.

    Returns:
      :class:`Result` with a leading axis N; ``wall_time`` is NaN.
    """
    n_problems = z0s.shape[0]
    lanes = max(1, min(int(lanes), n_problems))
    if parents is None:
        parents = jnp.full((n_problems, 1), -1, jnp.int32)
    parents = jnp.asarray(parents, jnp.int32)
    has_parent = parents >= 0
    safe_parents = jnp.where(has_parent, parents, 0)

    def build_lanes(points, z_start):  # each lane's problem, built from where it starts (as solve does)
        at = jnp.minimum(points, n_problems - 1)  # a lane past the end holds the last one, frozen
        return jax.vmap(build)(z_start, jax.tree.map(lambda a: a[at], params))

    def start(points, z_start):  # the lanes' problems and initial states
        lane_problems = build_lanes(points, z_start)
        return lane_problems, jax.vmap(lambda pr, z: init(pr, z, options))(lane_problems, z_start)

    def result_of(lane_problems, states):
        return jax.vmap(lambda pr, s: _result(pr, s, jnp.nan))(lane_problems, states)

    def assign(free, points, finished, results):
        """The problems the free lanes take (N for none) and where each starts."""
        conv = finished & results.converged
        parent_conv = has_parent & conv[safe_parents]
        # Taken: finished, or held by a lane that is not free.
        taken = finished.at[jnp.where(free, n_problems, points)].set(True, mode="drop")
        may_start = ~taken & jnp.all(~has_parent | finished[safe_parents], axis=1)
        ready = jnp.nonzero(may_start, size=lanes, fill_value=n_problems)[0]
        rank = jnp.cumsum(free) - 1
        points = jnp.where(free, ready[jnp.clip(rank, 0, lanes - 1)], n_problems)
        row = jnp.minimum(points, n_problems - 1)
        first = jnp.argmax(parent_conv[row], axis=1)  # the first converged parent, if any
        warm = jnp.any(parent_conv[row], axis=1)
        z_start = jnp.where(warm[:, None], results.z[safe_parents[row, first]], z0s[row])
        return points, z_start

    template = jax.eval_shape(lambda pz: result_of(*start(*pz)),
                              (jnp.zeros(lanes, jnp.int32), jnp.zeros((lanes,) + z0s.shape[1:], z0s.dtype)))
    results = jax.tree.map(lambda a: jnp.zeros((n_problems,) + a.shape[1:], a.dtype), template)
    finished = jnp.zeros(n_problems, bool)
    points, z_start = assign(jnp.ones(lanes, bool), jnp.full(lanes, n_problems), finished, results)
    lane_problems, states = start(points, z_start)

    def steps(lane_problems, states):
        if lanes == 1:  # one lane: the single solve's step, not a vmapped batch of one
            one = jax.tree.map(lambda a: a[0], (lane_problems, states))
            return jax.tree.map(lambda a: a[None], step(*one, options))
        return jax.vmap(lambda pr, s: step(pr, s, options))(lane_problems, states)

    def body(carry):
        lane_problems, states, points, finished, results = carry
        states = steps(lane_problems, states)
        done = terminate(states) & (points < n_problems)

        def harvest(carry):
            lane_problems, states, points, finished, results = carry
            out = result_of(lane_problems, states)
            where = jnp.where(done, points, n_problems)  # out of range: dropped
            results = jax.tree.map(lambda r, o: r.at[where].set(o, mode="drop"), results, out)
            finished = finished.at[where].set(True, mode="drop")
            free = done | (points >= n_problems)
            new_points, z_start = assign(free, points, finished, results)
            refill = free & (new_points < n_problems)

            def refilled(fresh, old):
                return jnp.where(refill.reshape((-1,) + (1,) * (fresh.ndim - 1)), fresh, old)

            fresh_problems, fresh_states = start(new_points, z_start)
            states = jax.tree.map(refilled, fresh_states, states)
            # Leaf by leaf: a build may return new (equivalent) function objects, the problem's
            # static part, which therefore stays the first build's.
            lane_problems = jax.tree.unflatten(jax.tree.structure(lane_problems), [
                refilled(f, o) for f, o in zip(jax.tree.leaves(fresh_problems), jax.tree.leaves(lane_problems))])
            points = jnp.where(free, new_points, points)
            return lane_problems, states, points, finished, results

        return jax.lax.cond(jnp.any(done), harvest, lambda c: c, (lane_problems, states, points, finished, results))

    carry = (lane_problems, states, points, finished, results)
    carry = jax.lax.while_loop(lambda c: jnp.any(c[2] < n_problems), body, carry)
    return carry[4]


def solve_with_history(objective, z0, *, verbose: bool = False, **kwargs) -> tuple[Result, list[dict[str, float]]]:
    """:func:`solve` for one problem outside jit, recording each iteration: violation,
    objective, stationarity, penalty, damping, outer and inner counts, the size of the active set
    (inequality and bound rows in the merit) and how many rows entered or left it, and status.  With
    ``verbose`` each iteration is also printed, one line each."""
    options = kwargs.pop("options", None) or Options()
    problem = _problem(objective, kwargs.pop("residual", None), kwargs.pop("eq", None), kwargs.pop("ineq", None),
                       kwargs.pop("lower", None), kwargs.pop("upper", None), kwargs.pop("params", None), z0,
                       kwargs.pop("jac", None), kwargs.pop("typical", None))
    if kwargs:
        raise TypeError(f"unexpected arguments {sorted(kwargs)}")
    t0 = time.perf_counter()
    step_fn = jax.jit(lambda s: step(problem, s, options))
    # Committed to one device like every step's output, so that the second call does not compile
    # the step again (jit keys on the arguments' shardings, and uncommitted arrays have none).
    state = jax.device_put(init(problem, z0, options), jax.devices()[0])
    @jax.jit
    def active_set(s):
        g = problem.g(s.z)
        return problem.gmask(s.z) & (g + s.nu / s.mu > 0)

    history = []
    last = active_set(state)
    while not bool(terminate(state)):
        state = step_fn(state)
        act = active_set(state)
        history.append({"iteration": int(state.iterations), "outer": int(state.outer),
                        "violation": float(state.violation), "objective": float(state.objective),
                        "stationarity": float(state.stationarity), "penalty": float(state.mu),
                        "damping": float(state.delta), "factorizations": int(state.factorizations), "active": int(act.sum()),
                        "active_changed": int((act != last).sum()), "status": status_name(state.status)})
        last = act
        if verbose:
            h = history[-1]
            print(f"{h['iteration']:5d} {h['outer']:3d}  viol {h['violation']:.3e}  f {h['objective']:+.6e}  "
                  f"stat {h['stationarity']:.2e}  mu {h['penalty']:.1e}  delta {h['damping']:.1e}  "
                  f"active {h['active']} ({h['active_changed']:+d})  {h['status']}")
    return _result(problem, state, time.perf_counter() - t0), history
