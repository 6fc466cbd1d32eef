"""The quadruped as two bipeds: Proposition 1, the connection wrench, eqs. (3)-(8), (19), (20).

The front biped owns legs 0 and 2, the rear biped legs 1 and 3; each is a masked sub-model of the
quadruped with half of the trunk's inertia (:func:`qdz.robot.model.masked_submodel`).  Their
coordinates are q_f = E_f q and q_r = E_r q (index arrays ``robot.front_coords`` and
``robot.rear_coords``): the shared base coordinates, then the biped's two legs.

The connection wrench lambda_c (6,) is a generalized force on the base coordinates: the front
biped feels -J_c^T lambda_c and the rear biped +J_c^T lambda_c, with J_c = [I_6, 0] (eqs. 3, 5).
The connection constraint (7), q_b,r'' = q_b,f'', is written with one set of base coordinates, as
in eq. (8): summing the two bipeds' base rows eliminates lambda_c.

Functions here take a :class:`~qdz.robot.model.Robot` and arrays, and are jit- and vmap-able.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from qdz.robot.dynamics import Terms, terms
from qdz.robot.model import FRONT_LEGS, REAR_LEGS, Robot

N_BASE = 6


@struct.dataclass
class BipedTerms:
    """Terms of both bipeds at one quadruped state.

    Attributes:
      front: :class:`~qdz.robot.dynamics.Terms` of the front biped (12 coordinates, toes 0 and 2).
      rear: :class:`~qdz.robot.dynamics.Terms` of the rear biped (12 coordinates, toes 1 and 3).
    """

    front: Terms
    rear: Terms


def split(robot: Robot, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Quadruped coordinates (..., 18) -> (front (..., 12), rear (..., 12))."""
    return x[..., robot.front_coords], x[..., robot.rear_coords]


def biped_terms(robot: Robot, q: jax.Array, dq: jax.Array) -> BipedTerms:
    """Both bipeds' terms at the quadruped state (q, dq), each (18,)."""
    qf, qr = split(robot, q)
    dqf, dqr = split(robot, dq)
    return BipedTerms(front=terms(robot.front, qf, dqf), rear=terms(robot.rear, qr, dqr))


def recompose(robot: Robot, bt: BipedTerms) -> Terms:
    """Proposition 1: D = sum_i E_i^T D_i E_i, H = sum_i E_i^T H_i, toe terms from the biped that
    owns the toe.  Returns quadruped :class:`~qdz.robot.dynamics.Terms` (toes in order 0..3)."""
    D = jnp.zeros((18, 18))
    H = jnp.zeros(18)
    J = jnp.zeros((4, 3, 18))
    p = jnp.zeros((4, 3))
    Jd = jnp.zeros((4, 3))
    for t, idx, legs in (
        (bt.front, robot.front_coords, FRONT_LEGS),
        (bt.rear, robot.rear_coords, REAR_LEGS),
    ):
        D = D.at[np.ix_(idx, idx)].add(t.D)
        H = H.at[idx].add(t.H)
        legs = np.array(legs)
        J = J.at[legs[:, None, None], np.arange(3)[None, :, None], idx[None, None, :]].set(t.J)
        p = p.at[legs].set(t.p)
        Jd = Jd.at[legs].set(t.Jdot_dq)
    return Terms(D=D, H=H, p=p, J=J, Jdot_dq=Jd)


def connection_matrix(n: int = 12, n_base: int = N_BASE) -> np.ndarray:
    """J_c (n_base, n) = [I, 0]: the connection wrench acts on the base coordinates."""
    return np.eye(n_base, n)


def biped_eom_residual(
    t: Terms, B: jax.Array, ddq, u, lam, lam_c, stance: Sequence[int], sign: float
):
    """Residual of one biped's equations of motion, eq. (3) (sign = -1, front) or eq. (5) (sign =
    +1, rear): D q'' + H - B u - J_s^T lambda - sign J_c^T lambda_c  (12,).

    ``lam`` is (len(stance), 3) on the biped's stance toes (indices into its own two toes)."""
    n = t.D.shape[0]
    r = t.D @ ddq + t.H - B @ u
    for k, s in enumerate(stance):
        r = r - t.J[s].T @ lam[k]
    return r - sign * connection_matrix(n, lam_c.shape[0]).T @ lam_c


def connection_residual(
    robot: Robot,
    bt: BipedTerms,
    ddq_f,
    ddq_r,
    u_f,
    u_r,
    lam_f,
    lam_r,
    stance_f: Sequence[int],
    stance_r: Sequence[int],
):
    """h_c of eq. (8) (6,): the sum of the two bipeds' base rows, in which lambda_c cancels.

    Both bipeds must use the same base accelerations (the connection constraint (7)); the result is
    then the quadruped's base-row equation."""
    zeros = jnp.zeros(N_BASE)
    rf = biped_eom_residual(
        bt.front, jnp.asarray(robot.front.B), ddq_f, u_f, lam_f, zeros, stance_f, -1.0
    )
    rr = biped_eom_residual(
        bt.rear, jnp.asarray(robot.rear.B), ddq_r, u_r, lam_r, zeros, stance_r, +1.0
    )
    return rf[:N_BASE] + rr[:N_BASE]


def _biped_stance(stance: Sequence[int]):
    """Quadruped stance toes -> (front toes, rear toes) as indices into each biped's toes."""
    f = [FRONT_LEGS.index(s) for s in stance if s in FRONT_LEGS]
    r = [REAR_LEGS.index(s) for s in stance if s in REAR_LEGS]
    return f, r


def _coupled_matrix(bt: BipedTerms, sf, sr):
    """The square matrix shared by OL-Dyn (3)-(7) and the impact (19).

    Unknown order: (ddq_f or dq_f+) 12, (ddq_r or dq_r+) 12, front toe forces 3 kf, rear toe
    forces 3 kr, connection wrench 6.  Row blocks: front EOM, front toe constraints, rear EOM,
    rear toe constraints, equal base rates (7)."""
    n, kf, kr = 12, 3 * len(sf), 3 * len(sr)
    Jf = bt.front.J[np.array(sf, int)].reshape(kf, n)
    Jr = bt.rear.J[np.array(sr, int)].reshape(kr, n)
    Jc = connection_matrix()
    Z = jnp.zeros
    return jnp.block(
        [
            [bt.front.D, Z((n, n)), -Jf.T, Z((n, kr)), Jc.T],
            [Jf, Z((kf, n)), Z((kf, kf)), Z((kf, kr)), Z((kf, 6))],
            [Z((n, n)), bt.rear.D, Z((n, kf)), -Jr.T, -Jc.T],
            [Z((kr, n)), Jr, Z((kr, kf)), Z((kr, kr)), Z((kr, 6))],
            [-Jc, Jc, Z((6, kf)), Z((6, kr)), Z((6, 6))],
        ]
    )


def _unpack(robot: Robot, sol, stance, sf, sr):
    """Split the coupled solution into quadruped rates (18,), toe forces in ``stance`` order and
    the connection wrench."""
    n, kf, kr = 12, 3 * len(sf), 3 * len(sr)
    vf, vr = sol[:n], sol[n : 2 * n]
    lam_f = sol[2 * n : 2 * n + kf].reshape(-1, 3)
    lam_r = sol[2 * n + kf : 2 * n + kf + kr].reshape(-1, 3)
    rates = (
        jnp.zeros(18).at[robot.front_coords].set(vf).at[robot.rear_coords[N_BASE:]].set(vr[N_BASE:])
    )
    return rates, _merge(stance, sf, sr, lam_f, lam_r), sol[2 * n + kf + kr :]


def decomposed_dynamics(robot: Robot, q, dq, u, stance: Sequence[int] = (1, 2)):
    """Solve the open-loop decomposed dynamics (OL-Dyn), eqs. (3)-(7), for a quadruped state.

    Unknowns: q_f'', q_r'' (12 each), the stance forces of each biped, and lambda_c (6); equations:
    (3), the front stance constraints (4), (5), the rear stance constraints (6), and (7),
    q_b,r'' = q_b,f''.  The system is square; by Proposition 1 its solution is that of eq. (1).

    Args:
      q, dq: (18,) quadruped state; u: (12,) joint torques in paper order.
      stance: static quadruped toe indices in stance.

    Returns:
      ddq (18,) assembled from the two bipeds, lam (len(stance), 3) in the order of ``stance``,
      lam_c (6,).
    """
    bt = biped_terms(robot, q, dq)
    uf, ur = split(robot, jnp.concatenate([jnp.zeros(6), u]))
    sf, sr = _biped_stance(stance)
    rhs = jnp.concatenate(
        [
            jnp.asarray(robot.front.B) @ uf[N_BASE:] - bt.front.H,
            -bt.front.Jdot_dq[np.array(sf, int)].reshape(-1),
            jnp.asarray(robot.rear.B) @ ur[N_BASE:] - bt.rear.H,
            -bt.rear.Jdot_dq[np.array(sr, int)].reshape(-1),
            jnp.zeros(6),
        ]
    )
    sol = jnp.linalg.solve(_coupled_matrix(bt, sf, sr), rhs)
    return _unpack(robot, sol, stance, sf, sr)


def _merge(stance, sf, sr, lam_f, lam_r):
    out, i, j = [], 0, 0
    for s in stance:
        if s in FRONT_LEGS:
            out.append(lam_f[i])
            i += 1
        else:
            out.append(lam_r[j])
            j += 1
    return jnp.stack(out) if out else jnp.zeros((0, 3))


def decomposed_impact(robot: Robot, q, dq_minus, impacting: Sequence[int] = (0, 3)):
    """Solve the decomposed impact map, eq. (19), for a quadruped state.

    Unknowns: q_f'+, q_r'+ (12 each), the impulses of each biped's impacting toes, Lambda_c (6);
    equations: D_f (q_f'+ - q_f'-) = J_f,I^T Lambda_f - J_c^T Lambda_c, J_f,I q_f'+ = 0, the same
    for the rear biped with +J_c^T Lambda_c, and J_c (q_r'+ - q_f'+) = 0.  Square; equal to eq. (2).

    Returns dq_plus (18,), Lambda (len(impacting), 3) in the order of ``impacting``, Lambda_c (6,).
    """
    bt = biped_terms(robot, q, dq_minus)
    dqf, dqr = split(robot, dq_minus)
    sf, sr = _biped_stance(impacting)
    rhs = jnp.concatenate(
        [
            bt.front.D @ dqf,
            jnp.zeros(3 * len(sf)),
            bt.rear.D @ dqr,
            jnp.zeros(3 * len(sr)),
            jnp.zeros(6),
        ]
    )
    sol = jnp.linalg.solve(_coupled_matrix(bt, sf, sr), rhs)
    return _unpack(robot, sol, impacting, sf, sr)


def symmetric_impact_residual(
    robot: Robot, q_f, dq_f_minus, dq_f_plus, Lambda_0, Lambda_3, Lambda_c
):
    """The decomposed impact on the symmetric-gait manifold, eq. (20), as a residual (30,).

    With q_r = A q_f and q_r'-/+ = A q_f'-/+ (eq. 13), eq. (19) becomes, for the impacting toes 0
    (front biped) and 3 (rear biped):

        D_f (q_f'+ - q_f'-) - J_f0^T Lambda_0 + J_c^T Lambda_c        (12)
        J_f0 q_f'+                                                    (3)
        D_r A (q_f'+ - q_f'-) - J_r3^T Lambda_3 - J_c^T Lambda_c      (12)
        J_r3 A q_f'+                                                  (3)

    30 equations in 24 unknowns: overdetermined, and kept whole as constraints (the paper's remark
    after eq. 20).  It vanishes exactly when the quadruped's impact maps the symmetric state to a
    symmetric one.
    """
    A = jnp.asarray(robot.ansatz)
    tf = terms(robot.front, q_f, dq_f_minus)
    tr = terms(robot.rear, A @ q_f, A @ dq_f_minus)
    return symmetric_impact_residual_from_terms(
        tf, tr, A, dq_f_minus, dq_f_plus, Lambda_0, Lambda_3, Lambda_c
    )


def symmetric_impact_residual_from_terms(
    tf: Terms, tr: Terms, A, dq_f_minus, dq_f_plus, Lambda_0, Lambda_3, Lambda_c
):
    """:func:`symmetric_impact_residual` from the front biped's terms at q_f and the rear biped's at
    A q_f (only D and J are used)."""
    Jc = connection_matrix()
    i0, i3 = FRONT_LEGS.index(0), REAR_LEGS.index(3)
    dv = dq_f_plus - dq_f_minus
    return jnp.concatenate(
        [
            tf.D @ dv - tf.J[i0].T @ Lambda_0 + Jc.T @ Lambda_c,
            tf.J[i0] @ dq_f_plus,
            tr.D @ (A @ dv) - tr.J[i3].T @ Lambda_3 - Jc.T @ Lambda_c,
            tr.J[i3] @ (A @ dq_f_plus),
        ]
    )
