"""The loop drivers: ``solve``, ``solve_problem``, ``solve_pool`` and ``solve_with_history``."""

from __future__ import annotations

import time
from collections.abc import Callable

import jax
import jax.numpy as jnp

from qdz.solver.lm import init, step, terminate
from qdz.solver.problem import _Problem
from qdz.solver.types import Options, Result, State, Status, status_name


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


def _problem(objective, residual, eq, ineq, lower, upper, params, z0, jac, typical=None):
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
    return _problem(objective, residual, eq, ineq, lower, upper, params, z0, jac, typical)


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
    return solve_problem(
        _problem(objective, residual, eq, ineq, lower, upper, params, z0, jac, typical),
        z0,
        options or Options(),
    )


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

    def build_lanes(
        points, z_start
    ):  # each lane's problem, built from where it starts (as solve does)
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

    template = jax.eval_shape(
        lambda pz: result_of(*start(*pz)),
        (jnp.zeros(lanes, jnp.int32), jnp.zeros((lanes,) + z0s.shape[1:], z0s.dtype)),
    )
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
            lane_problems = jax.tree.unflatten(
                jax.tree.structure(lane_problems),
                [
                    refilled(f, o)
                    for f, o in zip(jax.tree.leaves(fresh_problems), jax.tree.leaves(lane_problems))
                ],
            )
            points = jnp.where(free, new_points, points)
            return lane_problems, states, points, finished, results

        return jax.lax.cond(
            jnp.any(done), harvest, lambda c: c, (lane_problems, states, points, finished, results)
        )

    carry = (lane_problems, states, points, finished, results)
    carry = jax.lax.while_loop(lambda c: jnp.any(c[2] < n_problems), body, carry)
    return carry[4]


def solve_with_history(
    objective, z0, *, verbose: bool = False, **kwargs
) -> tuple[Result, list[dict[str, float]]]:
    """:func:`solve` for one problem outside jit, recording each iteration: violation,
    objective, stationarity, penalty, damping, outer and inner counts, the size of the active set
    (inequality and bound rows in the merit) and how many rows entered or left it, and status.  With
    ``verbose`` each iteration is also printed, one line each."""
    options = kwargs.pop("options", None) or Options()
    problem = _problem(
        objective,
        kwargs.pop("residual", None),
        kwargs.pop("eq", None),
        kwargs.pop("ineq", None),
        kwargs.pop("lower", None),
        kwargs.pop("upper", None),
        kwargs.pop("params", None),
        z0,
        kwargs.pop("jac", None),
        kwargs.pop("typical", None),
    )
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
        history.append(
            {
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
        )
        last = act
        if verbose:
            h = history[-1]
            print(
                f"{h['iteration']:5d} {h['outer']:3d}  viol {h['violation']:.3e}  f {h['objective']:+.6e}  "
                f"stat {h['stationarity']:.2e}  mu {h['penalty']:.1e}  delta {h['damping']:.1e}  "
                f"active {h['active']} ({h['active_changed']:+d})  {h['status']}"
            )
    return _result(problem, state, time.perf_counter() - t0), history
