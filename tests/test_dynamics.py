"""MJX dynamics against MuJoCo's C engine, derivatives against finite differences, eqs. (1), (2)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import N_STATES
from jax.test_util import check_grads

import qdz
from qdz.robot import dynamics as dyn
from qdz.robot.reference import MJX_VS_C_RTOL, SOLVE_RTOL, c_terms, rel_err

#: check_grads compares AD with central finite differences of step 1e-4 (its default eps in
#: float64); the truncation error of that scheme is O(eps^2 |f'''|) ~ 1e-8 relative for these
#: smooth trigonometric terms, so 1e-5 is a tight but safe bound.
GRAD_RTOL = 1e-5


@pytest.mark.parametrize("key", ["D", "H", "p", "J", "Jdot_dq"])
def test_quadruped_terms_match_mujoco_c(robot, states, evaluated, key):
    q, dq, _ = states
    mjx_val = getattr(evaluated["terms"], key)
    for i in range(N_STATES):
        ref = c_terms(robot.quad, q[i], dq[i])[key]
        err = rel_err(mjx_val[i], ref)
        assert err <= MJX_VS_C_RTOL, (
            f"quadruped {key} at state {i}: MJX vs MuJoCo C rel err {err:.2e}"
        )


@pytest.mark.parametrize("which", ["front", "rear"])
@pytest.mark.parametrize("key", ["D", "H", "p", "J", "Jdot_dq"])
def test_biped_terms_match_mujoco_c(robot, states, evaluated, which, key):
    q, dq, _ = states
    idx = getattr(robot, f"{which}_coords")
    mjx_val = getattr(getattr(evaluated["biped"], which), key)
    for i in range(N_STATES):
        ref = c_terms(robot.biped(which), q[i][idx], dq[i][idx])[key]
        err = rel_err(mjx_val[i], ref)
        assert err <= MJX_VS_C_RTOL, (
            f"{which} biped {key} at state {i}: MJX vs MuJoCo C rel err {err:.2e}"
        )


#: paired_terms against two terms calls: the same operations, batched over the two bipeds, so
#: round-off only (measured 0 to 6e-16 relative); 1e-13 leaves room for XLA fusing them otherwise.
PAIRED_RTOL = 1e-13


def test_paired_biped_terms_equal_two_calls(robot, states):
    """The decomposed NLP evaluates the front and rear bipeds in one batched MJX pass: they differ
    only in their hips' positions.  Each biped's terms from it equal its own call (which the test
    above checks against MuJoCo C); a pair of different trees is not batched."""
    assert dyn.pairable(robot.front, robot.rear)
    assert not dyn.pairable(robot.front, robot.quad)
    q, dq, _ = states
    fi, ri = robot.front_coords, robot.rear_coords
    paired = jax.jit(
        jax.vmap(lambda a, b, c, d: dyn.paired_terms(robot.front, robot.rear, a, b, c, d))
    )(q[:, fi], dq[:, fi], q[:, ri], dq[:, ri])
    alone = jax.jit(
        jax.vmap(lambda a, b, c, d: (dyn.terms(robot.front, a, b), dyn.terms(robot.rear, c, d)))
    )(q[:, fi], dq[:, fi], q[:, ri], dq[:, ri])
    for which, got, ref in zip(("front", "rear"), paired, alone):
        for key in ("D", "H", "p", "J", "Jdot_dq"):
            err = rel_err(getattr(got, key), getattr(ref, key))
            assert err <= PAIRED_RTOL, f"{which} {key}: paired vs alone rel err {err:.2e}"


def test_actuation_matrix(robot):
    B = robot.quad.B
    assert B.shape == (18, 12)
    np.testing.assert_array_equal(B[:6], 0.0, err_msg="the base is unactuated")
    np.testing.assert_array_equal(B[6:], np.eye(12), err_msg="u is in the paper's joint order")


def test_constrained_dynamics_satisfies_eq1_with_c_terms(robot, states, evaluated):
    """eq. (1) solved by qdz, checked with the C engine's D, H, J and J'q'."""
    q, dq, u = states
    ddq, lam = evaluated["full"]
    for i in range(N_STATES):
        ref = c_terms(robot.quad, q[i], dq[i])
        force = ref["D"] @ ddq[i] + ref["H"]
        rhs = robot.quad.B @ u[i] + ref["J"][1].T @ lam[i][0] + ref["J"][2].T @ lam[i][1]
        assert rel_err(force, rhs) <= SOLVE_RTOL, f"EOM residual of eq. (1) at state {i}"
        for k, toe in enumerate((1, 2)):
            acc = ref["J"][toe] @ ddq[i] + ref["Jdot_dq"][toe]
            scale = max(1.0, np.abs(ref["J"][toe] @ ddq[i]).max())
            assert np.abs(acc).max() / scale <= SOLVE_RTOL, (
                f"stance toe {toe} acceleration at state {i}"
            )


def test_impact_map(robot, states, evaluated):
    """eq. (2): impacting toes stop, and generalized momentum changes by J^T Lambda (C engine)."""
    q, dq, _ = states
    dq_plus, Lam = evaluated["impact"]
    for i in range(N_STATES):
        ref = c_terms(robot.quad, q[i], dq[i])
        for k, toe in enumerate((0, 3)):
            v = ref["J"][toe] @ dq_plus[i]
            assert np.abs(v).max() <= SOLVE_RTOL * max(1.0, np.abs(dq[i]).max()), (
                f"toe {toe} post-impact velocity {v} at state {i}"
            )
        jump = ref["D"] @ (dq_plus[i] - dq[i])
        impulse = ref["J"][0].T @ Lam[i][0] + ref["J"][3].T @ Lam[i][1]
        assert rel_err(jump, impulse) <= SOLVE_RTOL, f"momentum balance of eq. (2) at state {i}"
        # The base's linear momentum changes only through the toe impulses.
        np.testing.assert_allclose(
            jump[:3],
            Lam[i].sum(0),
            atol=SOLVE_RTOL * max(1.0, np.abs(jump).max()),
            err_msg=f"linear momentum balance at state {i}",
        )


def test_scalar_dynamics_gradient_matches_finite_differences(robot, states):
    """jax.test_util.check_grads on a scalar of D and H, forward and reverse mode, first order."""
    q, dq, _ = states
    w = jnp.linspace(-1.0, 1.0, 18)

    @jax.jit
    def scalar(q, dq):
        D, H = dyn.inertia_and_bias(robot.quad, q, dq)
        return 0.5 * dq @ D @ dq + w @ H

    check_grads(
        scalar,
        (jnp.asarray(q[0]), jnp.asarray(dq[0])),
        order=1,
        modes=("fwd", "rev"),
        atol=GRAD_RTOL,
        rtol=GRAD_RTOL,
    )


def test_passive_terms_and_armature(tmp_path, robot):
    """A robot with joint armature, damping and springs: D includes armature and H the passive
    forces, as in MuJoCo C (qdz must not assume a bare rigid-body model)."""

    spec = robot.spec.copy()
    for leg in robot.config.legs:
        for k, name in enumerate(leg.joints):
            j = spec.joint(name)
            j.armature = 0.01 * (k + 1)
            j.damping = [0.3 + 0.1 * k, 0.0, 0.0]
            j.stiffness = [2.0 + k, 0.0, 0.0]
            j.springref = 0.1 * k
    model = spec.compile()
    mech = qdz.Mechanism.from_model(
        "passive",
        model,
        robot.quad.coords,
        6,
        robot.quad.points,
        robot.quad.inputs,
        coord_joints=[model.joint(i).name for i in robot.quad.qpos_of],
    )
    rng = np.random.default_rng(7)
    q, dq = rng.uniform(-0.5, 0.5, 18), rng.uniform(-1, 1, 18)
    D, H = jax.jit(lambda a, b: dyn.inertia_and_bias(mech, a, b))(q, dq)
    ref = c_terms(mech, q, dq)
    assert rel_err(D, ref["D"]) <= MJX_VS_C_RTOL, "D with armature"
    assert rel_err(H, ref["H"]) <= MJX_VS_C_RTOL, "H with springs and dampers"
    assert np.abs(np.diag(D)[6:] - np.diag(c_terms(robot.quad, q, dq)["D"])[6:]).max() > 1e-3, (
        "armature must show in D"
    )


def test_float64_is_required():
    """Building dynamics without float64 is refused with a clear message."""
    import subprocess
    import sys

    code = (
        "import qdz, jax; r = qdz.load_robot({!r})\n"
        "try:\n    r.quad.mjx\nexcept RuntimeError as e:\n    print('refused:', e)\n"
    ).format(str(__import__("conftest").VISION60))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert "refused: qdz computes in float64" in out.stdout, out.stdout + out.stderr


def test_nonlinear_passive_terms_are_refused(robot):
    """MJX 3.17 ignores MuJoCo 4's polynomial damping terms: such a model is refused, not
    mis-modelled."""
    spec = robot.spec.copy()
    spec.joint(robot.joint_names[0]).damping = [0.5, 0.2, 0.0]
    model = spec.compile()
    with pytest.raises(qdz.InputError, match="dof_dampingpoly.*not supported"):
        qdz.Mechanism.from_model(
            "x",
            model,
            robot.quad.coords,
            6,
            robot.quad.points,
            robot.quad.inputs,
            coord_joints=[model.joint(i).name for i in robot.quad.qpos_of],
        )
