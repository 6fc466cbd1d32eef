"""The AL/LM solver on problems with known optima, under jit and vmap, and its failure statuses."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qdz.gait.spec import GAIT_SOLVER_DEFAULTS
from qdz.solver import (
    GEODESIC_PROBE,
    LS_RIDGES,
    JacobianStructure,
    Linearization,
    Options,
    Status,
    WarmStart,
    init,
    kkt_certificate,
    problem,
    solve,
    solve_pool,
    solve_problem,
    solve_with_history,
    status_name,
    step,
)
from qdz.solver.lanes import CHUNK, lane_cond, lane_while

#: The solver stops at max violation <= tol_violation = 1e-8 (the default); near a regular
#: solution the distance to the optimum is of the same order (the KKT matrix is well conditioned
#: for these small problems), so optima are checked to 1e-6, a hundred times that.
Z_TOL = 1e-6
OPTS = Options()
#: The known-optima problems are solved to a stationarity below Z_TOL: a point stationary to tol
#: lies within about tol / (smallest reduced-Hessian eigenvalue) of the optimum, and for HS071 that
#: is ~4 tol (a solve at the default 1e-6 stops 3.5e-6 from x*), so 1e-7 puts it ~4e-7 away.  Much
#: tighter is not resolvable: the merit's decrease, ~tol^2, must exceed its round-off, ~1e-16 |f|.
KNOWN_OPTS = Options(tol_stationarity=1e-7)
#: The same with the gait specs' LM rule (step halving, fast damping decrease): the optima must not
#: depend on how the inner solve gets there.
GAIT_LM = {k: GAIT_SOLVER_DEFAULTS[k] for k in ("backtrack", "delta_shrink", "delta_min")}
LM_RULES = {
    "nielsen": KNOWN_OPTS,
    "backtracking": KNOWN_OPTS.replace(**GAIT_LM),
    "geodesic": KNOWN_OPTS.replace(**GAIT_LM, geodesic=True),
}
#: A lane solved inside a vmapped batch against the same problem alone: the same iterations (checked
#: exactly), but batched kernels may round differently.  The last steps are limited by the
#: tolerances (the iterate is accurate to ~Z_TOL, a few 1e-7 off the optimum in the last lane) and a
#: rounding difference there is amplified by the conditioning of the LM system, so lanes agree to
#: a thousandth of Z_TOL (measured 8e-11 to 2e-10 across solver versions), not to ulps.
BATCH_ATOL = 1e-3 * Z_TOL


def _hs071_f(x, p):
    return x[0] * x[3] * (x[0] + x[1] + x[2]) + x[2]


PROBLEMS = {
    # name: (kwargs for solve, z0, known optimum)
    "equality": (
        dict(
            objective=lambda z, p: (z[0] - 1) ** 2 + (z[1] - 2) ** 2,
            eq=lambda z, p: jnp.array([z[0] + z[1] - 1]),
        ),
        [0.0, 0.0],
        [0.0, 1.0],
    ),
    "active inequality (least squares)": (
        dict(
            objective=None,
            residual=lambda z, p: z - jnp.array([0.0, 0.0]),
            ineq=lambda z, p: jnp.array([1 - z[0] - z[1]]),
        ),
        [3.0, -1.0],
        [0.5, 0.5],
    ),
    "active bound": (
        dict(
            objective=lambda z, p: (z[0] - 2) ** 2 + (z[1] + 1) ** 2,
            upper=jnp.array([1.0, jnp.inf]),
            lower=jnp.array([-jnp.inf, 0.0]),
        ),
        [0.0, 0.5],
        [1.0, 0.0],
    ),
    # Degenerate: two copies of the same active constraint (linearly dependent gradients, LICQ
    # fails), so the multipliers are not unique but the solution is.
    "degenerate": (
        dict(
            objective=lambda z, p: z @ z,
            eq=lambda z, p: jnp.array([z[0] + z[1] - 2, 2 * z[0] + 2 * z[1] - 4]),
        ),
        [3.0, -2.0],
        [1.0, 1.0],
    ),
    "hs071": (
        dict(
            objective=_hs071_f,
            eq=lambda x, p: jnp.array([x @ x - 40]),
            ineq=lambda x, p: jnp.array([25 - x[0] * x[1] * x[2] * x[3]]),
            lower=1.0,
            upper=5.0,
        ),
        [1.0, 5.0, 5.0, 1.0],
        [1.0, 4.74299963, 3.82114998, 1.37940829],
    ),
    "rosenbrock on a disc": (
        dict(
            objective=lambda z, p: (1 - z[0]) ** 2 + 100 * (z[1] - z[0] ** 2) ** 2,
            ineq=lambda z, p: jnp.array([z @ z - 1.0]),
        ),
        [0.0, 0.0],
        [0.7864151541684718, 0.6176983125233887],
    ),
}


def _solve(name, mode, options=KNOWN_OPTS):
    kwargs, z0, _ = PROBLEMS[name]
    kwargs = dict(kwargs)
    objective = kwargs.pop("objective")

    def fn(z):
        return solve(objective, z, options=options, **kwargs)

    if mode == "vmap":  # a batch of three copies; every lane must solve
        res = jax.jit(jax.vmap(fn))(jnp.tile(jnp.asarray(z0), (3, 1)))
        assert np.all(np.asarray(res.status) == res.status[0])
        return jax.tree.map(lambda x: x[1], res)
    return (jax.jit(fn) if mode == "jit" else fn)(jnp.asarray(z0))


@pytest.mark.parametrize("name", list(PROBLEMS))
# The backtracking rule under jit and vmap only: eager mode repeats jit's arithmetic, slowly.
@pytest.mark.parametrize(
    "mode, rule",
    [
        ("eager", "nielsen"),
        ("jit", "nielsen"),
        ("vmap", "nielsen"),
        ("jit", "backtracking"),
        ("vmap", "backtracking"),
        ("jit", "geodesic"),
        ("vmap", "geodesic"),
    ],
)
def test_known_optima(name, mode, rule):
    res = _solve(name, mode, LM_RULES[rule])
    assert res.status_name() == "SUCCESS", f"{name}: {res.status_name()}"
    assert bool(res.converged)
    assert float(res.max_violation) <= OPTS.tol_violation
    np.testing.assert_allclose(res.z, PROBLEMS[name][2], atol=Z_TOL, err_msg=name)


def test_vmapped_batch_equals_lanes_alone():
    def one(z0, target):
        return solve(
            lambda z, p: jnp.sum((z - p) ** 2),
            z0,
            params=target,
            eq=lambda z, p: jnp.array([z[0] ** 2 + z[1] ** 2 - 1.0]),
            lower=jnp.array([-jnp.inf, 0.0]),
        )

    targets = jnp.array([[2.0, 1.0], [0.3, 0.1], [-1.0, -0.5], [0.0, 3.0]])
    z0 = jnp.tile(jnp.array([0.5, 0.5]), (4, 1))
    batch = jax.jit(jax.vmap(one))(z0, targets)
    single = jax.jit(one)
    for i in range(4):
        lane = single(z0[i], targets[i])
        # Batched and unbatched XLA kernels may sum in another order: equal to round-off.
        np.testing.assert_allclose(batch.z[i], lane.z, rtol=0, atol=BATCH_ATOL, err_msg=f"lane {i}")
        assert int(batch.iterations[i]) == int(lane.iterations) and int(batch.status[i]) == int(
            lane.status
        )
    assert np.all(np.asarray(batch.status) == Status.SUCCESS)
    # Known optima: the projection of the target onto the upper unit half-circle.
    np.testing.assert_allclose(batch.z[0], np.array([2.0, 1.0]) / np.sqrt(5.0), atol=Z_TOL)
    np.testing.assert_allclose(
        batch.z[2], [-1.0, 0.0], atol=Z_TOL, err_msg="the bound y >= 0 is active"
    )


#: Problems whose solves retry dampings (more factorizations than iterations), with an LM rule
#: and max_tries: rosenbrock's solve has an iteration of 8 tries, the default cap; hs071's has
#: iterations of 6 and 7, so a cap of 3 ends them unaccepted (the next iteration goes on from the
#: grown damping).
RETRYING = [
    ("active bound", "nielsen", 8),
    ("hs071", "backtracking", 8),
    ("rosenbrock on a disc", "backtracking", 8),
    ("hs071", "backtracking", 3),
]


@pytest.mark.parametrize("name, rule, max_tries", RETRYING)
def test_retries_in_the_next_step_equal_the_retry_loop(name, rule, max_tries):
    """retry='next-step' (one damping per call of step, the rest in the next calls) is the same
    algorithm as the retry loop: the same iterates, iterations and factorizations, bit for bit
    (the linearization at the same z is the same arithmetic), unbatched and in a vmapped batch
    (each against the loop in the same mode: batched kernels may round differently)."""
    for mode in ("jit", "vmap"):
        loop = _solve(name, mode, LM_RULES[rule].replace(retry="in-step", max_tries=max_tries))
        steps = _solve(name, mode, LM_RULES[rule].replace(retry="next-step", max_tries=max_tries))
        # An outer update factorizes nothing, so more factorizations than iterations means that
        # some iteration tried several dampings: the comparison covers the retries.
        assert int(loop.factorizations) > int(loop.iterations), f"{name}: no retries to compare"
        np.testing.assert_array_equal(steps.z, loop.z, err_msg=f"{name} ({mode})")
        for field in ("iterations", "factorizations", "outer_iterations", "status"):
            assert int(getattr(steps, field)) == int(getattr(loop, field)), (
                f"{name} ({mode}): {field}"
            )


def test_retry_is_checked():
    with pytest.raises(ValueError, match="retry must be one of in-step, next-step"):
        solve(lambda z, p: z @ z, jnp.ones(2), options=OPTS.replace(retry="later"))


def _pool_kwargs(target):  # the pool tests' problem: the unit circle, y >= 0, nearest to target
    return dict(
        eq=lambda z, p: jnp.array([z[0] ** 2 + z[1] ** 2 - 1.0]),
        lower=jnp.array([-jnp.inf, 0.0]),
        params=target,
    )


def _pool_f(z, p):
    return jnp.sum((z - p) ** 2) + jnp.log(p[0] + 10.0)


def _pool(z0, targets, **kwargs):

    return jax.jit(
        lambda z0, t: solve_pool(
            lambda z, p: problem(_pool_f, z, **_pool_kwargs(p)), z0, t, Options(), lanes=2, **kwargs
        )
    )(z0, targets)


def _assert_lanes_are_pairs(pool, starts, z0, targets):
    """Each problem i's result is the one a two-lane vmapped batch gives it from starts[i] (its
    partner, problem i + 1, is any: lanes do not interact); problem 5 (NaN) alone fails."""
    pairs = jax.jit(jax.vmap(lambda z, t: solve(_pool_f, z, **_pool_kwargs(t))))
    for i in range(len(targets)):
        j = (i + 1) % len(targets)
        ref = jax.tree.map(
            lambda a: a[0], pairs(jnp.stack([starts[i], z0[j]]), targets[jnp.array([i, j])])
        )
        assert int(pool.status[i]) == int(ref.status), f"problem {i}"
        assert int(pool.iterations[i]) == int(ref.iterations), f"problem {i}"
        if int(ref.status) == Status.SUCCESS:
            np.testing.assert_allclose(
                pool.z[i], ref.z, rtol=0, atol=BATCH_ATOL, err_msg=f"problem {i}"
            )
    assert status_name(pool.status[5]) == "NONFINITE"
    assert int(np.sum(np.asarray(pool.status) == Status.SUCCESS)) == len(targets) - 1


def test_pool_equals_the_vmapped_batch_lane_by_lane():
    """Seven problems on two refilled lanes: each problem's result is the one a two-lane vmapped
    batch gives it (lanes do not interact); a NaN problem ends NONFINITE in its own slot."""
    targets = jnp.array(
        [
            [2.0, 1.0],
            [0.3, 0.1],
            [-1.0, -0.5],
            [0.0, 3.0],
            [50.0, -20.0],
            [jnp.nan, 0.0],
            [0.9, 0.2],
        ]
    )
    z0 = jnp.tile(jnp.array([0.5, 0.5]), (7, 1))
    pool = _pool(z0, targets)
    _assert_lanes_are_pairs(pool, z0, z0, targets)
    np.testing.assert_allclose(pool.z[0], np.array([2.0, 1.0]) / np.sqrt(5.0), atol=Z_TOL)


def test_pool_continuation_starts_each_problem_from_its_first_converged_parent():
    """Parents in the pool: a problem waits for all its parents and starts from the solution of the
    first of them that converged, or from its own z0 when none did; its result is then the one a
    two-lane vmapped batch gives it from that start.  Problem 2 lists 1 (itself 0's child) before
    0, problem 4's parent comes later in the pool (6), problem 3's parent is the NaN problem 5."""
    targets = jnp.array(
        [[2.0, 1.0], [1.8, 1.1], [2.2, 0.8], [0.0, 3.0], [0.5, 0.4], [jnp.nan, 0.0], [0.6, 0.3]]
    )
    parents = jnp.array([[-1, -1], [0, -1], [1, 0], [5, -1], [6, -1], [-1, -1], [-1, -1]])
    z0 = jnp.tile(jnp.array([0.5, 0.5]), (7, 1))
    pool = _pool(z0, targets, parents=parents)
    start = {1: 0, 2: 1, 4: 6}
    _assert_lanes_are_pairs(
        pool, [pool.z[start[i]] if i in start else z0[i] for i in range(7)], z0, targets
    )


def test_pool_warm_starts_each_problem_with_its_own_and_nan_means_cold():
    """Warm starts in a pool (``warm``): each problem's result is :func:`solve_problem`'s alone
    from its own z0 with its own warm start (the multipliers and penalty of a neighbour's
    solution; problem 2's NaN penalty: cold), for one lane (the single solve's step: to the bit)
    and three (vmapped: z to BATCH_ATOL, the same iterations and status); an all-NaN batch of
    warm starts is the pool without any, to the bit; and the warm starts save iterations (the
    reason for them)."""
    neighbours = jnp.array([[2.0, 1.0], [0.3, 0.1], [-1.0, 0.5], [0.0, 3.0], [0.9, 0.2]])
    targets = neighbours + jnp.array([0.05, -0.03])
    solved = jax.jit(
        jax.vmap(lambda z, t: solve_problem(problem(_pool_f, z, **_pool_kwargs(t)), z, Options()))
    )(jnp.tile(jnp.array([0.5, 0.5]), (5, 1)), neighbours)
    assert bool(jnp.all(solved.converged))
    z0 = solved.z  # each problem starts at its neighbour's solution, with its multipliers
    warm = WarmStart.of(solved)
    warm = warm.replace(mu=warm.mu.at[2].set(jnp.nan))

    alone = jax.jit(
        lambda z, t, w: solve_problem(problem(_pool_f, z, **_pool_kwargs(t)), z, Options(), w)
    )

    def pool(lanes, w):
        return jax.jit(
            lambda z, t, w: solve_pool(
                lambda z, p: problem(_pool_f, z, **_pool_kwargs(p)), z, t, Options(), lanes, warm=w
            )
        )(z0, targets, w)

    for lanes in (1, 3):
        res = pool(lanes, warm)
        for i in range(5):
            ref = alone(z0[i], targets[i], jax.tree.map(lambda a: a[i], warm))
            assert int(res.status[i]) == int(ref.status) == Status.SUCCESS, (lanes, i)
            assert int(res.iterations[i]) == int(ref.iterations), (lanes, i)
            atol = 0.0 if lanes == 1 else BATCH_ATOL  # one lane: the single solve's step
            np.testing.assert_allclose(res.z[i], ref.z, rtol=0, atol=atol, err_msg=f"{i}")
    cold = pool(3, warm.replace(mu=jnp.full(5, jnp.nan)))
    plain = jax.jit(
        lambda z, t: solve_pool(
            lambda z, p: problem(_pool_f, z, **_pool_kwargs(p)), z, t, Options(), 3
        )
    )(z0, targets)
    for a, b in zip(jax.tree.leaves(cold), jax.tree.leaves(plain)):
        np.testing.assert_array_equal(a, b)
    warm_its = np.delete(np.asarray(res.iterations), 2)
    assert np.sum(warm_its) < np.sum(np.delete(np.asarray(cold.iterations), 2))


def test_pool_warm_max_iter_caps_warm_lanes_only():
    """``warm_max_iter``: a warm-started lane still running at the cap ends there MAX_ITERATIONS
    (not converged), exactly as its single solve with ``max_iter`` = the cap ends; a warm one done
    before keeps SUCCESS; a cold problem (NaN penalty) and a child started from its converged
    parent's solution (cold) run past the cap to convergence; a cap at ``max_iter`` is the pool
    without a cap, to the bit, and ``warm_max_iter=None`` is the same program as none."""
    cap = 8
    neighbours = jnp.array(
        [[2.0, 1.0], [0.3, 0.1], [-1.0, 0.5], [0.0, 3.0], [0.9, 0.2], [0.0, 3.0]]
    )
    targets = (neighbours + jnp.array([0.05, -0.03])).at[5].set(jnp.array([-2.0, 0.5]))
    solved = jax.jit(
        jax.vmap(lambda z, t: solve_problem(problem(_pool_f, z, **_pool_kwargs(t)), z, Options()))
    )(jnp.tile(jnp.array([0.5, 0.5]), (6, 1)), neighbours)
    z0 = solved.z.at[2].set(jnp.array([0.5, 0.5]))  # problem 2: from afar, cold
    warm = WarmStart.of(solved)
    warm = warm.replace(mu=warm.mu.at[2].set(jnp.nan))
    parents = jnp.array([[-1], [-1], [-1], [-1], [-1], [0]])  # 5 starts from 0's solution

    def pool(run=True, **kw):  # (the results, the program's text)
        fn = jax.jit(
            lambda z, t, w: solve_pool(
                lambda z, p: problem(_pool_f, z, **_pool_kwargs(p)),
                z,
                t,
                Options(),
                2,
                parents,
                w,
                **kw,
            )
        )
        return fn(z0, targets, warm) if run else None, fn.lower(z0, targets, warm).as_text()

    free, free_text = pool()
    capped, _ = pool(warm_max_iter=cap)
    alone = jax.jit(
        lambda z, t, w: solve_problem(
            problem(_pool_f, z, **_pool_kwargs(t)), z, Options(max_iter=cap), w
        )
    )
    its = np.asarray(free.iterations)
    assert its[0] < cap and np.all(its[[1, 3, 2, 5]] > cap)  # the cases the test is about
    for i in (0, 1, 3, 4):  # warm: the single solve with max_iter = cap
        ref = alone(z0[i], targets[i], jax.tree.map(lambda a: a[i], warm))
        assert int(capped.status[i]) == int(ref.status), i
        assert int(capped.iterations[i]) == int(ref.iterations) == min(int(its[i]), cap), i
        assert bool(capped.converged[i]) == (int(ref.status) == Status.SUCCESS), i
        np.testing.assert_allclose(capped.z[i], ref.z, rtol=0, atol=BATCH_ATOL, err_msg=f"{i}")
    assert status_name(capped.status[0]) == "SUCCESS"
    for i in (1, 3):
        assert status_name(capped.status[i]) == "MAX_ITERATIONS" and not bool(capped.converged[i])
    for i in (2, 5):  # cold: not capped, the uncapped pool's result
        assert status_name(capped.status[i]) == "SUCCESS", i
        assert int(capped.iterations[i]) == int(its[i]), i
        np.testing.assert_allclose(capped.z[i], free.z[i], rtol=0, atol=BATCH_ATOL)
    at_max, _ = pool(warm_max_iter=Options().max_iter)
    for a, b in zip(jax.tree.leaves(at_max), jax.tree.leaves(free)):
        np.testing.assert_array_equal(a, b)
    assert pool(run=False, warm_max_iter=None)[1] == free_text
    with pytest.raises(ValueError, match="warm_max_iter must be a positive int"):
        pool(run=False, warm_max_iter=0)


def test_pool_never_starts_a_problem_that_is_its_own_parent():
    """A problem in a parent cycle (here its own parent: how a sweep leaves out a batch's
    padding) is never started: its result keeps status RUNNING, and the others are solved."""
    targets = jnp.array([[2.0, 1.0], [0.3, 0.1], [0.9, 0.2]])
    z0 = jnp.tile(jnp.array([0.5, 0.5]), (3, 1))
    pool = _pool(z0, targets, parents=jnp.array([[-1], [1], [-1]]))
    assert status_name(pool.status[1]) == "RUNNING" and int(pool.iterations[1]) == 0
    assert bool(pool.converged[0]) and bool(pool.converged[2])


def test_rejected_step_is_halved_and_keeps_the_damping():
    """r(z) = atan(z) from z = 2: the damped Gauss-Newton step (to -3.4) raises |r|, half of it
    (to -0.70) lowers it (rho 0.94).  With backtrack = 1 one iteration takes the half step on one
    factorization and keeps delta; with backtrack = 0 the full step is rejected, so delta grows and
    it refactorizes."""

    prob = problem(None, jnp.array([2.0]), residual=lambda z, p: jnp.arctan(z))
    for k in (0, 1):
        opts = Options(backtrack=k, feasibility_first=False)
        s0 = init(prob, jnp.array([2.0]), opts)
        s1 = jax.jit(lambda s: step(prob, s, opts))(s0)
        H = 1.0 / 25.0  # J^T J at z = 2, J = 1 / (1 + z^2)
        # The damped step at delta0; the damping's scale is max(H_ii, 1 / typical^2) = 1.
        full = -(np.arctan(2.0) / 5.0) / (H + opts.delta0 * max(H, 1.0))
        if k:
            np.testing.assert_allclose(float(s1.z[0]), 2.0 + 0.5 * full, rtol=1e-12)
            assert int(s1.factorizations) == 1 and float(s1.delta) == opts.delta0
        else:
            assert int(s1.factorizations) > 1 and float(s1.delta) > opts.delta0
            assert abs(np.arctan(float(s1.z[0]))) < np.arctan(2.0)


def _rosenbrock_residual(z, p):
    return jnp.array([1 - z[0], 10 * (z[1] - z[0] ** 2)])


@pytest.mark.parametrize("z0, accelerated", [([2.0, 2.0], True), ([0.5, 0.0], False)])
def test_geodesic_step_is_velocity_plus_half_the_acceleration(z0, accelerated):
    """Rosenbrock's residual r = (1 - x, 10 (y - x^2)), one LM step with geodesic acceleration,
    against the formulas by hand: v = -A^-1 J^T r, a = -A^-1 J^T r''(v, v) with r''(v, v) =
    (0, -20 v_x^2), A = J^T J + delta0 D.  From (2, 2) 2 ||a||_D / ||v||_D is 0.31 and the step
    is v + a / 2; from (0.5, 0) it is 0.76, above geodesic_alpha 0.75, and the step is v alone."""

    z0 = jnp.asarray(z0)
    prob = problem(None, z0, residual=_rosenbrock_residual)
    opts = Options(feasibility_first=False, geodesic=True)
    s1 = jax.jit(lambda s: step(prob, s, opts))(init(prob, z0, opts))
    z = np.asarray(z0)
    J = np.array([[-1.0, 0.0], [-20 * z[0], 10.0]])
    H = J.T @ J
    D = np.maximum(np.diag(H), 1.0)  # the damping's scale, typical size 1
    A = H + opts.delta0 * np.diag(D)
    v = -np.linalg.solve(A, J.T @ np.asarray(_rosenbrock_residual(z0, None)))
    a = -np.linalg.solve(A, J.T @ np.array([0.0, -20 * v[0] ** 2]))
    ratio = 2 * np.sqrt(np.sum(D * a * a) / np.sum(D * v * v))
    assert (ratio <= opts.geodesic_alpha) == accelerated
    expected = z + v + 0.5 * a if accelerated else z + v
    assert int(s1.factorizations) == 1 and int(s1.iterations) == 1  # accepted at the first try
    # Two 2 x 2 solves in float64 against LAPACK's: rounding of order eps * cond(A) (~1e3 here).
    np.testing.assert_allclose(np.asarray(s1.z), expected, rtol=1e-12)


def test_second_directional_derivative_against_finite_differences():
    """_Problem.second_directional (forward over forward mode) against a central second
    difference of r, c and g along v, h = 1e-4: truncation ~h^2 |f^(4)| and rounding
    ~eps |f| / h^2, both below 1e-7 for these smooth functions of size ~1; checked to 1e-6."""

    z0 = jnp.array([0.3, -0.7, 1.1])
    v = jnp.array([0.5, 1.0, -2.0])
    prob = problem(
        None,
        z0,
        residual=lambda z, p: jnp.array([jnp.sin(z[0] * z[1]), z[2] ** 3]),
        eq=lambda z, p: jnp.array([jnp.exp(z[0]) * z[2] - 1.0]),
        ineq=lambda z, p: jnp.array([z @ z - 4.0, z[0] * z[1] * z[2]]),
    )
    r2, c2, g2 = prob.second_directional(z0, v)

    def pieces(t):
        z = z0 + t * v
        return np.concatenate(
            [np.asarray(prob.residual(z, None)), np.asarray(prob.c(z)), np.asarray(prob._ineq(z))]
        )

    h = 1e-4
    fd = (pieces(h) - 2 * pieces(0.0) + pieces(-h)) / h**2
    np.testing.assert_allclose(np.concatenate([r2, c2, g2]), fd, rtol=0, atol=1e-6)


def _smooth_problem(residual, eq, ineq, z0):

    return problem(None, z0, residual=residual, eq=eq, ineq=ineq)


def test_second_difference_is_exact_on_cubics():
    """The central second difference of the geodesic step (``geodesic_derivative='difference'``)
    has no truncation error on polynomials of degree 3 (its error term is the fourth derivative):
    against forward over forward mode it differs by rounding alone, ~4 eps |P| / k^2 with the
    probe k = 0.1 (|P| ~ 10 here: ~2e-12); checked to 1e-10."""
    z0 = jnp.array([0.3, -0.7, 1.1])
    v = jnp.array([0.5, 1.0, -2.0])
    prob = _smooth_problem(
        lambda z, p: jnp.array([z[0] ** 2 * z[1], z[2] ** 3 - z[0]]),
        lambda z, p: jnp.array([z[0] * z[1] * z[2] - 1.0]),
        lambda z, p: jnp.array([z @ z - 4.0, z[1] ** 3]),
        z0,
    )
    exact = prob.second_directional(z0, v)
    diff = prob.second_difference(z0, v, prob._pieces(z0))
    np.testing.assert_allclose(np.concatenate(diff), np.concatenate(exact), rtol=0, atol=1e-10)


def test_second_difference_truncation_is_the_fourth_derivative():
    """On smooth non-polynomial pieces the second difference's error is k^2 / 12 times the fourth
    directional derivative (plus O(k^4)) for the probe k v, k = GEODESIC_PROBE (the step's largest
    move, 2, exceeds GEODESIC_PROBE_MIN / GEODESIC_PROBE): the error against forward over forward
    mode must match that leading term to within 10 % of it, the size of the next term
    (k^2 / 30 times the sixth derivative over the fourth, ~1e-3 here)."""

    z0 = jnp.array([0.3, -0.7, 1.1])
    v = jnp.array([0.5, 1.0, -2.0])
    prob = _smooth_problem(
        lambda z, p: jnp.array([jnp.sin(z[0] * z[1]), jnp.exp(0.3 * z[2])]),
        lambda z, p: jnp.array([jnp.exp(z[0]) * z[2] - 1.0]),
        lambda z, p: jnp.array([jnp.cos(z[1] + z[2])]),
        z0,
    )

    def pieces(z):
        return jnp.concatenate(prob._pieces(z))

    def derivative(order):
        fn = pieces
        for _ in range(order):
            fn = (lambda f: lambda z: jax.jvp(f, (z,), (v,))[1])(fn)
        return fn(z0)

    exact, fourth = derivative(2), derivative(4)
    diff = jnp.concatenate(prob.second_difference(z0, v, prob._pieces(z0)))
    k = GEODESIC_PROBE
    np.testing.assert_allclose(
        np.asarray(diff - exact), np.asarray(k**2 / 12 * fourth), rtol=0.1, atol=1e-12
    )


def test_geodesic_derivative_is_checked():
    """A misspelt ``geodesic_derivative`` fails when the step is traced, naming the choices."""

    z0 = jnp.array([2.0, 2.0])
    prob = problem(None, z0, residual=_rosenbrock_residual)
    opts = Options(feasibility_first=False, geodesic=True, geodesic_derivative="fd")
    with pytest.raises(ValueError, match="'difference' or 'forward-mode'"):
        step(prob, init(prob, z0, opts), opts)


def test_infeasible_problem_ends_infeasible():
    res = jax.jit(
        lambda z: solve(lambda z, p: z @ z, z, eq=lambda z, p: jnp.array([z[0], z[0] - 1.0]))
    )(jnp.zeros(1))
    assert res.status_name() == "INFEASIBLE" and not bool(res.converged)
    np.testing.assert_allclose(
        res.max_violation, 0.5, atol=1e-6, err_msg="least violation of x = 0, x = 1"
    )


def test_infeasible_bounds_against_inequality():
    res = solve(
        lambda z, p: z[0], jnp.zeros(1), ineq=lambda z, p: jnp.array([2.0 - z[0]]), upper=1.0
    )
    assert res.status_name() == "INFEASIBLE"


def test_nan_lane_is_nonfinite_and_other_lanes_unchanged():
    def one(z0, p):
        return solve(
            lambda z, p: jnp.sum((z - p) ** 2) + jnp.log(p[0] + 10.0),
            z0,
            params=p,
            eq=lambda z, p: jnp.array([z[0] + z[1] - 1.0]),
        )

    good = jnp.array([[0.0, 0.0], [2.0, -1.0], [0.5, 3.0]])
    bad = good.at[1, 0].set(jnp.nan)
    fn = jax.jit(jax.vmap(one))
    ref, res = fn(jnp.zeros((3, 2)), good), fn(jnp.zeros((3, 2)), bad)
    assert int(res.status[1]) == Status.NONFINITE
    for i in (0, 2):
        np.testing.assert_array_equal(res.z[i], ref.z[i])
        assert (
            int(res.iterations[i]) == int(ref.iterations[i])
            and int(res.status[i]) == Status.SUCCESS
        )


def test_nonfinite_jacobian_is_detected():
    # f is finite at z0 = 0 but its gradient is not (sqrt at 0).
    res = solve(lambda z, p: jnp.sqrt(jnp.abs(z[0])) + z[1] ** 2, jnp.zeros(2))
    assert res.status_name() == "NONFINITE"


def test_iteration_cap():
    res = solve(
        lambda z, p: (1 - z[0]) ** 2 + 100 * (z[1] - z[0] ** 2) ** 2,
        jnp.array([-1.2, 1.0]),
        eq=lambda z, p: jnp.array([z[0] - z[1] ** 3 + 0.1]),
        options=Options(max_iter=3),
    )
    assert res.status_name() == "MAX_ITERATIONS" and int(res.iterations) == 3


def test_result_carries_the_constraint_values_at_its_point():
    """Result.eq_values / ineq_values are c and g (without the bounds) at Result.z, where its
    objective and max_violation were evaluated: the same program's arithmetic, so equal to a few
    ulps; also after an iteration cap (z mid-way) and for a lane that ran one step."""

    def eq(z, p):
        return jnp.array([z[0] - z[1] ** 3 + 0.1, z[0] + z[1] - 0.5])

    def ineq(z, p):
        return jnp.array([z[0] ** 2 - 0.8])

    def f(z, p):
        return (1 - z[0]) ** 2 + 100 * (z[1] - z[0] ** 2) ** 2

    for opts in (OPTS, Options(max_iter=3), Options(max_iter=1)):
        res = solve(
            f, jnp.array([-1.2, 1.0]), eq=eq, ineq=ineq, lower=-2.0, upper=2.0, options=opts
        )
        np.testing.assert_allclose(res.eq_values, eq(res.z, None), rtol=0, atol=1e-14)
        np.testing.assert_allclose(res.ineq_values, ineq(res.z, None), rtol=0, atol=1e-14)
        worst = max(float(jnp.max(jnp.abs(res.eq_values))), float(jnp.max(res.ineq_values)), 0.0)
        assert float(res.max_violation) == pytest.approx(worst, rel=1e-12, abs=1e-15)
        np.testing.assert_allclose(float(res.objective), float(f(res.z, None)), rtol=1e-13)


def test_history_outside_jit(capsys):
    kwargs, z0, opt = PROBLEMS["hs071"]
    kwargs = dict(kwargs)
    res, history = solve_with_history(
        kwargs.pop("objective"), jnp.asarray(z0), verbose=True, **kwargs
    )
    assert res.status_name() == "SUCCESS" and len(history) >= int(res.iterations)
    assert {"violation", "objective", "penalty", "damping"} <= set(history[0])
    assert history[-1]["violation"] <= OPTS.tol_violation and history[-1]["status"] == "SUCCESS"
    penalties = [h["penalty"] for h in history]
    assert all(b >= a for a, b in zip(penalties, penalties[1:])), "the penalty never decreases"
    assert len(capsys.readouterr().out.strip().splitlines()) == len(history), (
        "verbose: one line per iteration"
    )


def test_tolerances_are_traced_and_caps_static():
    """A sweep over tolerances compiles once; the caps are part of the compiled program."""
    fn = jax.jit(
        lambda z, o: solve(
            lambda z, p: (z[0] - 3.0) ** 2, z, eq=lambda z, p: z[1:] - 1.0, options=o
        )
    )
    fn(jnp.zeros(2), Options(tol_violation=1e-6))
    n = fn._cache_size()
    res = fn(jnp.zeros(2), Options(tol_violation=1e-10, mu0=100.0))
    assert fn._cache_size() == n, "changing tolerances must not recompile"
    assert status_name(res.status) == "SUCCESS"
    fn(jnp.zeros(2), Options(max_iter=7))
    assert fn._cache_size() == n + 1, "a new iteration cap is a new program"


def test_kkt_certificate_on_dependent_rows_pairs_and_bounds():
    """The active-set certificate: a gradient in the span of the equality rows (even dependent
    ones) is cancelled to round-off; an orthogonal component remains; an equality written as two
    opposite inequalities accepts either sign; a lone inequality with the wrong sign, or a bound
    pushed the wrong way, is charged."""

    rng = np.random.default_rng(0)
    n = 7
    Jc = rng.normal(size=(3, n))
    Jc = jnp.asarray(
        np.vstack([Jc, Jc[:1] + Jc[1:2]])
    )  # a dependent fourth row, as in the gait NLP
    a = jnp.asarray(rng.normal(size=n))
    Jg = jnp.stack([a, -a, jnp.asarray(rng.normal(size=n))])  # a pair (an equality) and a lone row
    z, inf = jnp.zeros(n), jnp.full(n, jnp.inf)
    active_pair, inactive = jnp.array([0.0, 0.0, -1.0]), jnp.array([-1.0, -1.0, -1.0])
    tol, scale = 1e-8, 1e-9  # round-off level of these O(1) sums

    w = Jc.T @ jnp.asarray(rng.normal(size=4))
    assert float(kkt_certificate(w, Jc, Jg, inactive, z, -inf, inf, tol)) <= scale
    q, _ = np.linalg.qr(np.asarray(jnp.concatenate([Jc[:3], a[None]]).T), mode="complete")
    perp = jnp.asarray(q[:, 4:] @ rng.normal(size=n - 4))  # orthogonal to the rows and to a
    # A component orthogonal to every row cannot be cancelled: no multipliers get the residual's
    # 2-norm below |perp|_2, so its inf-norm not below |perp|_2 / sqrt(n).  From above: the largest
    # ridge's multipliers leave perp itself, up to a relative round-off of machine epsilon / ridge
    # (2e-4: the primal-space solve (A^T A + eps I)^-1 amplifies that component by 1 / eps), and
    # the certificate is the best over the ridges.
    cert = float(kkt_certificate(w + perp, Jc, Jg, inactive, z, -inf, inf, tol))
    assert cert >= float(jnp.linalg.norm(perp)) / np.sqrt(n)
    assert cert <= float(jnp.max(jnp.abs(perp))) * (1.0 + np.finfo(float).eps / LS_RIDGES[0])
    for sign in (1.0, -1.0):  # the pair cancels a along either direction
        assert float(kkt_certificate(w + sign * a, Jc, Jg, active_pair, z, -inf, inf, tol)) <= scale
    # The lone row alone active: it may push only one way (grad f = -m g3 with m >= 0).
    lone = jnp.array([-1.0, -1.0, 0.0])
    assert float(kkt_certificate(-Jg[2], Jc, Jg, lone, z, -inf, inf, tol)) <= scale
    assert float(kkt_certificate(Jg[2], Jc, Jg, lone, z, -inf, inf, tol)) > 0.1
    # A lower bound at z_0 = 0 holds grad f_0 > 0 (its row is -e_0) but not grad f_0 < 0.
    e0 = jnp.zeros(n).at[0].set(1.0)
    lower = jnp.full(n, -jnp.inf).at[0].set(0.0)
    empty = jnp.zeros((0, n))
    assert float(kkt_certificate(e0, empty, Jg, inactive, z, lower, inf, tol)) <= scale
    assert float(kkt_certificate(-e0, empty, Jg, inactive, z, lower, inf, tol)) == pytest.approx(
        1.0
    )
    # lower == upper fixes the variable: either sign.
    assert (
        float(kkt_certificate(-e0, empty, Jg, inactive, z, lower, lower.at[1:].set(jnp.inf), tol))
        <= scale
    )


def test_kkt_certificate_resolves_nearly_dependent_rows(monkeypatch):
    """Rows with singular values 1, 1e-6 and 1e-7 (the gait NLP's impact rows are nearly
    dependent like this: docs/decisions.md#solver-certificate-refinement) and a gradient along
    the smallest singular direction: multipliers exist (of size 1e7) and cancel it.  The smallest
    ridge (1e-16 of the largest row norm) leaves a fraction eps / (sigma^2 + eps) = 1e-2 of that
    component, and each refinement step (LS_REFINE) multiplies it by 1e-2 again: ~1e-2, 1e-4,
    1e-6 after 0, 1, 2 steps (measured 6e-3, 6e-5, 5e-7; the rounding floor is ~5e-9).  The
    bound 1e-5 holds with two steps and fails with fewer (checked with one)."""
    from qdz.solver import certificate

    rng = np.random.default_rng(1)
    n = 6
    u, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    v, _ = np.linalg.qr(rng.normal(size=(n, 3)))
    Jc = jnp.asarray(u @ np.diag([1.0, 1e-6, 1e-7]) @ v.T)
    Jg = jnp.zeros((0, n))
    z, inf = jnp.zeros(n), jnp.full(n, jnp.inf)
    w = jnp.asarray(v[:, 2])  # grad f along the smallest singular direction: multipliers ~1e7
    cert = float(kkt_certificate(w, Jc, Jg, jnp.zeros(0), z, -inf, inf, 1e-8))
    assert cert <= 1e-5
    monkeypatch.setattr(certificate, "LS_REFINE", 1)
    fewer = float(kkt_certificate(w, Jc, Jg, jnp.zeros(0), z, -inf, inf, 1e-8))
    assert fewer > 1e-5, fewer


def test_stuck_near_feasibility_is_stalled_not_infeasible():
    """x = 0 and x = 1e-6 cannot both hold, but the least violation, 5e-7, is below tol_infeasible:
    a verdict of infeasibility there would mislead (it is what ill-conditioning near a feasible
    point looks like too), so the lane ends STALLED; with tol_infeasible below it, INFEASIBLE."""
    fn = jax.jit(
        lambda z, o: solve(
            lambda z, p: z @ z, z, eq=lambda z, p: jnp.array([z[0], z[0] - 1e-6]), options=o
        )
    )
    assert status_name(fn(jnp.zeros(1), Options()).status) == "STALLED"
    assert status_name(fn(jnp.zeros(1), Options(tol_infeasible=1e-8)).status) == "INFEASIBLE"


def test_a_stationary_point_of_the_violation_is_infeasible():
    """c = x1^2 + x2^2 + 1 >= 1 has its least violation at x = 0, where J_c = 0: the inner solve
    finds no step there, and since ||J_c^T c|| ~ 0 against ||c|| = 1 (local infeasibility) the
    lane ends INFEASIBLE, within the iteration cap, not STALLED (the status of a stall at a point
    the violation could still leave)."""
    res = jax.jit(
        lambda z: solve(
            lambda z, p: z[0] + z[1], z, eq=lambda z, p: jnp.array([z @ z + 1.0]), options=Options()
        )
    )(jnp.ones(2))
    assert status_name(res.status) == "INFEASIBLE", status_name(res.status)
    assert float(res.max_violation) >= 1.0 - 1e-6  # the least violation is 1
    assert int(res.iterations) < Options().max_iter


def test_lane_cond_and_lane_while_equal_cond_and_while_lane_by_lane():
    """qdz.solver.lanes under vmap: each lane's result is lax.cond's or lax.while_loop's to the
    last bit (the same arithmetic on the same lane), for batches smaller than, equal to and not
    divisible by a chunk, with no, some and all lanes taking the expensive branch, and with
    closures over batched values (hoisted into operands); the expensive branch is traced at the
    chunk's lane count."""

    rng = np.random.default_rng(0)
    y = rng.standard_normal(3)

    def true_fn(ops):
        x, a = ops
        return jnp.sin(x) * y * a, jnp.sum(x)

    def false_fn(ops):
        x, a = ops
        return jnp.zeros_like(x) - a, jnp.asarray(-1.0, x.dtype)

    def lanes(p, x, a):  # a: closed over by the loop, an operand of the cond
        def body(c):
            return c[0] * 1.5 + a, c[1] + 1

        loop = lane_while(lambda c: (jnp.sum(c[0]) < 20.0) & (c[1] < 40), body, (x, 0))
        return lane_cond(p, true_fn, false_fn, (x, a)), loop

    def reference(p, x, a):
        loop = jax.lax.while_loop(
            lambda c: (jnp.sum(c[0]) < 20.0) & (c[1] < 40),
            lambda c: (c[0] * 1.5 + a, c[1] + 1),
            (x, 0),
        )
        return jax.lax.cond(p, true_fn, false_fn, (x, a)), loop

    for B in (1, 5, 16, 17):
        fn = jax.jit(jax.vmap(lanes))
        for pred in (np.zeros(B, bool), np.ones(B, bool), rng.random(B) < 0.3):
            x, a = rng.random((B, 3)), rng.random(B)
            out = fn(pred, x, a)
            for i in range(B):
                ref = reference(pred[i], x[i], a[i])
                jax.tree.map(lambda o, r: np.testing.assert_array_equal(o[i], r), out, ref)
    B = 16
    k = int(np.ceil(CHUNK * B))
    jaxpr = str(jax.make_jaxpr(jax.vmap(lanes))(np.zeros(B, bool), np.zeros((B, 3)), np.zeros(B)))
    assert f"f64[{k},3] = sin" in jaxpr


@pytest.mark.parametrize("where", ["eq", "ineq", "residual"])
def test_nonfinite_jacobian_is_detected_with_a_structure(where):
    """With a JacobianStructure the solver checks diag(H) instead of scanning the Jacobians: one
    non-finite entry of any of them (value finite, derivative not: sqrt at 0) still ends
    NONFINITE."""

    kink = {
        w: (lambda z: jnp.sqrt(jnp.abs(z[1]))) if w == where else (lambda z: z[1])
        for w in ("eq", "ineq", "residual")
    }
    n = 3
    st = JacobianStructure.create(
        [(np.arange(1), np.array([0, 1]))],
        [(np.arange(1), np.array([1, 2]))],
        n,
        [(np.arange(2), np.array([1, 2]))],
    )
    res = solve(
        None,
        jnp.zeros(n),
        residual=lambda z, p: jnp.array([kink["residual"](z) - 1.0, z[2]]),
        eq=lambda z, p: jnp.array([z[0] + kink["eq"](z) - 1.0]),
        ineq=lambda z, p: jnp.array([kink["ineq"](z) + z[2] - 5.0]),
        jac={"structure": st},
    )
    assert res.status_name() == "NONFINITE"
    # The same problem without the kink solves.
    ok = solve(
        None,
        jnp.zeros(n),
        residual=lambda z, p: jnp.array([z[1] - 1.0, z[2]]),
        eq=lambda z, p: jnp.array([z[0] + z[1] - 1.0]),
        ineq=lambda z, p: jnp.array([z[1] + z[2] - 5.0]),
        jac={"structure": st},
    )
    assert ok.status_name() == "SUCCESS"


def test_linearization_is_a_dataclass_with_the_documented_shapes():
    """:meth:`linearize` returns a :class:`Linearization` (n = 4 variables, m_e = 1, m_i = 1 and 8
    bound rows for HS071); the dict it was reads on, with a DeprecationWarning."""

    kwargs, z0, _ = PROBLEMS["hs071"]
    kwargs = dict(kwargs)
    z0 = jnp.asarray(z0)
    prob = problem(kwargs.pop("objective"), z0, **kwargs)
    s = init(prob, z0, OPTS)
    lin = prob.linearize(z0, s.lam, s.nu, s.mu, prob.gmask(z0))
    assert isinstance(lin, Linearization)
    shapes = {"grad": (4,), "H": (4, 4), "c": (1,), "g": (9,), "Jc": (1, 4), "Jgi": (1, 4)}
    for name, shape in shapes.items():
        assert getattr(lin, name).shape == shape, name
    assert lin.r is None and lin.Jr is None  # a scalar objective
    with pytest.warns(DeprecationWarning, match="lin.H"):
        np.testing.assert_array_equal(lin["H"], lin.H)


def _shifted_circle(p):
    """min ||z - (3, 1)||^2 s.t. z0 + z1 = p, ||z||^2 <= 5 (active for p near 2.9), z1 <= 5."""
    return dict(
        objective=lambda z, p: jnp.sum((z - jnp.array([3.0, 1.0])) ** 2),
        eq=lambda z, p: jnp.array([z[0] + z[1] - p]),
        ineq=lambda z, p: jnp.array([z @ z - 5.0]),
        upper=jnp.array([jnp.inf, 5.0]),
        params=p,
    )


def _warm_solve(z0, p, warm, options=KNOWN_OPTS):
    from qdz.solver.driver import solve_problem

    kwargs = _shifted_circle(p)
    objective = kwargs.pop("objective")
    return solve_problem(problem(objective, z0, **kwargs), z0, options, warm)


def test_warm_start_at_a_solution_ends_at_once_and_near_one_in_few_iterations():
    """A start from a solution with its own multipliers and penalty
    (:class:`qdz.solver.WarmStart`) ends at the first linearization, with no LM step and the same
    z; from a neighbour's (p + 0.05) it converges to the new optimum, as a start from the same z
    with zero multipliers does, in fewer iterations than the cold solve took.  The optimum is
    closed-form: z on the circle and on the line."""
    solve_warm = jax.jit(_warm_solve)
    cold = jax.jit(lambda z0, p: _warm_solve(z0, p, None))(jnp.array([0.0, 0.0]), 2.9)
    assert cold.converged
    again = solve_warm(cold.z, 2.9, WarmStart.of(cold))
    assert again.converged and int(again.iterations) == 0
    np.testing.assert_array_equal(again.z, cold.z)
    p = 2.95
    warm = solve_warm(cold.z, p, WarmStart.of(cold))
    from_z = jax.jit(lambda z0, p: _warm_solve(z0, p, None))(cold.z, p)
    # z0 + z1 = p on z0^2 + z1^2 = 5, the root nearer (3, 1).
    d = np.sqrt(10.0 - p**2)
    z_star = np.array([(p + d) / 2, (p - d) / 2])
    for res in (warm, from_z):
        assert res.converged
        np.testing.assert_allclose(res.z, z_star, atol=Z_TOL)
    assert int(warm.iterations) < int(cold.iterations)


def test_warm_start_multipliers_are_admissible():
    """A warm start's inequality multipliers are clipped at 0 and zero on infinite bounds (the
    merit masks those rows), and its penalty is kept within [mu0, mu_max]."""
    kwargs = _shifted_circle(2.9)
    objective = kwargs.pop("objective")
    pr = problem(objective, jnp.zeros(2), **kwargs)
    nu = jnp.array([-1.0, 2.0, 3.0, 4.0, 5.0])  # g: the circle, lower bounds (2), upper bounds (2)
    s = init(pr, jnp.zeros(2), OPTS, WarmStart(jnp.ones(1), nu, jnp.asarray(1e20), 1e-3))
    np.testing.assert_array_equal(s.nu, [0.0, 0.0, 0.0, 0.0, 5.0])
    assert float(s.mu) == OPTS.mu_max and int(s.phase) == 1
    assert float(s.omega) == 1e-3


def test_a_warm_starts_inner_solves_end_at_its_own_cap_a_cold_ones_at_max_inner():
    """An inner solve ends after ``max_inner`` LM iterations, a warm start's after its own
    ``max_inner`` where that is smaller (a start very near its solution: the outer update ends a
    crawl), after ``Options.max_inner`` where it is larger or not set (NO_INNER_CAP, the
    default and WarmStart.of's), and a NaN-penalty lane's after ``Options.max_inner`` (it is
    cold).  Checked on the rule itself (:func:`qdz.solver.lm.ends_inner_solve`) at a
    linearization far from stationary, one iteration before and at each cap."""
    from types import SimpleNamespace

    from qdz.solver.lm import ends_inner_solve

    kwargs = _shifted_circle(2.9)
    objective = kwargs.pop("objective")
    z0 = jnp.array([0.0, 0.0])
    pr = problem(objective, z0, **kwargs)
    lin = SimpleNamespace(stationarity=jnp.asarray(1.0))  # above every omega: not converged

    def warm(cap=None):
        w = WarmStart(jnp.ones(1), jnp.zeros(5), jnp.asarray(1e3), jnp.asarray(1e-3))
        return w if cap is None else w.replace(max_inner=jnp.asarray(cap, jnp.int32))

    def ends_after(options, start):
        s = init(pr, z0, options, start).replace(phase=jnp.asarray(1, jnp.int32))
        ends = [
            bool(ends_inner_solve(s.replace(inner=jnp.asarray(k)), lin, False, options))
            for k in range(options.max_inner + 1)
        ]
        return ends.index(True)

    opts = Options(max_inner=60)
    assert ends_after(opts, None) == 60
    assert ends_after(opts, warm(25)) == 25
    assert ends_after(opts, warm(80)) == 60
    assert ends_after(opts, warm()) == 60
    assert ends_after(opts, WarmStart.cold(1, 5)) == 60
    assert ends_after(opts, WarmStart.cold(1, 5).replace(max_inner=jnp.asarray(25))) == 60


def test_a_nan_penalty_lane_starts_cold_bit_for_bit():
    """A :class:`qdz.solver.WarmStart` whose penalty is NaN (:meth:`WarmStart.cold`) starts cold:
    its initial state is the cold one field for field and, vmapped beside a warm lane, its
    solve is the cold solve's to the bit (the lanes of one program mix warm and cold starts)."""
    kwargs = _shifted_circle(2.9)
    objective = kwargs.pop("objective")
    z0 = jnp.array([0.0, 0.0])
    pr = problem(objective, z0, **kwargs)
    cold_start = WarmStart.cold(1, 5)
    s_cold, s_nan = init(pr, z0, OPTS), init(pr, z0, OPTS, cold_start)
    for name in ("lam", "nu", "mu", "omega", "phase", "inner_cap"):
        np.testing.assert_array_equal(getattr(s_nan, name), getattr(s_cold, name), err_msg=name)
    cold = jax.jit(lambda z0, p: _warm_solve(z0, p, None))(z0, 2.9)
    warm = WarmStart.of(cold)
    both = jax.tree.map(lambda a, b: jnp.stack([a, b]), warm, cold_start)
    lanes = jax.jit(jax.vmap(_warm_solve))(jnp.stack([cold.z, z0]), jnp.array([2.95, 2.9]), both)
    assert int(lanes.iterations[0]) < int(cold.iterations)  # the warm lane is warm
    np.testing.assert_array_equal(lanes.z[1], cold.z)
    assert int(lanes.iterations[1]) == int(cold.iterations)


#: The cold restart runs the cold solve's arithmetic in another loop (the warm loop's selects
#: around it), so XLA may fuse its kernels otherwise: z within 1e-12 (float64 round-off on this
#: unit-scale problem is ~1e-16, a wrong restart point or multiplier state differs by > 1e-3).
RESTART_ATOL = 1e-12


def test_a_warm_start_that_does_not_converge_in_its_budget_restarts_cold(monkeypatch):
    """A warm start still running after WARM_BUDGET iterations (patched to 2) restarts cold
    from its z0: the result is the cold solve's, with the 2 warm iterations added; a warm start
    that converges within the budget keeps its own result (the solution's own multipliers:
    done at once); a NaN penalty is the cold solve itself."""
    import qdz.solver.driver as driver

    monkeypatch.setattr(driver, "WARM_BUDGET", 2)
    z0, target = jnp.array([0.5, 0.5]), jnp.array([2.0, 1.0])

    def run(w=None):
        return jax.jit(
            lambda z, t, w: solve_problem(problem(_pool_f, z, **_pool_kwargs(t)), z, Options(), w)
        )(z0, target, w)

    cold = run()
    assert bool(cold.converged) and int(cold.iterations) > 2
    wrong = WarmStart(
        lam=jnp.array([50.0]), nu=jnp.full(4, 5.0), mu=jnp.asarray(1e5), omega=jnp.asarray(1e-3)
    )
    res = run(wrong)
    assert bool(res.converged)
    assert int(res.iterations) == int(cold.iterations) + 2
    np.testing.assert_allclose(res.z, cold.z, rtol=0, atol=RESTART_ATOL)
    at_solution = jax.jit(
        lambda w: solve_problem(
            problem(_pool_f, cold.z, **_pool_kwargs(target)), cold.z, Options(), w
        )
    )(WarmStart.of(cold))
    assert bool(at_solution.converged) and int(at_solution.iterations) < 2
    nan = run(wrong.replace(mu=jnp.asarray(jnp.nan)))
    assert int(nan.iterations) == int(cold.iterations)
    np.testing.assert_allclose(nan.z, cold.z, rtol=0, atol=RESTART_ATOL)
