"""The gait NLP: layout, node-wise Jacobians, exactness of the decomposition inside the NLP,
residuals of a dynamically consistent trajectory, and one compilation for every spec."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import ROOT

from qdz.gait.guess import initial_guess, standing_pose
from qdz.gait.nlp import EQ_BLOCKS, INEQ_BLOCKS, STANCE, GaitNLP
from qdz.gait.spec import load_spec
from qdz.robot.reference import c_terms
from qdz.solver.elimination import Elimination

SPEC = load_spec(ROOT / "configs" / "paper" / "amble.yaml")
#: Node-wise assembly against jacfwd of the whole vector: the same derivatives summed in another
#: order, so round-off only (measured ~1e-16 relative); 1e-12 relative to the largest entry.
JAC_RTOL = 1e-12
#: Decomposed against full NLP on the symmetric manifold: Proposition 1 inside the residuals,
#: round-off only (the terms agree to ~1e-16); 1e-12 relative to each block's largest entry.
AGREE_RTOL = 1e-12
#: A trajectory that satisfies eq. (1) exactly at its nodes (accelerations and forces from
#: MuJoCo C): MJX against C differences only, ~1e-15 relative; 1e-10 in the NLP's scaled units.
CONSISTENT_TOL = 1e-10
#: Defects must fall by at least this factor each time the node spacing halves: the slowest
#: Hermite–Simpson defect (interpolation) is O(h^4), a factor 16 asymptotically; 8 (order 3)
#: leaves room for the pre-asymptotic range and still fails for any first- or second-order error.
DEFECT_RATIO = 8.0
SMALL_K = 3
#: NumPy against jax.numpy for the same linear maps (the composition matrices hold 0 and +-1): the
#: same products summed in possibly another order, round-off of values ~1: 1e-14.
NUMPY_TOL = 1e-14


@pytest.fixture(scope="module")
def nlps(robot):
    return {f: GaitNLP.create(robot, f, SMALL_K, 5) for f in ("decomposed", "full")}


@pytest.fixture(scope="module")
def blocks(nlps):
    """Jitted (eq_blocks, ineq_blocks) per formulation, compiled once for the module."""
    return {f: (jax.jit(n.eq_blocks), jax.jit(n.ineq_blocks)) for f, n in nlps.items()}


def _point(nlp, seed, scale=1e-2):
    """A realistic point: the initial guess, perturbed."""
    z = np.asarray(nlp.layout.ravel(initial_guess(nlp, SPEC.params())))
    return jnp.asarray(
        z + scale * np.random.default_rng(seed).normal(size=z.size) * np.maximum(1.0, np.abs(z))
    )


def test_numpy_in_numpy_out_as_jax(nlps):
    """ravel, to_full and bounds compute in NumPy when given NumPy (composing a gait dispatches no
    eager device programs: docs/decisions.md#numpy-eager) and give the jax.numpy path's numbers."""
    p = SPEC.params()
    p_np = jax.tree.map(np.asarray, p)
    for nlp in nlps.values():
        z = np.random.default_rng(1).normal(size=nlp.layout.size)
        v = nlp.layout.unravel(z)
        z_again = nlp.layout.ravel(v)
        assert isinstance(z_again, np.ndarray)
        np.testing.assert_array_equal(z_again, z)
        full_np, full_jax = nlp.to_full(v), nlp.to_full(nlp.layout.unravel(jnp.asarray(z)))
        for a, b in zip(jax.tree.leaves(full_np), jax.tree.leaves(full_jax)):
            assert isinstance(a, np.ndarray) and isinstance(b, jax.Array)
            np.testing.assert_allclose(a, np.asarray(b), rtol=0, atol=NUMPY_TOL)
        for a, b in zip(nlp.bounds(p_np), nlp.bounds(p)):
            assert isinstance(a, np.ndarray) and isinstance(b, jax.Array)
            np.testing.assert_array_equal(a, np.asarray(b))


def test_layout_round_trip_and_index_coverage(nlps):
    for nlp in nlps.values():
        lay = nlp.layout
        idx = np.concatenate([np.asarray(a).reshape(-1) for a in jax.tree.leaves(lay.index)])
        np.testing.assert_array_equal(np.sort(idx), np.arange(lay.size))
        z = jnp.asarray(np.random.default_rng(0).normal(size=lay.size))
        np.testing.assert_array_equal(lay.ravel(lay.unravel(z)), z)
        zb = jnp.stack([z, 2 * z])
        np.testing.assert_array_equal(lay.ravel(lay.unravel(zb)), zb)
        v = lay.unravel(z)
        assert v.q.shape == (SMALL_K, nlp.formulation.n) and v.lam.shape == (SMALL_K, 2, 3)
        assert v.alpha.shape == (nlp.formulation.n_out, 6) and v.T.shape == ()
    assert nlps["decomposed"].layout.size == SMALL_K * (3 * 12 + 12 + 6 + 6) + 36 + 1 + 12 + 6 + 6
    assert nlps["full"].layout.size == SMALL_K * (3 * 18 + 12 + 6) + 72 + 1 + 18 + 6


def test_block_names_and_sizes(nlps):
    d, f = nlps["decomposed"], nlps["full"]
    assert tuple(d.eq_shapes) == EQ_BLOCKS and tuple(d.ineq_shapes) == INEQ_BLOCKS
    assert d.eq_shapes["dynamics"] == (SMALL_K, 24) and f.eq_shapes["dynamics"] == (SMALL_K, 18)
    assert d.eq_shapes["impact"] == (1, 30) and f.eq_shapes["impact"] == (1, 24)
    assert d.eq_shapes["defect_q_integration"] == (d.n_intervals, 12)
    assert d.ineq_shapes["swing_height"] == (SMALL_K - 2, 2) and d.ineq_shapes["clearance"] == (
        1,
        4,
    )


def test_block_shapes_without_mjx_equal_the_traced_ones(nlps):
    """eq_shapes / ineq_shapes come from an abstract evaluation with the terms' shapes in place of
    MJX (so that a process reading the solver program back traces nothing); they are the blocks'
    shapes with MJX traced, and split_blocks cuts the flat vectors (eq, ineq: the blocks
    concatenated in order) back into those blocks, exactly."""
    import qdz.gait.nlp as nlp_module

    for f, nlp in nlps.items():
        z = jax.ShapeDtypeStruct((nlp.layout.size,), jnp.float64)
        eq, ineq = jax.eval_shape(nlp.blocks, z, nlp_module._params_template())
        assert {k: v.shape for k, v in eq.items()} == nlp.eq_shapes, f
        assert {k: v.shape for k, v in ineq.items()} == nlp.ineq_shapes, f
        zz = _point(nlp, 3)
        e, i = jax.jit(nlp.blocks)(zz, SPEC.params())
        flat_e = np.concatenate([np.asarray(e[k]).reshape(-1) for k in EQ_BLOCKS])
        flat_i = np.concatenate([np.asarray(i[k]).reshape(-1) for k in INEQ_BLOCKS])
        assert flat_e.shape == jax.eval_shape(nlp.eq, z, nlp_module._params_template()).shape
        se, si = nlp.split_blocks(flat_e, flat_i)
        for k in EQ_BLOCKS:
            np.testing.assert_array_equal(se[k], e[k], err_msg=k)
        for k in INEQ_BLOCKS:
            np.testing.assert_array_equal(si[k], i[k], err_msg=k)
        with pytest.raises(ValueError, match="rows"):
            nlp.split_blocks(flat_e[:-1], flat_i)


@pytest.mark.parametrize("formulation", ["decomposed", "full"])
def test_nodewise_jacobians_equal_jacfwd(nlps, formulation):
    nlp = nlps[formulation]
    z = _point(nlp, 1)
    p = SPEC.params()
    c, g, Jc, Jg = jax.jit(nlp.constraints_jac)(z, p)
    Jc_ref, Jg_ref, (e_ref, i_ref) = jax.jit(
        lambda z, p: (jax.jacfwd(nlp.eq)(z, p), jax.jacfwd(nlp.ineq)(z, p), nlp.constraints(z, p))
    )(z, p)
    for name, a, b in (("eq", Jc, Jc_ref), ("ineq", Jg, Jg_ref)):
        err = float(jnp.max(jnp.abs(a - b)) / jnp.max(jnp.abs(b)))
        assert err < JAC_RTOL, f"{formulation} {name} Jacobian: relative error {err:.2e}"
    np.testing.assert_allclose(c, e_ref, atol=1e-13 * float(jnp.max(jnp.abs(e_ref))))
    np.testing.assert_allclose(g, i_ref, atol=1e-13 * float(jnp.max(jnp.abs(i_ref))))
    np.testing.assert_array_equal(nlp.residual_jac(z, p), jax.jacfwd(nlp.residual)(z, p))
    # The block structure the solver assembles J^T W J from: every row in one group, and the
    # reference Jacobian exactly zero outside each group's columns; the blockwise Gram equals
    # the dense one to round-off (the same products summed in another order).
    st = nlp.jacobian_structure()
    # The hooks are the keys of compiled-callback caches (IPOPT's, by equality): one structure
    # per NLP.
    assert nlp.jacobians() == nlp.jacobians() and nlp.jacobian_structure() is st
    w = np.random.default_rng(2).random(Jc.shape[0])
    for J, groups, ww in (
        (np.asarray(Jc_ref), st.eq, w),
        (np.asarray(Jg_ref), st.ineq, np.ones(Jg.shape[0])),
    ):
        count = np.zeros(J.shape[0], int)
        inside = np.zeros(J.shape, bool)
        for r, cc in groups:
            count[r] += 1
            inside[np.ix_(r, cc)] = True
        np.testing.assert_array_equal(count, 1)
        assert np.all(J[~inside] == 0.0), (
            f"{formulation}: nonzero Jacobian entries outside the declared structure"
        )
        dense = J.T @ (ww[:, None] * J)
        blockwise = np.asarray(st.gram(jnp.asarray(J), jnp.asarray(ww), groups, J.shape[1]))
        assert np.max(np.abs(blockwise - dense)) <= JAC_RTOL * np.max(np.abs(dense))
        # J^T v by the groups (the constraint gradient of every iteration), likewise.
        Jtv = np.asarray(st.transpose_dot(jnp.asarray(J), jnp.asarray(ww - 0.5), groups))
        assert np.max(np.abs(Jtv - J.T @ (ww - 0.5))) <= JAC_RTOL * np.max(np.abs(J.T @ (ww - 0.5)))
    # The cost residual's groups, which complete the pattern the LM systems are solved in by block
    # elimination (every J^T J term lies inside the union of the groups' columns x columns).
    Jr = np.asarray(nlp.residual_jac(z, p))
    inside = np.zeros(Jr.shape, bool)
    for r, cc in st.residual:
        inside[np.ix_(r, cc)] = True
    assert np.all(Jr[~inside] == 0.0) and np.all(inside.sum(axis=0)[Jr.any(axis=0)] > 0)
    P = st.pattern()
    for J in (np.asarray(Jc_ref), np.asarray(Jg_ref), Jr):
        assert not np.any((J.T @ J != 0.0) & ~P), (
            f"{formulation}: J^T J outside the elimination pattern"
        )
    # Planned down to any saving (these test NLPs are small), the first level eliminates every
    # node's torques and contact forces, each as one block (the plan's pattern gives them one
    # adjacency: their node's state).
    first = Elimination.plan(P, min_saving=0.0).levels[0]
    blocks = {tuple(sorted(b[m])) for b, m in zip(first.blocks, first.bmask)}
    idx = nlp.layout.index
    for k in range(nlp.n_nodes):
        forces = np.concatenate([np.ravel(getattr(idx, f)[k]) for f in ("u", "lam", "lam_c")])
        assert tuple(sorted(forces)) in blocks, (
            f"{formulation}: node {k}'s u, lambda, lambda_c not one block"
        )


def test_state_jacobian_equals_jacfwd_with_position_tangents_only():
    """nlp._state_jacobian (the node Jacobians' forward mode, q's tangents alone through the
    q-dependent half) gives jax.jacfwd's Jacobians of the composition, with an integer leaf in
    the half's output (MJX's data carries some) passed through."""
    from qdz.gait.nlp import _state_jacobian

    def position(q):
        return {"s": jnp.sin(q) * q[0], "ids": jnp.arange(3), "m": jnp.outer(q, jnp.cos(q))}

    def through(a, q, dq):
        out = {
            "r": a["m"] @ dq + a["s"] * dq**2 + q[a["ids"][2]],
            "v": jnp.sum(a["s"] * q) * dq[:2],
        }
        return out, a["s"]

    q = jnp.array([0.3, -1.2, 0.7, 2.0])
    dq = jnp.array([1.5, 0.1, -0.4, 0.9])
    Js, out, aux = _state_jacobian(position, through, q, dq)
    ref = jax.jacfwd(lambda q, dq: through(position(q), q, dq)[0], argnums=(0, 1))(q, dq)
    for k in ("r", "v"):
        for got, want in zip(Js[k], ref[k]):
            assert got.shape == want.shape
            np.testing.assert_array_equal(
                got, want
            )  # the same products in the same order: bit for bit
    np.testing.assert_array_equal(aux, jnp.sin(q) * q[0])
    np.testing.assert_array_equal(out["r"], through(position(q), q, dq)[0]["r"])


def _close(name, a, b):
    a, b = np.asarray(a), np.asarray(b)
    err = np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300)
    assert err < AGREE_RTOL, f"block {name}: relative difference {err:.2e}"


def test_decomposition_is_exact_inside_the_nlp(robot, nlps, blocks):
    """At a point on the symmetric-gait manifold, the decomposed NLP's residuals map onto the full
    NLP's: dynamics and impact momentum rows by Proposition 1 (lambda_c cancels in the sum), the
    rest through the composition q = C q_f."""
    d, f = nlps["decomposed"], nlps["full"]
    p = SPEC.params()
    zd = _point(d, 2)
    zf = f.layout.ravel(d.to_full(d.layout.unravel(zd)))
    ed, id_ = (jax.device_get(fn(zd, p)) for fn in blocks["decomposed"])
    ef, if_ = (jax.device_get(fn(zf, p)) for fn in blocks["full"])
    C = d.formulation.compose_matrix
    Cj = C[6:, 6:]
    Ef, Er = robot.front_coords, robot.rear_coords

    def recompose(front, rear):  # E_f^T front + E_r^T rear, over leading axes
        out = np.zeros(front.shape[:-1] + (18,))
        out[..., Ef] += front
        out[..., Er] += rear
        return out

    _close("dynamics", recompose(ed["dynamics"][:, :12], ed["dynamics"][:, 12:]), ef["dynamics"])
    imp_d, imp_f = ed["impact"][0], ef["impact"][0]
    _close("impact momentum", recompose(imp_d[:12], imp_d[15:27]), imp_f[:18])
    _close("impact velocity", np.concatenate([imp_d[12:15], imp_d[27:30]]), imp_f[18:])
    for name in ("stance_acceleration", "impact_height", "origin"):
        _close(name, ed[name], ef[name])
    _close("virtual_acceleration", ed["virtual_acceleration"] @ Cj.T, ef["virtual_acceleration"])
    iv = ed["initial_virtual"][0]
    _close("initial_virtual", np.concatenate([Cj @ iv[:6], Cj @ iv[6:]]), ef["initial_virtual"][0])
    for name in (
        "defect_q_integration",
        "defect_q_interpolation",
        "defect_dq_integration",
        "defect_dq_interpolation",
        "periodic_q",
        "periodic_dq",
    ):
        _close(name, ed[name] @ C.T, ef[name])
    for name in INEQ_BLOCKS:
        _close(name, id_[name], if_[name])
    # and the residual is not trivially zero: the point is not a solution
    assert np.max(np.abs(ef["dynamics"])) > 1e-3


def _simulate(robot, T, n_out, substeps):
    """Integrate eq. (1) with MuJoCo C terms (RK4), toes 1 and 2 fixed, from the standing pose
    under smooth open-loop torques (no stiff feedback, so the motion has no time scale shorter
    than the node spacing); returns states, accelerations, forces and torques at n_out + 1
    equally spaced times over [0, T]."""
    mech = robot.quad
    q_ref = standing_pose(robot, 0.53)
    B = mech.B
    stance = list(STANCE)
    phase = np.linspace(0.0, 2 * np.pi, 12, endpoint=False)
    c0 = c_terms(mech, q_ref, np.zeros(18))
    G = np.concatenate([B, c0["J"][stance].reshape(-1, 18).T], axis=1)
    u_static = np.linalg.lstsq(G, c0["H"], rcond=None)[0][
        :12
    ]  # holds the pose (up to the tipping moment)

    def torque(t, q, dq):
        return u_static + 0.2 * np.sin(2 * np.pi * t / 0.4 + phase)

    def accel(t, q, dq):
        c = c_terms(mech, q, dq)
        u = torque(t, q, dq)
        Js = c["J"][stance].reshape(-1, 18)
        K = np.block([[c["D"], -Js.T], [Js, np.zeros((6, 6))]])
        sol = np.linalg.solve(
            K, np.concatenate([B @ u - c["H"], -c["Jdot_dq"][stance].reshape(-1)])
        )
        return sol[:18], sol[18:].reshape(2, 3), u

    dt = T / (n_out * substeps)
    q, dq = q_ref.copy(), np.zeros(18)
    out = []
    for k in range(n_out + 1):
        a, lam, u = accel(k * dt * substeps, q, dq)
        out.append((q.copy(), dq.copy(), a, lam, u))
        if k == n_out:
            break
        for j in range(substeps):
            t = (k * substeps + j) * dt
            k1 = (dq, accel(t, q, dq)[0])
            k2 = (
                dq + 0.5 * dt * k1[1],
                accel(t + 0.5 * dt, q + 0.5 * dt * k1[0], dq + 0.5 * dt * k1[1])[0],
            )
            k3 = (
                dq + 0.5 * dt * k2[1],
                accel(t + 0.5 * dt, q + 0.5 * dt * k2[0], dq + 0.5 * dt * k2[1])[0],
            )
            k4 = (dq + dt * k3[1], accel(t + dt, q + dt * k3[0], dq + dt * k3[1])[0])
            q = q + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            dq = dq + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    return [np.array(x) for x in zip(*out)]


def test_dynamically_consistent_trajectory_has_small_shrinking_residuals(robot):
    """A trajectory of eq. (1) simulated with MuJoCo C and sampled at the nodes satisfies the NLP's
    dynamics and stance constraints to round-off at every node count, and its Hermite–Simpson
    defects shrink at the scheme's order as nodes are added.

    K = 3, 5 and 9 (node spacings T/2, T/4, T/8): the measured defect ratios are 15.8 and 13.9,
    near the asymptotic 16.  K = 3 is the module's own full-body NLP, whose blocks program the
    compilation cache then serves.  The diagnostics (node 0's stance velocity) are evaluated at
    the first K only: node 0 holds the same simulated state at every K."""
    T = 0.1
    n_fine = 16
    q, dq, ddq, lam, u = _simulate(robot, T, n_fine, substeps=20)
    defects = []
    for K in (SMALL_K, 5, 9):
        nlp = GaitNLP.create(robot, "full", K, 5)
        every = n_fine // (K - 1)
        v = nlp.layout.unravel(jnp.zeros(nlp.layout.size)).replace(
            q=q[::every],
            dq=dq[::every],
            ddq=ddq[::every],
            u=u[::every],
            lam=lam[::every],
            T=jnp.asarray(T),
        )
        b = jax.device_get(jax.jit(nlp.eq_blocks)(nlp.layout.ravel(v), SPEC.params()))
        for name in ("dynamics", "stance_acceleration"):
            assert np.max(np.abs(b[name])) < CONSISTENT_TOL, (K, name, np.max(np.abs(b[name])))
        if K == SMALL_K:
            diag = jax.device_get(nlp.diagnostics(nlp.layout.ravel(v), SPEC.params()))
            assert np.max(np.abs(diag["initial_stance_velocity"])) < CONSISTENT_TOL
        defects.append(max(np.max(np.abs(b[k])) for k in EQ_BLOCKS if k.startswith("defect")))
    assert defects[0] / defects[1] > DEFECT_RATIO and defects[1] / defects[2] > DEFECT_RATIO, (
        defects
    )
    assert defects[0] > 1e-6, f"the trajectory should not be a cubic: defects {defects}"


def test_one_compilation_for_every_spec(nlps):
    """Residuals jit and vmap over a batch of specs; other spec values do not recompile."""
    nlp = nlps["decomposed"]
    z = _point(nlp, 3)
    fn = jax.jit(jax.vmap(lambda z, p: (nlp.constraints(z, p), nlp.bounds(p))))
    specs_a = [SPEC, SPEC.replace(clearance_min=0.05, clearance_max=0.2, speed=0.0)]
    specs_b = [
        SPEC.replace(period_min=0.3, period_max=0.5, friction=0.9),
        SPEC.replace(torque_limit=30.0),
    ]

    def batch(specs):
        return jax.tree.map(lambda *a: jnp.stack(a), *[s.params() for s in specs])

    zz = jnp.stack([z, z])
    (ea, ia), (la, ua) = fn(zz, batch(specs_a))
    (eb, ib), (lb, ub) = fn(zz, batch(specs_b))
    assert fn._cache_size() == 1, "a second batch of spec values recompiled"
    assert not np.allclose(ia[0], ia[1]) and not np.allclose(
        ea[0], ea[1]
    )  # the specs reached the residuals
    iu = nlp.layout.index.u.reshape(-1)
    np.testing.assert_allclose(ua[1][iu], 50.0)  # the torque limit reached the bounds
    np.testing.assert_allclose(ub[1][iu], 30.0)


def test_cost_is_base_velocity_about_the_gait_mean(nlps):
    """The cost residual is sqrt(2) (q_b' - v e_x) per node: eq. (21) itself for a stepping gait
    (v = 0), zero for a base moving steadily at the spec's speed, and for the amble it does not
    reward the node velocities dipping below the mean (eq. (21) as written does, which drove the
    amble's optima onto the torque and friction limits: the module docstring).  Exact algebra on
    the layout, so compared exactly, with the regularisers (torque, swing accelerations, tangential
    forces) at weight 0, where their rows are 0."""
    unregularised = SPEC.replace(torque_weight=0.0, swing_weight=0.0, tangential_weight=0.0)
    p = unregularised.params()  # the amble, v = 0.35 m/s
    v = float(p.speed)
    for f, nlp in nlps.items():
        z = np.asarray(_point(nlp, 5))
        idx = nlp.layout.index
        z_steady = z.copy()
        z_steady[idx.dq[:, :6]] = 0.0
        z_steady[idx.dq[:, 0]] = v
        assert np.all(np.asarray(nlp.residual(jnp.asarray(z_steady), p)) == 0.0), f
        still = unregularised.replace(speed=0.0).params()
        r0 = np.asarray(nlp.residual(jnp.asarray(z), still))
        base = np.sqrt(2.0) * z[idx.dq[:, :6]].reshape(-1)
        # The base-velocity rows, then the regularisers' rows, zero at weight 0.
        np.testing.assert_array_equal(r0[: base.size], base)
        np.testing.assert_array_equal(r0[base.size :], 0.0)
        # a node-velocity profile below the mean at the nodes (x' = v (1 - e)): eq. (21) as
        # written would count 2 v sum e less than the steady base, the cost counts e^2 more
        z_dip = z_steady.copy()
        z_dip[idx.dq[:, 0]] = v * 0.9
        cost_dip = float(nlp.cost(jnp.asarray(z_dip), p))
        assert cost_dip == pytest.approx(nlp.n_nodes * (0.1 * v) ** 2, rel=1e-12) and cost_dip > 0.0


def test_stance_width_rows_bound_the_stance_toes_lateral_distance(robot, nlps, blocks):
    """``stance_width`` is one row per stance toe at node 0: W - y_1 and W + y_2 (toe 1 left,
    toe 2 right), with the toes' world positions from MuJoCo C's kinematics of the composed
    quadruped; the other blocks do not depend on W.  Tolerance: MJX against C positions, round-off
    (~1e-16 m), 1e-12 m."""
    import mujoco

    m = robot.quad.mj_model
    d = mujoco.MjData(m)
    for f, nlp in nlps.items():
        z = _point(nlp, 7)
        q0 = np.asarray(nlp.to_full(nlp.layout.unravel(z)).q[0])
        d.qpos[:] = robot.quad.to_qpos(q0)
        mujoco.mj_kinematics(m, d)
        y1, y2 = d.site_xpos[robot.quad.point_sites][[1, 2], 1]
        assert y1 > 0 > y2, f  # the guess stands each toe on its own side
        for width in (0.0, 0.14):
            p = SPEC.replace(stance_width=width).params()
            ineq = blocks[f][1](z, p)
            assert ineq["stance_width"].shape == (1, 2)
            np.testing.assert_allclose(
                np.asarray(ineq["stance_width"])[0],
                [width - y1, width + y2],
                rtol=0,
                atol=1e-12,
                err_msg=f,
            )
        other = {
            k: v
            for k, v in blocks[f][1](z, SPEC.replace(stance_width=0.0).params()).items()
            if k != "stance_width"
        }
        for k, v in other.items():
            np.testing.assert_array_equal(v, ineq[k], err_msg=f"{f} {k}")


def test_bounds(robot, nlps):
    d = nlps["decomposed"]
    lo, hi = (np.asarray(b) for b in d.bounds(SPEC.params()))
    idx = d.layout.index
    np.testing.assert_allclose(hi[idx.u], 50.0)
    np.testing.assert_allclose(lo[idx.u], -50.0)
    assert lo[idx.T] == hi[idx.T] == pytest.approx(1 / (2 * 2.83))  # the amble: T = 1 / (2 f)
    np.testing.assert_array_equal(lo[idx.lam[..., 2]], 0.0)
    np.testing.assert_array_equal(lo[idx.Lambda[..., 2]], 0.0)
    # joints: roll +-0.43 is symmetric under S, knee [0, pi]: the intersection equals the range
    jb = d.formulation.joint_bounds()
    np.testing.assert_allclose(jb, robot.joint_range[[0, 1, 2, 6, 7, 8]])
    assert np.all(np.isinf(lo[idx.q[:, :6]]))
    # joint rates at every node and after the impact: the robot config's speed limits (hip roll
    # 8.6, hip pitch and knee 30 rad/s; symmetric, so the intersection through A is the limit),
    # the base's rates free
    np.testing.assert_allclose(
        d.formulation.joint_rate_bounds()[:, 1], robot.velocity_limit[[0, 1, 2, 6, 7, 8]]
    )
    for name, nlp in nlps.items():
        ix = nlp.layout.index
        lo_n, hi_n = (np.asarray(b) for b in nlp.bounds(SPEC.params()))
        want = np.tile([8.6, 30.0, 30.0], nlp.formulation.n_out // 3)
        for rates in (ix.dq[:, 6:], ix.dq_plus[6:]):
            np.testing.assert_array_equal(
                hi_n[rates], np.broadcast_to(want, rates.shape), err_msg=name
            )
            np.testing.assert_array_equal(
                lo_n[rates], -np.broadcast_to(want, rates.shape), err_msg=name
            )
        assert np.all(np.isinf(lo_n[ix.dq[:, :6]])) and np.all(np.isinf(hi_n[ix.dq_plus[:6]])), name
    big = np.asarray(d.bounds(SPEC.replace(torque_limit=200.0).params())[1])
    np.testing.assert_allclose(big[idx.u], 87.5)  # capped by the actuators
    # ``base_height`` bounds the base's z at every node and nothing else, also traced (one program
    # for every bound); either end may be left open
    for name, nlp in nlps.items():
        ix = nlp.layout.index
        plain = [np.asarray(b) for b in nlp.bounds(SPEC.params())]
        for lo_h, hi_h in ((0.2, 0.25), (None, 0.3), (0.35, None)):
            p = SPEC.replace(base_height_min=lo_h, base_height_max=hi_h).params()
            got = [np.asarray(b) for b in jax.jit(nlp.bounds)(p)]
            for b, want, open_end in ((got[0], lo_h, -np.inf), (got[1], hi_h, np.inf)):
                np.testing.assert_array_equal(
                    b[ix.q[:, 2]], open_end if want is None else want, err_msg=name
                )
            for b, b0 in zip(got, plain):
                rest = np.ones(b.shape, bool)
                rest[ix.q[:, 2]] = False
                np.testing.assert_array_equal(b[rest], b0[rest], err_msg=name)


def test_standing_pose_and_initial_guess(robot, nlps, blocks):
    q = standing_pose(robot, nlps["decomposed"].reach)
    from qdz.robot.reference import c_terms as ct

    toes = ct(robot.quad, q, np.zeros(18))["p"]
    np.testing.assert_allclose(toes[:, 2], 0.0, atol=1e-9)
    assert np.all(q[8::3] > 0), "knees bent inside their range"
    for name, nlp in nlps.items():
        p = SPEC.params()
        z = nlp.layout.ravel(initial_guess(nlp, p))
        lo, hi = nlp.bounds(p)
        assert np.all(np.isfinite(np.asarray(z)))
        assert np.all(np.asarray(z) >= np.asarray(lo)) and np.all(
            np.asarray(z) <= np.asarray(hi)
        ), name
        e = jax.device_get(blocks[name][0](z, p))
        # the joint trajectory is the Bezier polynomial itself, and q'+ is chosen periodic
        for block in ("virtual_acceleration", "initial_virtual", "periodic_dq", "origin"):
            assert np.max(np.abs(e[block])) < 1e-10, (name, block)
