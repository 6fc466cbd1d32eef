"""Rigid-body terms and constrained dynamics in pure JAX on MJX (paper Sec. II-A).

Everything here is a pure function of arrays, jit- and vmap-able, in float64; the MuJoCo model is
data (the :class:`~qdz.robot.model.Mechanism`), not code.  Terms are in the mechanism's
coordinate order (for the quadruped: the paper's q, :mod:`qdz.robot.model`), whatever the MJCF's
joint order.  The contact points are the quadruped's foot-sphere centres (or bare toe sites):
:func:`qdz.robot.model.resolve_contact`.

The equations, with D the mass matrix, H the bias, B the actuation matrix and J the toe
Jacobians:

* constrained dynamics, eq. (1):  D q'' + H = B u + J_s^T lambda,   J_s q'' + J_s' q' = 0
* impact map, eq. (2):            D (q'+ - q'-) = J_I^T Lambda,      J_I q'+ = 0
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from qdz.robot._mjx import mjx
from qdz.robot.model import Mechanism


@struct.dataclass
class Terms:
    """The rigid-body terms of a mechanism at one state (n coordinates, k contact points).

    Attributes:
      D: (n, n) mass matrix, armature included.
      H: (n,) bias: Coriolis, centrifugal and gravity forces minus passive forces (joint springs
        and dampers), so that D q'' + H = B u + J^T lambda.
      p: (k, 3) world positions of the contact points (toe sites).
      J: (k, 3, n) translational Jacobians of the contact points, dp/dq.
      Jdot_dq: (k, 3) the velocity-product term J'(q, q') q'.
    """

    D: jax.Array
    H: jax.Array
    p: jax.Array
    J: jax.Array
    Jdot_dq: jax.Array


def _kinematics(mech: Mechanism, q: jax.Array, dq: jax.Array | None = None, model=None):
    m = mech.mjx if model is None else model
    d = mjx.make_data(m)
    qpos = jnp.zeros(m.nq, q.dtype).at[mech.qpos_of].set(q)
    d = d.replace(qpos=qpos)
    if dq is not None:
        d = d.replace(qvel=jnp.zeros(m.nv, dq.dtype).at[mech.qpos_of].set(dq))
    d = mjx.kinematics(m, d)
    return m, mjx.com_pos(m, d)


def points(mech: Mechanism, q: jax.Array) -> jax.Array:
    """(k, 3) world positions of the mechanism's contact points at q (n,)."""
    _, d = _kinematics(mech, q)
    return d.site_xpos[mech.point_sites]


def point_jacobians(mech: Mechanism, q: jax.Array) -> jax.Array:
    """(k, 3, n) translational Jacobians dp/dq of the contact points (MJX's ``jac``)."""
    m, d = _kinematics(mech, q)
    return _jacobians(mech, m, d)


def _jacobians(mech, m, d):
    sites = mech.point_sites
    jacp = jax.vmap(lambda pt, body: mjx.jac(m, d, pt, body)[0])(
        d.site_xpos[sites], m.site_bodyid[sites]
    )
    return jnp.swapaxes(jacp, 1, 2)[..., mech.qpos_of]


@struct.dataclass
class PositionTerms:
    """The terms of a mechanism that depend on q alone, and MJX's data at q (after
    ``kinematics``, ``com_pos`` and ``crb``) from which :func:`velocity_terms` goes on.

    Attributes:
      D: (n, n) mass matrix, armature included.
      p: (k, 3) world positions of the contact points.
      J: (k, 3, n) translational Jacobians of the contact points.
      data: ``mjx.Data`` at q (qvel not yet set).
    """

    D: jax.Array
    p: jax.Array
    J: jax.Array
    data: object


def position_terms(mech: Mechanism, q: jax.Array, model=None) -> PositionTerms:
    """The q-dependent half of :func:`terms` (see there for ``model``): kinematics, the mass matrix
    and the contact points.  Split from the velocity half so that a forward-mode Jacobian over
    (q, q') can push only q's tangents through it (q' does not reach it): the gait NLP's node
    Jacobians (:meth:`qdz.gait.nlp.GaitNLP._node_jacobians`)."""
    m, d = _kinematics(mech, q, None, model)
    D, d = _inertia(mech, m, d)
    sites = mech.point_sites
    return PositionTerms(D=D, p=d.site_xpos[sites], J=_jacobians(mech, m, d), data=d)


def velocity_terms(mech: Mechanism, pt: PositionTerms, dq: jax.Array, model=None) -> Terms:
    """:func:`terms` at (q, dq) from the :func:`position_terms` ``pt`` at q (the same ``model``)."""
    m = mech.mjx if model is None else model
    d = pt.data.replace(qvel=jnp.zeros(m.nv, dq.dtype).at[mech.qpos_of].set(dq))
    H, d = _bias(mech, m, d)
    sites = mech.point_sites
    p = pt.p
    body = m.site_bodyid[sites]
    qvel = d.qvel
    support = jnp.asarray(_dof_support(mech))[body]  # (k, nv)
    acc = support @ (d.cdof_dot * qvel[:, None])  # (k, 6): angular, linear
    vel = d.cvel[body]
    r = p - d.subtree_com[m.body_rootid[body]]
    w = vel[:, :3]
    v_point = vel[:, 3:] + jnp.cross(w, r)
    Jdot_dq = acc[:, 3:] + jnp.cross(acc[:, :3], r) + jnp.cross(w, v_point)
    return Terms(D=pt.D, H=H, p=p, J=pt.J, Jdot_dq=Jdot_dq)


def terms(mech: Mechanism, q: jax.Array, dq: jax.Array, model=None) -> Terms:
    """All rigid-body terms of ``mech`` at (q, dq), each (n,) in the mechanism's coordinates
    (``model``: an MJX model to use instead of ``mech.mjx``, of the same tree; see
    :func:`paired_terms`): :func:`velocity_terms` of :func:`position_terms`.

    J'q' is the acceleration of each contact point at q'' = 0, computed from MJX's body
    velocities (``cvel``) and the dof velocity derivatives (``cdof_dot``) as MuJoCo's
    ``mj_objectAcceleration`` does: the body's com-based spatial bias acceleration
    a_b = sum over the dofs j supporting b of cdof_dot_j q'_j, moved to the point at offset r from
    the com of the body's root, plus the convective term w x v_point.  (A second-order forward-mode
    derivative of the point positions gives the same numbers, at several times the compile time.)
    """
    return velocity_terms(mech, position_terms(mech, q, model), dq, model)


def terms_shape(mech: Mechanism) -> Terms:
    """The shapes and dtypes of :func:`terms` of ``mech`` (``jax.ShapeDtypeStruct`` leaves), from
    the mechanism alone: no tracing of MJX."""
    n, k = len(mech.qpos_of), len(mech.point_sites)
    f = jnp.result_type(float)
    return Terms(
        D=jax.ShapeDtypeStruct((n, n), f),
        H=jax.ShapeDtypeStruct((n,), f),
        p=jax.ShapeDtypeStruct((k, 3), f),
        J=jax.ShapeDtypeStruct((k, 3, n), f),
        Jdot_dq=jax.ShapeDtypeStruct((k, 3), f),
    )


#: MJX model fields that may differ between two mechanisms :func:`paired_terms` evaluates
#: together: ``body_pos`` (batched), and fields the rigid-body terms do not read (compile-time
#: statistics, the constraint solver's and actuators' reference inertias, names).
_PAIRED_FREE = (
    "body_pos",
    "stat",
    "body_invweight0",
    "dof_invweight0",
    "dof_M0",
    "actuator_acc0",
    "names",
)


def pairable(a: Mechanism, b: Mechanism) -> bool:
    """Whether two mechanisms differ only in their bodies' positions (the Vision 60's front and
    rear bipeds: the same tree, the hips 0.65 m apart), so that :func:`paired_terms` can
    evaluate both in one batched MJX pass."""
    key = (id(a), id(b))
    if key not in _PAIRABLE:
        ok = (
            a.qpos_of.tolist() == b.qpos_of.tolist()
            and a.point_sites.tolist() == b.point_sites.tolist()
            and a.n_base == b.n_base
            and np.array_equal(_dof_support(a), _dof_support(b))
        )
        for f in dataclasses.fields(a.mjx):
            if not ok or f.name in _PAIRED_FREE:
                continue
            x, y = getattr(a.mjx, f.name), getattr(b.mjx, f.name)
            lx, tx = jax.tree.flatten(x)
            ly, ty = jax.tree.flatten(y)
            ok = tx == ty and all(
                np.shape(u) == np.shape(v) and np.array_equal(np.asarray(u), np.asarray(v))
                for u, v in zip(lx, ly)
            )
        _PAIRABLE[key] = (ok, a, b)  # the mechanisms kept alive so that their ids stay theirs
    return _PAIRABLE[key][0]


_PAIRABLE: dict = {}


def paired_terms(a: Mechanism, b: Mechanism, qa, dqa, qb, dqb, fields=None) -> tuple[Terms, Terms]:
    """(terms(a, qa, dqa), terms(b, qb, dqb)), as one MJX evaluation vmapped over the two when
    :func:`pairable` (the same numbers to round-off, with half the operations in the program:
    on the CPU, where a gait iteration is bounded by the count of small operations rather than
    by arithmetic, that is most of the two calls' cost), else as two calls.  ``fields``: None,
    or (a's, b's) MJX model fields to use instead of the mechanisms' own (traced robot
    parameters, :func:`qdz.robot.params.fields_of`)."""
    pts = paired_position_terms(a, b, qa, qb, fields)
    return paired_velocity_terms(a, b, pts, dqa, dqb, fields)


def paired_position_terms(a: Mechanism, b: Mechanism, qa, qb, fields=None):
    """(position_terms(a, qa), position_terms(b, qb)), batched over the two when :func:`pairable`
    (then one :class:`PositionTerms` with a leading axis of 2), else a tuple."""
    if not pairable(a, b):
        ma, mb = _models(a, b, fields)
        return position_terms(a, qa, ma), position_terms(b, qb, mb)
    m = a.mjx
    return jax.vmap(lambda f, q: position_terms(a, q, m.replace(**f)))(
        _paired_fields(a, b, fields), jnp.stack([qa, qb])
    )


def paired_velocity_terms(
    a: Mechanism, b: Mechanism, pts, dqa, dqb, fields=None
) -> tuple[Terms, Terms]:
    """(terms(a, qa, dqa), terms(b, qb, dqb)) from :func:`paired_position_terms` ``pts`` (the
    same ``fields``)."""
    if not pairable(a, b):
        ma, mb = _models(a, b, fields)
        return velocity_terms(a, pts[0], dqa, ma), velocity_terms(b, pts[1], dqb, mb)
    m = a.mjx
    t = jax.vmap(lambda f, pt, dq: velocity_terms(a, pt, dq, m.replace(**f)))(
        _paired_fields(a, b, fields), pts, jnp.stack([dqa, dqb])
    )
    return jax.tree.map(lambda x: x[0], t), jax.tree.map(lambda x: x[1], t)


def _models(a: Mechanism, b: Mechanism, fields):
    """The two mechanisms' MJX models, with ``fields`` (see :func:`paired_terms`) if given."""
    if fields is None:
        return None, None
    return a.mjx.replace(**fields[0]), b.mjx.replace(**fields[1])


def _paired_fields(a: Mechanism, b: Mechanism, fields) -> dict:
    """The fields in which the two mechanisms' models differ, each stacked (2, ...): their
    ``body_pos`` (the one such field of the mechanisms themselves), or every field of
    ``fields``."""
    if fields is None:
        fields = ({"body_pos": a.mjx.body_pos}, {"body_pos": b.mjx.body_pos})
    return {k: jnp.stack([jnp.asarray(fields[0][k]), jnp.asarray(fields[1][k])]) for k in fields[0]}


def _dof_support(mech: Mechanism) -> np.ndarray:
    """(nbody, nv) 0/1: dof j moves body b (j's body is b or one of its ancestors)."""
    m = mech.mj_model
    out = np.zeros((m.nbody, m.nv))
    for b in range(m.nbody):
        a = b
        while a > 0:
            out[b, m.dof_bodyid == a] = 1.0
            a = m.body_parentid[a]
    return out


def inertia_and_bias(mech: Mechanism, q: jax.Array, dq: jax.Array) -> tuple[jax.Array, jax.Array]:
    """D(q) (n, n) and H(q, dq) (n,) alone (see :class:`Terms`)."""
    m, d = _kinematics(mech, q, dq)
    D, d = _inertia(mech, m, d)
    return D, _bias(mech, m, d)[0]


def _inertia(mech, m, d):
    d = mjx.crb(m, d)
    idx = mech.qpos_of
    return mjx.full_m(m, d)[idx][:, idx], d


def _bias(mech, m, d):
    d = mjx.com_vel(m, d)
    d = mjx.passive(m, d)
    d = mjx.rne(m, d)
    return (d.qfrc_bias - d.qfrc_passive)[mech.qpos_of], d


def _stack(t: Terms, contacts: Sequence[int]):
    c = list(contacts)
    return t.J[jnp.array(c, int)].reshape(3 * len(c), -1), t.Jdot_dq[jnp.array(c, int)].reshape(-1)


def constrained_dynamics(mech: Mechanism, q, dq, u, contacts: Sequence[int]):
    """Solve eq. (1) for the accelerations and contact forces.

    Args:
      mech: the mechanism.
      q, dq: (n,) state.
      u: (m,) joint torques.
      contacts: static indices of the contact points in stance (e.g. toes (1, 2) of the step).

    Returns:
      ddq (n,), lam (len(contacts), 3): world-frame contact forces on the stance toes.
    """
    t = terms(mech, q, dq)
    return constrained_dynamics_from_terms(t, jnp.asarray(mech.B) @ u, contacts)


def constrained_dynamics_from_terms(t: Terms, tau, contacts: Sequence[int]):
    """eq. (1) from precomputed :class:`Terms` and generalized actuation forces tau = B u (n,)."""
    n = t.D.shape[0]
    Js, bias = _stack(t, contacts)
    k = Js.shape[0]
    K = jnp.block([[t.D, -Js.T], [Js, jnp.zeros((k, k))]])
    sol = jnp.linalg.solve(K, jnp.concatenate([tau - t.H, -bias]))
    return sol[:n], sol[n:].reshape(len(contacts), 3)


def impact_map(mech: Mechanism, q, dq_minus, impacting: Sequence[int]):
    """Solve the perfectly inelastic impact, eq. (2).

    Returns dq_plus (n,) and the impulses Lambda (len(impacting), 3) on the impacting toes, so
    that D (dq_plus - dq_minus) = J_I^T Lambda and J_I dq_plus = 0.
    """
    t = terms(mech, q, dq_minus)
    n = t.D.shape[0]
    JI, _ = _stack(t, impacting)
    k = JI.shape[0]
    K = jnp.block([[t.D, -JI.T], [JI, jnp.zeros((k, k))]])
    sol = jnp.linalg.solve(K, jnp.concatenate([t.D @ dq_minus, jnp.zeros(k)]))
    return sol[:n], sol[n:].reshape(len(impacting), 3)
