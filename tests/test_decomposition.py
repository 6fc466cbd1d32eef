"""Proposition 1, the decomposed dynamics (3)-(7) and impact (19), Example 1, mirror and
relabeling."""

from __future__ import annotations

import jax
import mujoco
import numpy as np
import pytest
from conftest import N_STATES

import qdz
from qdz.robot import decomposition as dc
from qdz.robot import dynamics as dyn
from qdz.robot.model import masked_submodel
from qdz.robot.reference import MJX_VS_C_RTOL, RECOMPOSE_RTOL, SOLVE_RTOL, c_terms, rel_err


@pytest.mark.parametrize("key", ["D", "H", "p", "J", "Jdot_dq"])
def test_proposition_1_bipeds_recompose_the_quadruped(evaluated, key):
    full = getattr(evaluated["terms"], key)
    recomposed = getattr(evaluated["recomposed"], key)
    for i in range(N_STATES):
        err = rel_err(recomposed[i], full[i])
        assert err <= RECOMPOSE_RTOL, f"Proposition 1, {key} at state {i}: rel err {err:.2e}"


def test_biped_masses(robot):
    trunk = robot.quad.mj_model.body(robot.config.trunk).id
    m_trunk = robot.quad.mj_model.body_mass[trunk]
    for which in ("front", "rear"):
        m = robot.biped(which).mj_model
        assert m.nq == 12 and m.nu == 6 and len(robot.biped(which).points) == 2
        np.testing.assert_allclose(
            m.body_mass[m.body(robot.config.trunk).id], m_trunk / 2, rtol=1e-15
        )
    total = robot.front.mj_model.body_subtreemass[0] + robot.rear.mj_model.body_subtreemass[0]
    np.testing.assert_allclose(
        total, robot.mass, rtol=1e-15, err_msg="biped masses sum to the quadruped's"
    )
    np.testing.assert_allclose(robot.mass, 26.3, rtol=1e-12, err_msg="Vision 60 is 26.3 kg")


def test_decomposed_dynamics_equal_full_dynamics(evaluated):
    """OL-Dyn (3)-(7) solved for both bipeds with lambda_c gives eq. (1)'s accelerations and
    forces."""
    ddq, lam = evaluated["full"]
    ddq_d, lam_d, _ = evaluated["decomposed"]
    for i in range(N_STATES):
        assert rel_err(ddq_d[i], ddq[i]) <= SOLVE_RTOL, f"accelerations at state {i}"
        assert rel_err(lam_d[i], lam[i]) <= SOLVE_RTOL, f"toe forces at state {i}"


def test_connection_residual_is_the_quadruped_base_equation(robot, states, evaluated):
    """h_c (8) at eq. (1)'s solution vanishes: the bipeds' base rows sum to the quadruped's."""
    q, dq, u = states
    ddq, lam = evaluated["full"]
    bt = evaluated["biped"]
    for i in range(N_STATES):
        bti = jax.tree.map(lambda x: x[i], bt)
        af, ar = dc.split(robot, ddq[i])
        uf, ur = dc.split(robot, np.r_[np.zeros(6), u[i]])
        hc = dc.connection_residual(
            robot, bti, af, ar, uf[6:], ur[6:], lam[i][1:2], lam[i][0:1], [1], [0]
        )
        scale = np.abs(bti.front.D[:6] @ af).max() + np.abs(bti.front.H[:6]).max()
        assert np.abs(hc).max() <= SOLVE_RTOL * scale, f"h_c at state {i}: {hc}"


def test_decomposed_impact_equals_full_impact(evaluated):
    dq_plus, Lam = evaluated["impact"]
    dq_plus_d, Lam_d, _ = evaluated["decomposed_impact"]
    for i in range(N_STATES):
        assert rel_err(dq_plus_d[i], dq_plus[i]) <= SOLVE_RTOL, f"post-impact velocity at state {i}"
        assert rel_err(Lam_d[i], Lam[i]) <= SOLVE_RTOL, f"impulses at state {i}"


def test_symmetric_impact_residual_eq20_at_its_own_solution(robot, states):
    """eq. (20) is eq. (19) on the symmetric manifold: at a symmetric pre-impact state, its least-
    squares solution leaves a residual only as large as the asymmetry of the exact solution of
    (19), and the exact (19) solution, mapped, zeroes it whenever that solution is symmetric."""
    q, dq, _ = states
    A = robot.ansatz
    qf, dqf = dc.split(robot, q[0])[0], dc.split(robot, dq[0])[0]
    q_sym = np.zeros(18)
    q_sym[robot.front_coords] = qf
    q_sym[robot.rear_coords] = A @ qf
    dq_sym = np.zeros(18)
    dq_sym[robot.front_coords] = dqf
    dq_sym[robot.rear_coords] = A @ dqf
    dq_plus, Lam, Lam_c = jax.jit(lambda a, b: dc.decomposed_impact(robot, a, b))(q_sym, dq_sym)
    vf, vr = dc.split(robot, np.asarray(dq_plus))
    r = jax.jit(lambda *a: dc.symmetric_impact_residual(robot, *a))(
        qf, dqf, vf, Lam[0], Lam[1], Lam_c
    )
    # Rows 0-15 (front EOM and toe 0) do not involve the rear velocities: exact there.
    assert np.abs(r[:15]).max() <= SOLVE_RTOL * max(1.0, np.abs(Lam).max()), (
        "front rows of eq. (20)"
    )
    # The rear rows measure how far (19)'s solution is from q_r'+ = A q_f'+.
    asym = np.abs(vr - A @ vf).max()
    D_r = c_terms(robot.rear, A @ qf, A @ dqf)["D"]
    assert np.abs(r[15:]).max() <= (np.abs(D_r).max() * 12 + 1.0) * asym + SOLVE_RTOL


def test_relabeling_is_an_involution_and_mirrors_the_toes(robot, states, evaluated):
    np.testing.assert_array_equal(robot.relabel @ robot.relabel, np.eye(18), err_msg="R R = I")
    np.testing.assert_array_equal(robot.joint_relabel, robot.relabel[6:, 6:])
    p = evaluated["terms"].p
    reflect = np.array([1.0, -1.0, 1.0])
    for i in range(N_STATES):
        err = rel_err(evaluated["relabeled_toes"][i][[2, 3, 0, 1]], p[i] * reflect)
        assert err <= MJX_VS_C_RTOL, (
            f"toes of R q are the mirror images of the toes of q (state {i})"
        )


def test_mirror_map_is_derived_from_the_model(robot, states):
    """S: hip roll flips sign, hip pitch and knee keep theirs (Vision 60's hip-roll axes are +x),
    and mirrored joint angles give mirrored toe positions in the trunk frame (C engine)."""
    np.testing.assert_array_equal(robot.mirror, [-1.0, 1.0, 1.0])
    q, _, _ = states
    m = robot.quad.mj_model
    d = mujoco.MjData(m)
    for i in range(N_STATES):
        qa = np.zeros(18)
        qa[6:] = q[i][6:]
        qb = np.zeros(18)
        for left, right in ((0, 2), (1, 3)):
            qb[robot.leg_slice(right)] = robot.mirror * qa[robot.leg_slice(left)]
            qb[robot.leg_slice(left)] = robot.mirror * qa[robot.leg_slice(right)]
        toes = []
        for qq in (qa, qb):
            d.qpos[:] = robot.quad.to_qpos(qq)
            mujoco.mj_kinematics(m, d)
            toes.append(d.site_xpos[robot.quad.point_sites].copy())
        np.testing.assert_allclose(
            toes[1][[2, 3, 0, 1]],
            toes[0] * [1, -1, 1],
            atol=1e-14,
            err_msg=f"mirrored joints, state {i}",
        )


def test_dynamics_are_symmetric_under_relabeling(robot, states, evaluated):
    """D(R q) = R D(q) R and H(R q, R q') = R H(q, q'): the robot is left/right symmetric."""
    q, dq, _ = states
    R = robot.relabel
    for i in range(3):
        ref = c_terms(robot.quad, R @ q[i], R @ dq[i])
        D, H = evaluated["terms"].D[i], evaluated["terms"].H[i]
        assert rel_err(R @ D @ R, ref["D"]) <= MJX_VS_C_RTOL, f"D symmetric, state {i}"
        assert rel_err(R @ H, ref["H"]) <= MJX_VS_C_RTOL, f"H symmetric, state {i}"


# ---------------------------------------------------------------------------------------------
# Example 1 (Fig. 4): two inverted pendulums on one cart of mass 2M.

CART_M, PEND_M, PEND_L, PEND_I, G = 1.7, 0.45, 0.6, 1e-3, 9.81
CART_XML = f"""
<mujoco model="two carts">
  <option gravity="0 0 -{G}"/>
  <worldbody>
    <body name="cart">
      <joint name="x" type="slide" axis="1 0 0"/>
      <inertial pos="0 0 0" mass="{2 * CART_M}" diaginertia="0.1 0.1 0.1"/>
      <body name="front" pos="0.4 0 0">
        <joint name="theta_f" type="hinge" axis="0 -1 0"/>
        <inertial pos="0 0 {PEND_L}" mass="{PEND_M}" diaginertia="{PEND_I} {PEND_I} {PEND_I}"/>
      </body>
      <body name="rear" pos="-0.4 0 0">
        <joint name="theta_r" type="hinge" axis="0 -1 0"/>
        <inertial pos="0 0 {PEND_L}" mass="{PEND_M}" diaginertia="{PEND_I} {PEND_I} {PEND_I}"/>
      </body>
    </body>
  </worldbody>
  <actuator><motor joint="theta_f"/><motor joint="theta_r"/></actuator>
</mujoco>
"""


@pytest.fixture(scope="module")
def carts():
    spec = mujoco.MjSpec.from_string(CART_XML)
    full = spec.compile()

    def mech(name, model, coords):
        return qdz.Mechanism.from_model(name, model, coords, 1, [], coords[1:])

    halves = {
        w: mech(w, masked_submodel(spec, full, "cart", [w]), ["x", f"theta_{w[0]}"])
        for w in ("front", "rear")
    }
    return mech("full", full, ["x", "theta_f", "theta_r"]), halves


def test_example1_half_dynamics_are_the_paper_cart_pendulum(carts):
    _, halves = carts
    rng = np.random.default_rng(1)
    for _ in range(10):
        th, dth = rng.uniform(-1.2, 1.2), rng.uniform(-3, 3)
        D, H = jax.jit(lambda a, b: dyn.inertia_and_bias(halves["front"], a, b))(
            np.array([0.3, th]), np.array([0.5, dth])
        )
        D_ref = np.array(
            [
                [CART_M + PEND_M, -PEND_M * PEND_L * np.cos(th)],
                [-PEND_M * PEND_L * np.cos(th), PEND_M * PEND_L**2 + PEND_I],
            ]
        )
        H_ref = np.array([PEND_M * PEND_L * dth**2 * np.sin(th), -PEND_M * G * PEND_L * np.sin(th)])
        np.testing.assert_allclose(D, D_ref, rtol=1e-13, atol=1e-13, err_msg="half-cart D")
        np.testing.assert_allclose(
            H, H_ref, rtol=1e-13, atol=1e-13, err_msg="half-cart H (note theta-dot squared)"
        )


def test_example1_symmetric_pendulums_leave_the_cart_still(carts):
    """With theta_r = -theta_f the cart needs no force, and lambda_c is the closed form
    m l cos(theta_f) theta_f'' - m l theta_f'^2 sin(theta_f) (the paper prints theta_f'
    unsquared)."""
    full, halves = carts
    f_full = jax.jit(lambda a, b: dyn.inertia_and_bias(full, a, b))
    f_half = jax.jit(lambda a, b: dyn.inertia_and_bias(halves["front"], a, b))
    r_half = jax.jit(lambda a, b: dyn.inertia_and_bias(halves["rear"], a, b))
    rng = np.random.default_rng(2)
    for _ in range(10):
        th, dth, ddth, x, dx = (
            rng.uniform(-1.2, 1.2),
            rng.uniform(-3, 3),
            rng.uniform(-10, 10),
            0.2,
            0.7,
        )
        q, dq, ddq = np.array([x, th, -th]), np.array([dx, dth, -dth]), np.array([0.0, ddth, -ddth])
        D, H = f_full(q, dq)
        tau = np.asarray(D @ ddq + H)
        assert abs(tau[0]) <= 1e-12 * (1 + np.abs(tau).max()), (
            "the cart is not pushed: x'' = 0 is consistent"
        )
        Df, Hf = f_half(q[:2], dq[:2])
        Dr, Hr = r_half(q[[0, 2]], dq[[0, 2]])
        lam_c = -(Df[0] @ ddq[:2] + Hf[0])  # front base row: D_f q_f'' + H_f = -lambda_c
        closed = PEND_M * PEND_L * np.cos(th) * ddth - PEND_M * PEND_L * dth**2 * np.sin(th)
        np.testing.assert_allclose(
            lam_c, closed, rtol=1e-12, atol=1e-12, err_msg="lambda_c closed form"
        )
        np.testing.assert_allclose(
            Dr[0] @ ddq[[0, 2]] + Hr[0],
            lam_c,
            rtol=1e-12,
            atol=1e-12,
            err_msg="rear base row: D_r q_r'' + H_r = +lambda_c",
        )
