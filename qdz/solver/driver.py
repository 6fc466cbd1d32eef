"""The loop drivers: ``solve``, ``solve_problem``, ``solve_pool`` and ``solve_with_history``."""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from qdz.solver.lm import init, step, terminate
from qdz.solver.problem import _Problem
from qdz.solver.types import Options, Result, State, Status, WarmStart, status_name


def _result(problem: _Problem, s: State, wall_time) -> Result:
    """The result of a final state; f and the violation at z are the state's (evaluated where z
    was: by the linearization at z, or by the trial step that was accepted), not evaluated again."""
    return Result(
        z=s.z,
        objective=s.objective,
        max_violation=s.violation,
        stationarity=s.stationarity,
        eq_values=s.eq_values,
        ineq_values=s.ineq_values,
        multipliers_eq=s.lam,
        multipliers_ineq=s.nu,
        iterations=s.iterations,
        outer_iterations=s.outer,
        factorizations=s.factorizations,
        penalty=s.mu,
        status=s.status,
        converged=s.status == Status.SUCCESS,
        wall_time=jnp.asarray(wall_time, s.z.dtype),
    )


#: The structured-derivative hooks ``solve(..., jac=)`` accepts.
JAC_KEYS = (
    "residual",
    "eq",
    "ineq",
    "constraints",
    "constraints_jac",
    "lagrangian_hessian",
    "structure",
)
#: The keyword arguments of :func:`problem` (and so of :func:`solve` besides ``options``).
PROBLEM_ARGS = ("residual", "eq", "ineq", "lower", "upper", "params", "jac", "typical")


def problem(
    objective: Callable | None,
    z0,
    *,
    residual: Callable | None = None,
    eq: Callable | None = None,
    ineq: Callable | None = None,
    lower=None,
    upper=None,
    params=None,
    jac: dict | None = None,
    typical=None,
) -> _Problem:
    """The problem :func:`solve` would solve (same arguments, no options), for :func:`init`,
    :func:`step` and :func:`solve_pool`."""
    if (objective is None) == (residual is None):
        raise ValueError("give exactly one of objective (a scalar) and residual (least squares)")
    n = jnp.shape(z0)[-1]
    lower = (
        jnp.full(n, -jnp.inf)
        if lower is None
        else jnp.broadcast_to(jnp.asarray(lower, float), (n,))
    )
    upper = (
        jnp.full(n, jnp.inf) if upper is None else jnp.broadcast_to(jnp.asarray(upper, float), (n,))
    )
    jac = jac or {}
    unknown = set(jac) - set(JAC_KEYS)
    if unknown:
        raise ValueError(f"jac keys must be among {', '.join(JAC_KEYS)}; got {sorted(unknown)}")
    typical = (
        jnp.ones(n) if typical is None else jnp.broadcast_to(jnp.asarray(typical, float), (n,))
    )
    return _Problem(
        params=params,
        lower=lower,
        upper=upper,
        typical=typical,
        objective=objective,
        residual=residual,
        eq=eq,
        ineq=ineq,
        residual_jac=jac.get("residual"),
        eq_jac=jac.get("eq"),
        ineq_jac=jac.get("ineq"),
        constraints=jac.get("constraints"),
        constraints_jac=jac.get("constraints_jac"),
        lagrangian_hessian=jac.get("lagrangian_hessian"),
        structure=jac.get("structure"),
    )


def solve(
    objective: Callable | None,
    z0,
    *,
    residual: Callable | None = None,
    eq: Callable | None = None,
    ineq: Callable | None = None,
    lower=None,
    upper=None,
    params=None,
    options: Options | None = None,
    jac: dict[str, Callable] | None = None,
    typical=None,
) -> Result:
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
    pr = problem(
        objective,
        z0,
        residual=residual,
        eq=eq,
        ineq=ineq,
        lower=lower,
        upper=upper,
        params=params,
        jac=jac,
        typical=typical,
    )
    return solve_problem(pr, z0, options or Options())


#: Iterations a warm start (:class:`WarmStart`) is given before its problem restarts cold from
#: the same z0 (:func:`solve_problem`).  The slowest warm starts that converge on the maps
#: measured take 233 iterations (the 32 x 32 map's tangent starts on the CPU) and 207 (learned
#: starts); a learned warm start of qd12 that ends MAX_ITERATIONS at 1,000 converges cold in 9
#: (docs/decisions.md#warm-fallback).
WARM_BUDGET = 300


def solve_problem(problem: _Problem, z0, options: Options, warm: WarmStart | None = None) -> Result:
    """:func:`solve` of a problem built by :func:`problem`; ``warm``: the multipliers and penalty
    of a solved neighbour (:class:`qdz.solver.types.WarmStart`).

    A warm start that ends without SUCCESS, or is still running after :data:`WARM_BUDGET`
    iterations, restarts cold from the same z0 (:func:`init` without ``warm``), its iterations
    counted on (``options.max_iter`` caps both together): a warm start is a guess about the
    multipliers and the penalty, and a wrong one must not cost the solve.  The cold restart's
    arithmetic is the cold solve's, so its result is the cold solve's with the warm iterations
    added.  A warm start that converges within the budget is unchanged."""
    traced = isinstance(jnp.asarray(z0), jax.core.Tracer)
    t0 = time.perf_counter()
    state = init(problem, z0, options, warm)
    if warm is None:
        state = jax.lax.while_loop(
            lambda s: ~terminate(s), lambda s: step(problem, s, options), state
        )
    else:
        state = _warm_loop(problem, z0, options, warm, state)
    if traced:
        return _result(problem, state, jnp.nan)
    jax.block_until_ready(state)
    return _result(problem, state, time.perf_counter() - t0)


def _warm_loop(problem: _Problem, z0, options: Options, warm: WarmStart, state: State) -> State:
    """The loop of a warm-started :func:`solve_problem`, with its fallback to a cold start: one
    step function in the loop (a second loop would trace and compile the step twice)."""
    cold = init(problem, z0, options)
    # A lane whose warm penalty is NaN starts cold already: it has nothing to fall back to.
    may_fall_back = jnp.isfinite(jnp.asarray(warm.mu))

    def body(carry):
        s, may = carry
        s = step(problem, s, options)
        ended = terminate(s) | (s.iterations >= WARM_BUDGET)
        back = may & ended & (s.status != Status.SUCCESS) & (s.iterations < options.max_iter)
        restart = cold.replace(iterations=s.iterations, factorizations=s.factorizations)
        s = jax.tree.map(lambda r, a: jnp.where(back, r, a), restart, s)
        return s, may & ~back

    state, _ = jax.lax.while_loop(lambda c: ~terminate(c[0]), body, (state, may_fall_back))
    return state


def solve_pool(
    build: Callable,
    z0s,
    params,
    options: Options,
    lanes: int,
    parents=None,
    warm: WarmStart | None = None,
    warm_max_iter: int | None = None,
) -> Result:
    """Solve N problems on ``lanes`` vmapped lanes, each lane taking the next unsolved problem as
    soon as its own is done (a work pool), instead of all lanes running until the slowest is done.

    A batch vmapped in lockstep costs (lanes x the slowest lane's iterations); on the gait sweep
    that wastes ~44 % of the lane-iterations.  Here the lanes are refilled inside the compiled
    loop (no host round trip): after each iteration the lanes that finished write their
    :class:`Result` into the output at their problem's index and are re-initialised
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
    a cycle would leave its problems unsolved forever, so
    :func:`qdz.workflows.sweep.continuation_parents` builds it from a grid's distances to its
    seed points.  Without ``parents`` every problem starts from its own z0, in index order.  A
    problem in a cycle (one that lists itself, say) is never started: its result keeps status
    RUNNING and zeros elsewhere, and the pool ends without it (how a sweep leaves out a batch's
    padding).

    **Warm starts** (``warm``): problem i starts with its own multipliers and penalty,
    ``init(problem, z0s[i], options, warm_i)`` (:class:`qdz.solver.types.WarmStart`; a NaN
    penalty: that problem starts cold), so its result is :func:`solve_problem`'s with
    ``warm=warm_i`` (to the rounding of a vmapped batch when lanes > 1).  A problem that starts
    from a converged parent's solution starts cold there, as without ``warm`` (its own warm start
    belongs to its own z0, not to the parent's solution).

    **A cap for warm starts** (``warm_max_iter``, static): a lane that started from its problem's
    own warm start (a finite penalty; not a cold start, not a parent's solution) is done when its
    state's ``iterations`` reach ``warm_max_iter``, still running: its result is then that
    state's with status MAX_ITERATIONS (converged False), as a solve with
    ``options.max_iter = warm_max_iter`` ends (:func:`qdz.solver.lm.merge`: the outer update that
    would find the point converged does not count as an iteration, so it is not taken).  A lane
    that is done before (SUCCESS or another status) keeps its own result.  A warm start still
    running after that many iterations is a bad start: without the cap one such lane holds the
    whole pool to its end (``options.max_iter``).  Cold lanes keep ``options.max_iter``, and a cap
    at or above it changes nothing.  None (the default), or no ``warm``: no cap, the same program
    as without it.

    Args:
      build: ``(z0 (n,), params) -> problem`` for one problem (see :func:`problem`), called with
        the point each lane starts from; its functions (the problem's static part) must not
        depend on the arguments.
      z0s: (N, n) starting points.  params: a pytree with a leading axis N.
      options: :class:`Options` (shared).  lanes: static lane count (at most N are used).
      parents: optional (N, P) int array of parent indices, -1 padded.
      warm: optional :class:`qdz.solver.types.WarmStart` with a leading axis N.
      warm_max_iter: optional static int >= 1, the warm-started lanes' iteration cap (see above).

    Returns:
      :class:`Result` with a leading axis N; ``wall_time`` is NaN.
    """
    if warm_max_iter is not None and (isinstance(warm_max_iter, bool) or int(warm_max_iter) < 1):
        raise ValueError(f"warm_max_iter must be a positive int or None, not {warm_max_iter!r}")
    return _Pool(build, z0s, params, options, lanes, parents, warm, warm_max_iter).run()


class _PoolCarry(NamedTuple):
    """The pool loop's carry: each lane's problem and state and the problem index it holds
    (N: none), per problem whether it is done and its :class:`Result`, and with a warm cap
    whether each lane started warm (else None: no leaves, the program without a cap)."""

    lane_problems: Any
    states: State
    points: jax.Array
    finished: jax.Array
    results: Result
    capped: jax.Array | None = None


class _Pool:
    """The static parts of :func:`solve_pool` (the problems' data, the warm starts, the lane count
    and the parent graph) and the pieces of its loop."""

    def __init__(self, build, z0s, params, options, lanes, parents, warm=None, warm_max_iter=None):
        self.build, self.z0s, self.params, self.options = build, z0s, params, options
        self.warm = warm
        # The warm lanes' cap; without warm starts there is no warm lane to cap.
        self.warm_max_iter = None if warm is None or warm_max_iter is None else int(warm_max_iter)
        self.n = n_problems = z0s.shape[0]
        self.lanes = max(1, min(int(lanes), n_problems))
        if parents is None:
            parents = jnp.full((n_problems, 1), -1, jnp.int32)
        parents = jnp.asarray(parents, jnp.int32)
        self.has_parent = parents >= 0
        self.safe_parents = jnp.where(self.has_parent, parents, 0)

    def start(self, points, z_start, from_parent):
        """The lanes' problems, built from where each starts (as :func:`solve` does), and their
        initial states: with warm starts, each problem's own, except that a lane starting from a
        parent's solution (``from_parent``) starts cold.  A lane past the end holds the last
        problem, frozen."""
        at = jnp.minimum(points, self.n - 1)
        params = jax.tree.map(lambda a: a[at], self.params)
        lane_problems = jax.vmap(self.build)(z_start, params)
        if self.warm is None:
            states = jax.vmap(lambda pr, z: init(pr, z, self.options))(lane_problems, z_start)
            return lane_problems, states
        warm = jax.tree.map(lambda a: a[at], self.warm)
        warm = warm.replace(mu=jnp.where(from_parent, jnp.nan, warm.mu))  # NaN: cold
        states = jax.vmap(lambda pr, z, w: init(pr, z, self.options, w))(
            lane_problems, z_start, warm
        )
        return lane_problems, states

    def capped_lanes(self, points, from_parent):
        """Whether each lane's start is its problem's own warm start (a finite penalty, not a
        parent's solution): the lanes under the warm cap; None without a cap."""
        if self.warm_max_iter is None:
            return None
        return jnp.isfinite(self.warm.mu[jnp.minimum(points, self.n - 1)]) & ~from_parent

    def cap(self, capped, states: State) -> State:
        """The states with the warm cap: a capped lane still running at ``warm_max_iter``
        iterations ends MAX_ITERATIONS (a converged one keeps SUCCESS)."""
        if capped is None:
            return states
        stop = capped & (states.iterations >= self.warm_max_iter) & ~terminate(states)
        return states.replace(
            status=jnp.where(stop, Status.MAX_ITERATIONS, states.status).astype(states.status.dtype)
        )

    @staticmethod
    def result_of(lane_problems, states) -> Result:
        return jax.vmap(lambda pr, s: _result(pr, s, jnp.nan))(lane_problems, states)

    def assign(self, free, points, finished, results):
        """The problems the free lanes take (N for none), where each starts and whether that
        is a converged parent's solution."""
        n, lanes, has_parent, safe_parents = self.n, self.lanes, self.has_parent, self.safe_parents
        conv = finished & results.converged
        parent_conv = has_parent & conv[safe_parents]
        # Taken: finished, or held by a lane that is not free.
        taken = finished.at[jnp.where(free, n, points)].set(True, mode="drop")
        may_start = ~taken & jnp.all(~has_parent | finished[safe_parents], axis=1)
        ready = jnp.nonzero(may_start, size=lanes, fill_value=n)[0]
        rank = jnp.cumsum(free) - 1
        points = jnp.where(free, ready[jnp.clip(rank, 0, lanes - 1)], n)
        row = jnp.minimum(points, n - 1)
        first = jnp.argmax(parent_conv[row], axis=1)  # the first converged parent, if any
        from_parent = jnp.any(parent_conv[row], axis=1)
        z_start = jnp.where(
            from_parent[:, None], results.z[safe_parents[row, first]], self.z0s[row]
        )
        return points, z_start, from_parent

    def steps(self, lane_problems, states):
        """One :func:`step` on every lane."""
        if self.lanes == 1:  # one lane: the single solve's step, not a vmapped batch of one
            one = jax.tree.map(lambda a: a[0], (lane_problems, states))
            return jax.tree.map(lambda a: a[None], step(*one, self.options))
        return jax.vmap(lambda pr, s: step(pr, s, self.options))(lane_problems, states)

    def harvest(self, done, c: _PoolCarry) -> _PoolCarry:
        """The finished lanes' results written out, and those lanes refilled."""
        out = self.result_of(c.lane_problems, c.states)
        where = jnp.where(done, c.points, self.n)  # out of range: dropped
        results = jax.tree.map(lambda r, o: r.at[where].set(o, mode="drop"), c.results, out)
        finished = c.finished.at[where].set(True, mode="drop")
        free = done | (c.points >= self.n)
        new_points, z_start, from_parent = self.assign(free, c.points, finished, results)
        refill = free & (new_points < self.n)

        def refilled(fresh, old):
            return jnp.where(refill.reshape((-1,) + (1,) * (fresh.ndim - 1)), fresh, old)

        fresh_problems, fresh_states = self.start(new_points, z_start, from_parent)
        states = jax.tree.map(refilled, fresh_states, c.states)
        # Leaf by leaf: a build may return new (equivalent) function objects, the problem's
        # static part, which therefore stays the first build's.
        lane_problems = jax.tree.unflatten(
            jax.tree.structure(c.lane_problems),
            [
                refilled(f, o)
                for f, o in zip(jax.tree.leaves(fresh_problems), jax.tree.leaves(c.lane_problems))
            ],
        )
        points = jnp.where(free, new_points, c.points)
        capped = self.capped_lanes(new_points, from_parent)
        capped = None if capped is None else refilled(capped, c.capped)
        return _PoolCarry(lane_problems, states, points, finished, results, capped)

    def body(self, c: _PoolCarry) -> _PoolCarry:
        states = self.cap(c.capped, self.steps(c.lane_problems, c.states))
        done = terminate(states) & (c.points < self.n)
        c = c._replace(states=states)
        return jax.lax.cond(jnp.any(done), functools.partial(self.harvest, done), lambda c: c, c)

    def run(self) -> Result:
        n, lanes = self.n, self.lanes
        template = jax.eval_shape(
            lambda pz: self.result_of(*self.start(*pz)),
            (
                jnp.zeros(lanes, jnp.int32),
                jnp.zeros((lanes,) + self.z0s.shape[1:], self.z0s.dtype),
                jnp.zeros(lanes, bool),
            ),
        )
        results = jax.tree.map(lambda a: jnp.zeros((n,) + a.shape[1:], a.dtype), template)
        # A problem never started (a parent cycle) keeps RUNNING.
        results = results.replace(status=jnp.full(n, Status.RUNNING, results.status.dtype))
        finished = jnp.zeros(n, bool)
        points, z_start, from_parent = self.assign(
            jnp.ones(lanes, bool), jnp.full(lanes, n), finished, results
        )
        lane_problems, states = self.start(points, z_start, from_parent)
        capped = self.capped_lanes(points, from_parent)
        carry = _PoolCarry(lane_problems, states, points, finished, results, capped)
        carry = jax.lax.while_loop(lambda c: jnp.any(c.points < n), self.body, carry)
        return carry.results


def solve_with_history(
    objective, z0, *, verbose: bool = False, **kwargs
) -> tuple[Result, list[dict[str, float]]]:
    """:func:`solve` for one problem outside jit, recording each iteration: violation,
    objective, stationarity, penalty, damping, outer and inner counts, the size of the active set
    (inequality and bound rows in the merit) and how many rows entered or left it, and status.
    With ``verbose`` each iteration is also printed, one line each."""
    options = kwargs.pop("options", None) or Options()
    args = {k: kwargs.pop(k, None) for k in PROBLEM_ARGS}
    if kwargs:
        raise TypeError(f"unexpected arguments {sorted(kwargs)}")
    pr = problem(objective, z0, **args)
    t0 = time.perf_counter()
    step_fn = jax.jit(lambda s: step(pr, s, options))
    # Committed to one device like every step's output, so that the second call does not compile
    # the step again (jit keys on the arguments' shardings, and uncommitted arrays have none).
    state = jax.device_put(init(pr, z0, options), jax.devices()[0])

    @jax.jit
    def active_set(s):
        g = pr.g(s.z)
        return pr.gmask(s.z) & (g + s.nu / s.mu > 0)

    history = []
    last = active_set(state)
    while not bool(terminate(state)):
        state = step_fn(state)
        act = active_set(state)
        history.append(_history_row(state, act, last))
        last = act
        if verbose:
            print(_history_line(history[-1]))
    return _result(pr, state, time.perf_counter() - t0), history


def _history_row(state: State, act, last) -> dict:
    """One iteration's row of :func:`solve_with_history` (``act``, ``last``: the active sets
    after and before it)."""
    return {
        "iteration": int(state.iterations),
        "outer": int(state.outer),
        "violation": float(state.violation),
        "objective": float(state.objective),
        "stationarity": float(state.stationarity),
        "penalty": float(state.mu),
        "damping": float(state.delta),
        "factorizations": int(state.factorizations),
        "active": int(act.sum()),
        "active_changed": int((act != last).sum()),
        "status": status_name(state.status),
    }


def _history_line(h: dict) -> str:
    return (
        f"{h['iteration']:5d} {h['outer']:3d}  viol {h['violation']:.3e}  "
        f"f {h['objective']:+.6e}  stat {h['stationarity']:.2e}  mu {h['penalty']:.1e}  "
        f"delta {h['damping']:.1e}  active {h['active']} ({h['active_changed']:+d})  {h['status']}"
    )
