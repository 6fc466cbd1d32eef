"""A textbook suite: Hock–Schittkowski problems (tests/hock_schittkowski.py, sources there) solved
by qdz's solver under jit and vmap, against their published optima, with IPOPT as the reference;
and infeasible, degenerate and unbounded problems, which must end without a false SUCCESS.

One compiled program solves every problem: the problems are padded to common shapes (N_VAR
variables, N_EQ equalities, N_INEQ inequalities) and selected by ``lax.switch`` on the problem's
index, which ``lax.map`` walks through (an unbatched index: each evaluation runs one problem's
branch).  For each problem a vmapped batch of two lanes is solved: the standard start and a
perturbed start.  A program per problem would cost a compilation of the solver each (28 s of wall
time for one small problem on this loaded 2-core machine), which this file cannot afford for 67.

The padding does not change the solve: a pad variable p enters the objective as p^2 / 2 and, for
each equality missing from N_EQ, an equality p = 0; a missing inequality is the constant -1.  At
the start p = 0, every derivative in p vanishes there and the curvature is block diagonal, so every
step leaves p = 0 and the real variables' iterates are the unpadded problem's (the sums over
variables gain exact zeros); test_padding_leaves_the_solve_unchanged checks one problem.

"To 1e-6" (issue 45): |f - f*| <= F_TOL max(1, |f*|) and, where the optimum is unique and
resolvable (``x_star`` given), ||x - x*||_inf <= X_TOL max(1, ||x*||_inf), with status SUCCESS.
Relative to the size of the optimum because the published digits are relative (f* = 961.7151721
has seven decimals, x* = 9.828726 six).
"""

from __future__ import annotations

import os

import hock_schittkowski as hs
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qdz.solver import Options, Status, ipopt, solve, status_name

#: The suite's tolerances on the objective and the point (relative, see the module docstring).
F_TOL = 1e-6
X_TOL = 1e-6
#: Solver tolerances, tighter than F_TOL / X_TOL.  A point stationary to t lies ~t / (smallest
#: reduced-Hessian eigenvalue) from a regular optimum; t = 1e-7 leaves the suite's points within
#: 6.3e-7 of x* (HS63, the published digits' own error included) and its objectives within 1.4e-7,
#: except HS16 (7.9e-7 in both; below).  1e-8 is not reachable everywhere: the merit's decrease
#: (~t^2) meets its round-off (~1e-16 |f|), and HS43, HS63 and HS100 then end MAX_ITERATIONS at
#: stationarity 2e-8 to 5e-8.  The violation tolerance is 1e-10 because the KKT certificate counts
#: a row within ACTIVE_FACTOR (100) times it as active.  HS16 ends SUCCESS with x1 = 0.49999921,
#: 7.9e-7 inside its bound x1 <= 0.5 whose multiplier is 1: the stationarity test uses the
#: multiplier estimate max(0, nu + mu g), so a lagging nu leaves a complementarity gap nu g of
#: 7.9e-7 that no test bounds (a qdz termination weakness, within X_TOL here).
OPTS = Options(tol_stationarity=1e-7, tol_violation=1e-10)
#: IPOPT's points are checked more loosely: its barrier stops with complementarity ~tol, which
#: leaves a variable at a degenerate (cusp or weakly active) bound up to ~sqrt(tol) = 3e-4 inside
#: (measured 2.2e-5 on HS17 and HS32); its objective is within F_TOL everywhere.
IPOPT_X_TOL = 3e-4
#: The perturbed start: x0 moved this fraction of the way to x* (where x* is given; elsewhere by
#: this fraction of 1 + |x0| with alternating signs).  Toward x*, because a start perturbed in an
#: arbitrary direction may cross into another basin at a symmetric start (HS61 from x0 = 0 does).
PERTURB = 1e-2
#: A SUCCESS on a problem whose optimum is not a KKT point must be this close to it (f and x).
DEGENERATE_TOL = 1e-3

#: Padded shapes: the largest n (HS113: 10) plus the most equalities any problem lacks (6), the
#: most equalities (6) and inequalities (HS113: 8).
N_VAR, N_EQ, N_INEQ = 16, 6, 8

#: Problems qdz does not solve though IPOPT does (from the same starts; test_ipopt_reference checks
#: that): the lanes that fail (0: the standard start, 1: the perturbed one), what qdz does there
#: and the solver change that would fix it.  test_known_optimum requires that those lanes still
#: fail and the others succeed (remove an entry when the solver is fixed).  Measured with OPTS.
QDZ_EXCEPTIONS = {
    47: (
        (0, 1),
        "both lanes end SUCCESS at another KKT point, x = (0.677, 0.726, 1.215, 1.751, 1.477), "
        "f = -0.0267 < f* = 0 (the (x2 - x3)^3 term lets f fall below the published local "
        "optimum): an honest SUCCESS (feasible, stationary), but not the published x*, which "
        "IPOPT reaches.  The feasibility phase (feasibility_first: least squares on the "
        "constraints alone) lands in that basin, within its default cap of 5 iterations as "
        "with 100: with Options(feasibility_first=False) both lanes reach f* = 0 in 23 "
        "iterations.  Fix: regularize the phase toward x0, or run it only when the augmented "
        "Lagrangian stalls, so that the objective steers the approach to the feasible set.",
    ),
    56: (
        (0, 1),
        "f = -x1 x2 x3 on equalities in sin^2 of the angles x4..x7: the curvature along the angles "
        "is the constraints' alone, which Gauss-Newton leaves out; MAX_ITERATIONS at "
        "stationarity 6e-2, f = -3.4256 (f* = -3.456).  With Options(curvature='exact') both "
        "lanes reach x* (108 and 112 iterations).  Fix: add the constraints' curvature (lm.py, the "
        "'exact' term) by default, at least where grad^2 f is singular on the null space of "
        "J_c.",
    ),
    33: (
        (0,),
        "x0 = (0, 0, 3) has x2 = 0, where every derivative in x2 vanishes (x2 enters squared): "
        "qdz stays on x2 = 0 and ends SUCCESS at the KKT point (0, 0, 2), f = -4, a saddle (f "
        "falls along x2; the bound x2 >= 0 is active with multiplier 0).  IPOPT's barrier moves x2 "
        "into the interior first; the perturbed start (x2 = 0.014) reaches x*; curvature='exact' "
        "ends at (0, 0, 2) too.  Fix: a second-order check before SUCCESS (a direction of "
        "negative curvature of the exact Lagrangian on the null space of the active rows, and a "
        "step along it), or a start moved into the interior of the bounds.",
    ),
}
#: Problems IPOPT does not solve to the published optimum from the standard start (qdz does):
#: the reference is then the published optimum alone.
IPOPT_MISSES = {
    20: "IPOPT ends at the other local minimum x = (-0.5, 0.866), f = 40.199 (f* = 38.199)",
    44: "IPOPT ends at the local minimum x = (3, 0, 4, 0), f = -13 (f* = -15)",
}

PROBLEMS = hs.PROBLEMS

#: Issue 45, item 2: problems without a KKT solution, which must end with the status named (in
#: bounded time: the iteration cap), never with a false SUCCESS.  f_star is the infimum where it
#: is attained.  Solved in the same program as the suite.  Inconsistent linear equalities and
#: bounds against an inequality are test_solver's (test_infeasible_*).
DEGENERATE = {
    "inconsistent nonlinear equality": (
        hs.HS(
            0,
            "E",
            (1.0, 1.0),
            np.nan,
            None,
            lambda x: x[0] + x[1],
            eq=lambda x: jnp.array([x[0] ** 2 + x[1] ** 2 + 1.0]),
        ),
        ("INFEASIBLE",),
    ),
    "equality against the bounds": (
        hs.HS(
            0,
            "E+B",
            (0.5, 0.5),
            np.nan,
            None,
            lambda x: x @ x,
            eq=lambda x: jnp.array([x[0] + x[1] - 3.0]),
            lower=(0.0, 0.0),
            upper=(1.0, 1.0),
        ),
        ("INFEASIBLE",),
    ),
    # LICQ fails at the optimum (1, 0): the inequality's gradient there is (0, 1), the bound's
    # (0, -1): no multipliers exist (Hock & Schittkowski 1981, problem 13, x0 = (-2, -2)).
    "HS13 (LICQ fails at x*)": (
        hs.HS(
            13,
            "I+B",
            (-2.0, -2.0),
            1.0,
            (1.0, 0.0),
            lambda x: (x[0] - 2.0) ** 2 + x[1] ** 2,
            ineq=lambda x: jnp.array([x[1] - (1.0 - x[0]) ** 3]),
            lower=(0.0, 0.0),
        ),
        ("SUCCESS", "MAX_ITERATIONS", "STALLED"),
    ),
    # The only feasible point is 0, where the constraint's gradient vanishes: not a KKT point.
    "single feasible point (LICQ fails)": (
        hs.HS(
            0,
            "I",
            (1.0, 1.0),
            0.0,
            (0.0, 0.0),
            lambda x: x[0] + x[1],
            ineq=lambda x: jnp.array([x @ x]),
        ),
        ("SUCCESS", "MAX_ITERATIONS", "STALLED"),
    ),
    "unbounded linear objective": (
        hs.HS(
            0,
            "E",
            (0.0, 0.0),
            np.nan,
            None,
            lambda x: x[0] + x[1],
            eq=lambda x: jnp.array([x[0] - x[1]]),
        ),
        ("MAX_ITERATIONS", "NONFINITE", "STALLED"),
    ),
    "unbounded concave objective": (
        hs.HS(0, "B", (1.0, 0.5), np.nan, None, lambda x: -(x @ x), lower=(-np.inf, 0.0)),
        ("MAX_ITERATIONS", "NONFINITE", "STALLED"),
    ),
}
ALL = PROBLEMS + [p for p, _ in DEGENERATE.values()]
#: Degenerate problems that end with a status other than the right one (never SUCCESS): the status
#: they end with, why, and the solver change that would fix it.
DEGENERATE_EXCEPTIONS: dict[str, tuple[str, str]] = {}


def _sizes(p):
    x0 = jnp.asarray(p.x0)
    me = 0 if p.eq is None else int(p.eq(x0).shape[0])
    mi = 0 if p.ineq is None else int(p.ineq(x0).shape[0])
    return me, mi


def _padded(p):
    """(f, c, g) of problem p on the padded z (N_VAR,)."""
    n, (me, mi) = p.n, _sizes(p)
    assert n + N_EQ - me <= N_VAR and me <= N_EQ and mi <= N_INEQ, p.name

    def f(z):
        return p.objective(z[:n]) + 0.5 * jnp.sum(z[n:] ** 2)

    def c(z):
        own = [p.eq(z[:n])] if p.eq is not None else []
        return jnp.concatenate([*own, z[n : n + N_EQ - me]])

    def g(z):
        own = [p.ineq(z[:n])] if p.ineq is not None else []
        return jnp.concatenate([*own, -jnp.ones(N_INEQ - mi)])

    return f, c, g


def _pad(v, fill):
    return np.concatenate([np.asarray(v, float), np.full(N_VAR - len(v), fill)])


def _bounds(p):
    lo = p.lower if p.lower is not None else (-np.inf,) * p.n
    hi = p.upper if p.upper is not None else (np.inf,) * p.n
    return _pad(lo, -np.inf), _pad(hi, np.inf)


def _perturbed(p):
    x0 = np.asarray(p.x0, float)
    if p.x_star is not None:
        return x0 + PERTURB * (np.asarray(p.x_star) - x0)
    return x0 + PERTURB * (1.0 + np.abs(x0)) * np.where(np.arange(p.n) % 2, -1.0, 1.0)


def _switched(problems):
    """f, c, g of (z, index): the problems' padded functions selected by lax.switch."""
    branches = [_padded(p) for p in problems]
    fs, cs, gs = zip(*branches)
    return (
        lambda z, i: jax.lax.switch(i, fs, z),
        lambda z, i: jax.lax.switch(i, cs, z),
        lambda z, i: jax.lax.switch(i, gs, z),
    )


def _solve_all(problems, options=OPTS):
    """Each problem's two lanes (standard, perturbed start), in one jitted program: a Result with
    leading axes (problem, lane)."""
    f, c, g = _switched(problems)
    lo, hi = (np.stack(b) for b in zip(*[_bounds(p) for p in problems]))
    z0 = np.stack([np.stack([_pad(p.x0, 0.0), _pad(_perturbed(p), 0.0)]) for p in problems])

    def lanes(z0s, i, lower, upper):
        def one(z):
            return solve(f, z, eq=c, ineq=g, lower=lower, upper=upper, params=i, options=options)

        return jax.vmap(one)(z0s)

    run = jax.jit(lambda *a: jax.lax.map(lambda b: lanes(*b), a))
    return jax.device_get(run(z0, jnp.arange(len(problems)), lo, hi))


@pytest.fixture(scope="module")
def results():
    return _solve_all(ALL)


def _lane(res, k, lane):
    return jax.tree.map(lambda a: a[k, lane], res)


def _reaches(p, z, fval):
    """(objective ok, point ok) against the published optimum (point ok where x* is None)."""
    f_ok = abs(fval - p.f_star) <= F_TOL * max(1.0, abs(p.f_star))
    if p.x_star is None:
        return f_ok, True
    x_star = np.asarray(p.x_star)
    err = np.max(np.abs(np.asarray(z)[: p.n] - x_star))
    return f_ok, err <= X_TOL * max(1.0, np.max(np.abs(x_star)))


def test_the_suite_covers_the_issue():
    """At least 40 problems that qdz must solve, of every class (issue 45, item 1)."""
    required = [p for p in PROBLEMS if p.number not in QDZ_EXCEPTIONS]
    assert len(required) >= 40
    kinds = {p.kind for p in required}
    assert {"B", "E", "I", "I+B", "E+B", "E+I+B"} <= kinds
    assert len({p.number for p in PROBLEMS}) == len(PROBLEMS)


@pytest.mark.parametrize("p", PROBLEMS, ids=lambda p: p.name)
def test_known_optimum(results, p):
    """Both lanes of the vmapped batch end SUCCESS at the published optimum, except the listed
    exceptions' lanes, which must still fail (so that a fix shows up here)."""
    k = ALL.index(p)
    failing = QDZ_EXCEPTIONS.get(p.number, ((), ""))[0]
    for lane in (0, 1):
        r = _lane(results, k, lane)
        f_ok, x_ok = _reaches(p, r.z, float(r.objective))
        ok = int(r.status) == Status.SUCCESS and f_ok and x_ok
        if int(r.status) == Status.SUCCESS:  # a SUCCESS is feasible to the tolerance
            assert float(r.max_violation) <= OPTS.tol_violation, p.name
        what = f"{p.name} lane {lane}: {status_name(r.status)}, f = {float(r.objective)!r}"
        if lane in failing:
            assert not ok, f"{what}: solved now, update QDZ_EXCEPTIONS"
        else:
            assert ok, f"{what}, x = {r.z[: p.n]}; f* = {p.f_star!r}, x* = {p.x_star}"


#: Each problem's IPOPT callbacks, made once: solve_ipopt caches its compiled derivatives by
#: function, so a second start of the same problem compiles nothing.
_IPOPT_FUNCTIONS: dict = {}


def _ipopt(p, z0):
    """IPOPT on the problem's own (unpadded) functions: a few small compilations per problem (29 s
    of CPU for the suite), cheaper than its callbacks through the suite's lax.switch (58 s: the
    Lagrangian's Hessian of every branch)."""
    if p.number not in _IPOPT_FUNCTIONS:
        _IPOPT_FUNCTIONS[p.number] = (
            lambda x, _: p.objective(x),
            None if p.eq is None else (lambda x, _: p.eq(x)),
            None if p.ineq is None else (lambda x, _: p.ineq(x)),
        )
    f, c, g = _IPOPT_FUNCTIONS[p.number]
    return ipopt.solve_ipopt(f, z0, eq=c, ineq=g, lower=p.lower, upper=p.upper, options=OPTS)


@pytest.mark.skipif(
    not ipopt.available() and not os.environ.get("QDZ_REQUIRE_IPOPT"),
    reason="cyipopt is not installed",
)
@pytest.mark.parametrize("p", PROBLEMS, ids=lambda p: p.name)
def test_ipopt_reference(p):
    """IPOPT from the standard start reaches the published optimum (which checks the transcription),
    except on the listed misses; from every start where qdz is listed as failing, IPOPT succeeds."""
    starts = {0: np.asarray(p.x0, float), 1: _perturbed(p)}
    lanes = sorted({0, *QDZ_EXCEPTIONS.get(p.number, ((), ""))[0]})
    for lane in lanes:
        res = _ipopt(p, starts[lane])
        what = f"{p.name} from start {lane}: IPOPT {res['status']}, f = {res['objective']!r}"
        f_ok = abs(res["objective"] - p.f_star) <= F_TOL * max(1.0, abs(p.f_star))
        if p.number in IPOPT_MISSES:
            assert not (res["converged"] and f_ok), f"{what}: solved now, update IPOPT_MISSES"
            continue
        assert res["converged"] and f_ok, f"{what}; f* = {p.f_star!r}"
        if p.x_star is not None:
            np.testing.assert_allclose(
                res["z"],
                p.x_star,
                rtol=0,
                atol=IPOPT_X_TOL * max(1.0, np.max(np.abs(p.x_star))),
                err_msg=what,
            )


@pytest.mark.parametrize("name", list(DEGENERATE))
def test_degenerate_problem_ends_with_the_right_status(results, name):
    """Each lane ends with one of the statuses named, within the iteration cap; a SUCCESS (allowed
    only where an optimum exists) must be at it: |f - f*| and the distance to x* within 1e-3 (a
    non-KKT optimum is approached only at the rate its multipliers' growth allows)."""
    p, allowed = DEGENERATE[name]
    k = ALL.index(p)
    for lane in (0, 1):
        r = _lane(results, k, lane)
        status = status_name(r.status)
        if name in DEGENERATE_EXCEPTIONS:  # never SUCCESS; a fix shows up here
            allowed = (DEGENERATE_EXCEPTIONS[name][0],)
        assert status in allowed, f"{name} lane {lane}: {status}, f = {float(r.objective)}"
        if status == "SUCCESS":
            assert abs(float(r.objective) - p.f_star) <= DEGENERATE_TOL, name
            np.testing.assert_allclose(r.z[: p.n], p.x_star, atol=DEGENERATE_TOL, err_msg=name)
        if status == "INFEASIBLE":
            assert float(r.max_violation) > OPTS.tol_violation, name


#: The padding check's problem: equalities, inequalities and bounds (HS32).
PADDING_PROBLEM = 32
#: Padded and unpadded solves do the same arithmetic on the real variables, plus exact zeros, but
#: XLA may fuse and order the sums of the larger program differently: equal to round-off,
#: amplified by the last steps' conditioning (as test_solver's BATCH_ATOL: 1e-3 of the tolerance).
PADDING_ATOL = 1e-10


def test_padding_leaves_the_solve_unchanged(results):
    """HS32 solved unpadded (its own jitted, vmapped program, same two starts) takes the same
    iterations to the same point as its padded lanes in the suite's program."""
    p = hs.BY_NUMBER[PADDING_PROBLEM]
    k = ALL.index(p)

    def one(z):
        return solve(
            lambda x, _: p.objective(x),
            z,
            eq=lambda x, _: p.eq(x),
            ineq=lambda x, _: p.ineq(x),
            lower=p.lower,
            upper=p.upper,
            options=OPTS,
        )

    z0 = jnp.stack([jnp.asarray(p.x0), jnp.asarray(_perturbed(p))])
    alone = jax.device_get(jax.jit(jax.vmap(one))(z0))
    for lane in (0, 1):
        r = _lane(results, k, lane)
        assert int(r.iterations) == int(alone.iterations[lane]), lane
        assert int(r.status) == int(alone.status[lane]) == Status.SUCCESS, lane
        np.testing.assert_allclose(r.z[: p.n], alone.z[lane], rtol=0, atol=PADDING_ATOL)
        np.testing.assert_array_equal(r.z[p.n :], 0.0)
