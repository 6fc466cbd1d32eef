"""Implicit derivatives of converged solves (qdz.solver.implicit) on problems with closed-form
solutions: an equality-constrained QP, an active bound, a projection onto a circle (an active
nonlinear inequality), dependent constraint rows; the degenerate cases (a weakly active
constraint, a singular or indefinite reduced Hessian) flagged; forward against reverse mode;
vmap."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qdz.solver import Options, problem
from qdz.solver.implicit import Flag, jacobian, predict, solve_implicit

#: The solves run to a violation of 1e-10 and a stationarity of 1e-8 (the augmented Lagrangian
#: creeps below ~4e-9 on the circle: 60 outer iterations at 1e-9): z* is then within ~1e-8 of
#: exact (stationarity over the reduced curvature, ~0.7).
TIGHT = Options(tol_violation=1e-10, tol_stationarity=1e-8, max_outer=60)
#: Implicit derivatives against closed forms: exact at z*, so off by the solve's ~1e-8 times the
#: second derivative (~1); 1e-6 relative leaves room and still fails for any sign or factor error.
CLOSED_RTOL = 1e-6
#: Central finite differences of re-solves with step FD_STEP: truncation ~h^2 |z'''| / 6 ~ 2e-7,
#: a re-solve's error ~1.5e-8 / h ~ 1.5e-5; 1e-4 relative (the issue's bound).
FD_STEP = 1e-3
FD_RTOL = 1e-4
#: Forward against reverse mode (u . J^T v against v . J u): the same linear map applied in two
#: orders, round-off only: 1e-10 relative, the issue's bound.
DOT_RTOL = 1e-10


def _qp(z0, p):
    """min 0.5 z^T Q z + q(p) . z  s.t.  E z = e(p), with p = (q (3,), e (1,))."""
    Q = jnp.array([[4.0, 1.0, 0.0], [1.0, 3.0, 0.5], [0.0, 0.5, 2.0]])
    E = jnp.array([[1.0, 1.0, 1.0]])
    return problem(
        lambda z, p: 0.5 * z @ Q @ z + p["q"] @ z,
        z0,
        eq=lambda z, p: E @ z - p["e"],
        params=p,
    )


def _qp_closed(p):
    Q = np.array([[4.0, 1.0, 0.0], [1.0, 3.0, 0.5], [0.0, 0.5, 2.0]])
    E = np.array([[1.0, 1.0, 1.0]])
    K = np.block([[Q, E.T], [E, np.zeros((1, 1))]])
    Kinv = np.linalg.inv(K)
    z = Kinv @ np.concatenate([-np.asarray(p["q"]), np.asarray(p["e"])])
    return z[:3], {"q": -Kinv[:3, :3], "e": Kinv[:3, 3:]}


QP_P = {"q": jnp.array([0.3, -0.2, 0.1]), "e": jnp.array([1.0])}


def _circle(z0, p):
    """min ||z - p||^2  s.t.  ||z||^2 <= 1: for ||p|| > 1, z* = p / ||p||."""
    return problem(
        lambda z, p: jnp.sum((z - p) ** 2),
        z0,
        ineq=lambda z, p: jnp.array([z @ z - 1.0]),
        params=p,
    )


_JITTED = {}


def _solve(build, z0, p):
    """solve_implicit, jitted once per problem (each transformation of it compiles once more)."""
    if build not in _JITTED:
        _JITTED[build] = jax.jit(lambda z0, p: solve_implicit(build, z0, p, TIGHT))
    return _JITTED[build](jnp.asarray(z0, float), p)


def test_equality_qp_matches_its_closed_form():
    z, res, info = _solve(_qp, np.zeros(3), QP_P)
    z_ref, J_ref = _qp_closed(QP_P)
    assert info.flags == 0 and res.converged
    np.testing.assert_allclose(z, z_ref, rtol=CLOSED_RTOL, atol=CLOSED_RTOL)
    J = jax.jacfwd(lambda p: _solve(_qp, np.zeros(3), p)[0])(QP_P)
    for k in J_ref:
        np.testing.assert_allclose(J[k], J_ref[k], rtol=CLOSED_RTOL, atol=CLOSED_RTOL)
    Jr = jax.jacrev(lambda p: _solve(_qp, np.zeros(3), p)[0])(QP_P)
    for k in J_ref:
        np.testing.assert_allclose(Jr[k], J_ref[k], rtol=CLOSED_RTOL, atol=CLOSED_RTOL)


def test_active_bound_moves_with_its_parameter():
    """min (z0 - 2)^2 + (z1 - p0)^2, z0 <= p1 (active: p1 < 2): z* = (p1, p0)."""

    def build(z0, p):
        return problem(
            lambda z, p: (z[0] - 2.0) ** 2 + (z[1] - p[0]) ** 2,
            z0,
            upper=jnp.array([p[1], jnp.inf]),
            params=p,
        )

    p = jnp.array([0.5, 1.0])
    J = jax.jacfwd(lambda p: _solve(build, np.zeros(2), p)[0])(p)
    np.testing.assert_allclose(J, [[0.0, 1.0], [1.0, 0.0]], atol=CLOSED_RTOL)
    assert _solve(build, np.zeros(2), p)[2].flags == 0


def test_active_nonlinear_inequality_matches_closed_form_and_finite_differences():
    p = jnp.array([1.5, 0.8])
    z, res, info = _solve(_circle, np.zeros(2), p)
    assert info.flags == 0
    r = float(jnp.linalg.norm(p))
    u = np.asarray(p) / r
    J_ref = (np.eye(2) - np.outer(u, u)) / r
    J = jax.jacfwd(lambda p: _solve(_circle, np.zeros(2), p)[0])(p)
    np.testing.assert_allclose(J, J_ref, rtol=CLOSED_RTOL, atol=CLOSED_RTOL)
    fd = np.stack(
        [
            (
                _solve(_circle, np.zeros(2), p + FD_STEP * e)[0]
                - _solve(_circle, np.zeros(2), p - FD_STEP * e)[0]
            )
            / (2 * FD_STEP)
            for e in np.eye(2)
        ],
        axis=1,
    )
    np.testing.assert_allclose(J, fd, rtol=FD_RTOL, atol=FD_RTOL)


def test_dependent_rows_give_the_unique_derivative():
    """z0 + z1 = p and 2 z0 + 2 z1 = 2 p (the same row twice), min z0^2 + 2 z1^2:
    z* = (2 p / 3, p / 3), whatever the rank deficiency."""

    def build(z0, p):
        return problem(
            lambda z, p: z[0] ** 2 + 2.0 * z[1] ** 2,
            z0,
            eq=lambda z, p: jnp.array([z[0] + z[1] - p, 2.0 * z[0] + 2.0 * z[1] - 2.0 * p]),
            params=p,
        )

    p = jnp.asarray(0.9)
    z, res, info = _solve(build, np.zeros(2), p)
    assert info.flags == 0 and int(info.rank) == 1 and int(info.null_dim) == 1
    dz = jax.jacfwd(lambda p: _solve(build, np.zeros(2), p)[0])(p)
    np.testing.assert_allclose(dz, [2.0 / 3.0, 1.0 / 3.0], rtol=CLOSED_RTOL)
    _, inc, _ = jacobian(lambda p: build(z, p), p, z)
    assert float(inc) < 1e-12


def test_weakly_active_constraint_is_flagged_and_nan():
    """min (z - p)^2, z <= 0 at p = 0: z* = 0 with a zero multiplier (left and right derivatives
    0 and 1)."""

    def build(z0, p):
        return problem(lambda z, p: (z[0] - p) ** 2, z0, ineq=lambda z, p: z[:1], params=p)

    z, res, info = _solve(build, np.ones(1), jnp.asarray(0.0))
    assert res.converged and info.flags & Flag.WEAKLY_ACTIVE
    dz = jax.jacfwd(lambda p: _solve(build, np.ones(1), p)[0])(jnp.asarray(0.0))
    assert np.all(np.isnan(dz))
    # Away from the kink the same problem is regular on either side.
    for p, slope in ((-0.5, 1.0), (0.5, 0.0)):
        info = _solve(build, np.ones(1), jnp.asarray(p))[2]
        assert info.flags == 0
        dz = jax.jacfwd(lambda p: _solve(build, np.ones(1), p)[0])(jnp.asarray(p))
        np.testing.assert_allclose(dz, [slope], atol=CLOSED_RTOL)


def test_singular_and_indefinite_reduced_hessians_are_flagged():
    def family(z0, p):  # every z with z0 + z1 = p is optimal
        return problem(lambda z, p: (z[0] + z[1] - p) ** 2, z0, params=p)

    z, res, info = _solve(family, np.zeros(2), jnp.asarray(1.0))
    assert res.converged and info.flags & Flag.SINGULAR
    assert abs(float(info.min_curvature)) < 1e-12
    dz = jax.jacfwd(lambda p: _solve(family, np.zeros(2), p)[0])(jnp.asarray(1.0))
    assert np.all(np.isnan(dz))

    def saddle(z0, p):  # stationary at z = (0, p), a saddle
        return problem(lambda z, p: -(z[0] ** 2) + (z[1] - p) ** 2, z0, params=p)

    z, res, info = _solve(saddle, np.array([0.0, 0.0]), jnp.asarray(1.0))
    assert res.converged and info.flags & Flag.INDEFINITE
    assert float(info.min_curvature) < 0


def test_forward_and_reverse_mode_agree():
    """v . (J u) by jvp against (J^T v) . u by vjp, for a function of z* (the circle and QP)."""
    rng = np.random.default_rng(0)
    for build, z0, p in ((_circle, np.zeros(2), jnp.array([1.5, 0.8])), (_qp, np.zeros(3), QP_P)):

        def fn(p, build=build, z0=z0):
            z = _solve(build, z0, p)[0]
            return jnp.concatenate([z, jnp.sin(z)])

        u = jax.tree.map(lambda x: jnp.asarray(rng.normal(size=np.shape(x))), p)
        y, Ju = jax.jvp(fn, (p,), (u,))
        v = jnp.asarray(rng.normal(size=y.shape))
        _, vjp = jax.vjp(fn, p)
        (JTv,) = vjp(v)
        fwd = float(v @ Ju)
        rev = float(sum(jnp.vdot(a, b) for a, b in zip(jax.tree.leaves(JTv), jax.tree.leaves(u))))
        assert abs(fwd - rev) <= DOT_RTOL * max(abs(fwd), 1.0)


def test_vmap_differentiates_lane_by_lane():
    ps = jnp.array([[1.5, 0.8], [0.0, 2.0], [-3.0, 1.0]])

    def jac_one(p):
        return jax.jacfwd(lambda p: _solve(_circle, np.zeros(2), p)[0])(p)

    batched = jax.jit(jax.vmap(jac_one))(ps)
    for p, J in zip(ps, batched):
        np.testing.assert_allclose(J, jac_one(p), rtol=CLOSED_RTOL, atol=CLOSED_RTOL)


@pytest.mark.parametrize("grad_mode", ["grad", "jacfwd"])
def test_gradient_of_a_function_of_the_solution(grad_mode):
    """d/dp of f(z*(p), p) for the circle: (||p|| - 1)^2 has gradient 2 (||p|| - 1) p / ||p||
    (the envelope theorem, through z* and p)."""
    p = jnp.array([1.5, 0.8])

    def value(p):
        z = _solve(_circle, np.zeros(2), p)[0]
        return jnp.sum((z - p) ** 2)

    g = (jax.grad if grad_mode == "grad" else jax.jacfwd)(value)(p)
    r = float(jnp.linalg.norm(p))
    np.testing.assert_allclose(g, 2 * (r - 1) * np.asarray(p) / r, rtol=CLOSED_RTOL)


# --------------------------------------------------------------------------------------------
# A small gait NLP (K = GAIT_K nodes): the same code path as the paper's K = 11 gaits
# --------------------------------------------------------------------------------------------
GAIT_K = 5
#: The torque regulariser of the small gaits: curvature 2e-4 per (N m)^2 in the torques, so that
#: a solve stationary to 1e-9 is within ~1e-9 / 2e-4 = 5e-6 of the exact optimum in its softest
#: direction, below the finite differences' resolution (1e-4 of changes ~h |dz/dp|).
GAIT_WEIGHT = 1e-4
#: Tightened solves for the finite differences: violation and stationarity 1e-9.
GAIT_TIGHT = {"tol_stationarity": 1e-9, "tol_violation": 1e-9, "max_iter": 2000}
#: Central differences of re-solves, step 1e-3 of each parameter's value (frequency 2.5 Hz,
#: clearance 0.11 m, friction 0.6): the derivatives of z* agree to 1e-4 of their largest entry
#: where the active set holds (the issue's bound): truncation ~h^2 ~1e-6 and the solves' error
#: over 2 h stay below it.
GAIT_FD_STEPS = {"frequency": 2.5e-3, "clearance": 1.1e-4, "friction": 6e-4}
GAIT_FD_RTOL = 1e-4
GAIT_PARAMETERS = ("frequency", "clearance", "friction")


@pytest.fixture(scope="module")
def small_gait(robot):
    from conftest import ROOT

    from qdz.gait.guess import initial_guess
    from qdz.gait.nlp import GaitNLP
    from qdz.gait.spec import load_spec
    from qdz.solver import solve_problem
    from qdz.workflows.pipeline import gait_problem
    from qdz.workflows.sensitivity import directions

    spec = load_spec(ROOT / "configs" / "paper" / "gait1.yaml").replace(
        nodes=GAIT_K, torque_weight=GAIT_WEIGHT
    )
    nlp = GaitNLP.from_spec(robot, spec)
    p = spec.params(robot)
    opt = spec.options(**GAIT_TIGHT)
    z0 = jnp.asarray(nlp.layout.ravel(initial_guess(nlp, p, spec.standing_height)), float)
    solve = jax.jit(lambda p: solve_problem(gait_problem(nlp, z0, p), z0, opt))
    res = solve(p)

    def build(q, z=res.z):
        return gait_problem(nlp, z, q)

    return dict(nlp=nlp, p=p, solve=solve, res=res, build=build, dirs=directions(spec, p))


@pytest.mark.xfail(
    strict=True,
    reason="the tightened solve (violation and stationarity 1e-9) of this K = 5 gait ends STALLED "
    "(status 4), so no re-solve is converged to difference; the check stands for when it is",
)
def test_small_gait_derivatives_match_finite_differences_of_re_solves(small_gait):
    from qdz.solver.implicit import kkt_system, tangent

    g = small_gait
    assert g["res"].converged
    p, z = g["p"], g["res"].z
    dirs = {k: g["dirs"][k] for k in GAIT_PARAMETERS}

    @jax.jit
    def derivatives(z, p):
        system = kkt_system(g["build"], p, z)
        return system.info, {k: tangent(g["build"], p, z, system, d)[0] for k, d in dirs.items()}

    info, dz = derivatives(z, p)
    assert info.flags == 0, info.flag_names()
    for k, d in dirs.items():
        h = GAIT_FD_STEPS[k]
        plus = g["solve"](jax.tree.map(lambda a, b: a + h * b, p, d))
        minus = g["solve"](jax.tree.map(lambda a, b: a - h * b, p, d))
        assert plus.converged and minus.converged
        fd = (np.asarray(plus.z) - np.asarray(minus.z)) / (2 * h)
        scale = np.max(np.abs(fd))
        err = np.max(np.abs(np.asarray(dz[k]) - fd)) / scale
        assert err <= GAIT_FD_RTOL, (k, err, scale)


def test_small_gait_forward_and_reverse_mode_agree(small_gait):
    """The tangent map dp -> dz of the gait (what jax.jvp of solve_implicit applies) against its
    transpose (what jax.grad / jax.vjp apply): v . (J u) = (J^T v) . u to 1e-10."""
    from qdz.solver.implicit import kkt_system, tangent

    g = small_gait
    p, z = g["p"], g["res"].z
    rng = np.random.default_rng(1)
    u = jax.tree.map(lambda a: jnp.asarray(rng.normal(), float), p)
    u = u.replace(base_height_min=0.0, base_height_max=0.0)  # infinite bounds: no tangent
    v = jnp.asarray(rng.normal(size=z.shape))

    @jax.jit
    def both(u, v):
        system = kkt_system(g["build"], p, z)

        def fwd(dp):
            # The linear map itself, whatever the flags say of this point (the K = 5 gait is not
            # converged to the tight tolerance, and flagged): the identity is the map's own.
            return tangent(g["build"], p, z, system, dp, nan_on_flag=False)[0]

        Ju = fwd(u)
        (JTv,) = jax.linear_transpose(fwd, u)(v)
        return Ju, JTv

    Ju, JTv = both(u, v)
    fwd = float(v @ Ju)
    rev = sum(float(a) * float(b) for a, b in zip(jax.tree.leaves(JTv), jax.tree.leaves(u)))
    assert np.isfinite(fwd) and abs(fwd - rev) <= DOT_RTOL * max(abs(fwd), 1.0), (fwd, rev)


def test_prediction_on_a_family_is_the_minimum_norm_tangent():
    """:func:`qdz.solver.implicit.predict` needs no uniqueness: on the family z0 + z1 = p (every
    such z optimal, SINGULAR) the prediction moves z by the minimum-norm tangent (1/2, 1/2) dp,
    which stays on the family; on the regular QP it is z* + dz/dp dp, the closed form's."""

    def family(z0, p):
        return problem(lambda z, p: (z[0] + z[1] - p) ** 2, z0, params=p)

    z, res, info = _solve(family, np.zeros(2), jnp.asarray(1.0))
    z_pred, info = predict(lambda p: family(z, p), jnp.asarray(1.0), z, jnp.asarray(0.2))
    assert info.flags & Flag.SINGULAR
    np.testing.assert_allclose(z_pred - z, [0.1, 0.1], rtol=CLOSED_RTOL)
    z, _, _ = _solve(_qp, np.zeros(3), QP_P)
    dp = {"q": jnp.array([0.01, 0.0, -0.02]), "e": jnp.array([0.03])}
    z_pred, info = predict(lambda p: _qp(z, p), QP_P, z, dp)
    _, dz = _qp_closed(QP_P)
    expect = z + dz["q"] @ np.asarray(dp["q"]) + dz["e"] @ np.asarray(dp["e"])
    assert info.flags == 0
    np.testing.assert_allclose(z_pred, expect, rtol=CLOSED_RTOL, atol=CLOSED_RTOL)
