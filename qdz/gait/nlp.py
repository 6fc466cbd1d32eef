"""The HZD gait NLP of eq. (21): decomposed front biped or full-body quadruped.

One step of duration T (toes 1 and 2 in stance, toes 0 and 3 swinging and striking at t = T) is
transcribed by Hermite–Simpson collocation on K = 2N + 1 nodes (:mod:`qdz.gait.collocation`), with
Bezier virtual constraints (:mod:`qdz.gait.bezier`).  Two formulations share everything but the
model:

* ``decomposed`` (the paper's method): the decision trajectory is the front biped's q_f (12,);
  the rear biped follows the symmetric-gait ansatz q_r = A q_f (eqs. 12-13).  Both bipeds'
  equations (14) and (5) are imposed, coupled by the connection wrench lambda_c, and the impact is
  the overdetermined eq. (20).  A solution is an exact solution of the full quadruped's dynamics.
* ``full`` (the paper's baseline, its ref. [22]): q (18,) of the whole quadruped with its own EOM
  (1) and impact (2); 12 Bezier outputs.

Decision variables are the named fields of :class:`Variables`; :class:`Layout` maps them to and
from the flat vector z the solver sees, and gives each field's indices in z (so no index
arithmetic is written by hand).  Constraints are named blocks (:attr:`GaitNLP.eq_names`,
:attr:`GaitNLP.ineq_names`) so that a report can say which constraint is violated at which node.

Constraints (eq. 21, FROST's formulation), with s_j = j / (K - 1) the phase of node j:

equalities (residual = 0)
  ``dynamics``              every node: eq. (14) and (5) (decomposed, 24 rows) or (1) (full, 18),
                            divided by the robot's weight m g (the force scale)
  ``stance_acceleration``   every node: J q'' + J' q' = 0 for stance toes 1, 2 (eqs. 16-17), m/s^2
  ``virtual_acceleration``  every node: y'' = theta'' - B''(s) / T^2 = 0 (eq. 15), rad/s^2
  ``defect_q_*``, ``defect_dq_*``  every interval: Hermite–Simpson integration and interpolation
                            defects of (q, q') and of (q', q'')
  (FROST also imposes the stance toes' height and velocity at node 0.  Here they are implied,
  exactly, by ``impact_height``, the impact's zero post-impact velocity of toes 0 and 3, and the
  periodicity, since R maps toes 0 and 3 onto toes 2 and 1: kept, they made 8 equality rows
  linearly dependent (LICQ failed), and both qdz's solver and IPOPT stalled short of stationarity;
  without them qdz's solver converges.  Their values remain in :meth:`GaitNLP.diagnostics`.)
  ``initial_virtual``       node 0: y = 0 and y' = 0
  ``impact_height``         node K-1: swing toes 0, 3 on the ground
  ``impact``                node K-1: eq. (20) (decomposed, 30 rows) or (2) (full, 24); momentum
                            rows divided by the momentum scale m sqrt(g l) (l: the leg's reach)
  ``periodic_q``            R q(T) - v T e_x = q(0)   (R: the relabeling, v: the forward speed)
  ``periodic_dq``           R q'+ = q'(0)
  ``origin``                x(0) = 0 (the problem is invariant to a shift in x)

inequalities (g <= 0)
  ``friction``              every node: |lambda_x|, |lambda_y| <= mu lambda_z for the stance toes
  ``swing_height``          interior nodes 1..K-2: swing-toe height >= 0 (node 0 is on the ground
                            by periodicity, node K-1 by ``impact_height``)
  ``clearance``             mid-step node N: clearance_min <= swing-toe height <= clearance_max
  ``impact_friction``       impulses Lambda_0, Lambda_3 inside the friction pyramid
  ``liftoff_velocity``      post-impact vertical velocity of the lifting toes 1, 2 >= 0
  ``stance_width``          node 0: |y| of stance toes 1 (left, y > 0) and 2 (right) >= the spec's
                            stance_width (world frame: y = 0 is the line the relabeling mirrors
                            about).  One row per toe, at node 0 only: the stance toes do not move
                            during the step, so a row at every node would repeat it K times

bounds: joint limits and the joints' speed limits |theta'| at every node and after the impact (the
robot config's ``velocity_limits``; in the decomposed formulation both intersected with the rear
joints' limits mapped through A), |u| <= torque limit (the spec's, capped by the actuators'),
lambda_z >= 0, Lambda_z >= 0, T_min <= T <= T_max, and the spec's ``base_height`` bounds on the
base's height z at every node (none by default).

cost: sum over nodes of ||q_b' - v e_x||^2, the base velocity (eq. 21) measured from the gait's
mean velocity v e_x (v: the spec's speed), as the least-squares residual sqrt(2) (q_b' - v e_x)
(the solver minimizes 0.5 ||r||^2).  For the stepping gaits (v = 0) this is eq. (21) itself.
For a moving gait eq. (21) as written, sum_j ||q_b'^j||^2 = sum_j ||q_b'^j - v e_x||^2
+ 2 v sum_j (x'^j - v) + K v^2, has a term linear in how far the node velocities fall below the
mean: with x(T) - x(0) = v T fixed by periodicity, a base that moves fast at the interval
midpoints and slowly at the shared nodes lowers it (Simpson's weights 1, 4, 1: at best to
(30^2 / 98) v^2 = 9.2 v^2 per step, against 11 v^2 for a steady base), as far as the torque,
friction and joint limits let it.  The amble's optima of eq. (21) sat on those bounds (qdz:
50 N m, friction use 1.0, hip roll at its limit, cost 1.29 below the 1.35 of a steady 0.35 m/s;
IPOPT: a 0.19 m crouch), which is neither the paper's "more static torso movement" (Sec. III)
nor a gait that walks.  Measured from the mean, the cost is zero for a steady torso and rewards
nothing else.

regularisers: the cost adds w_u sum_j ||u_j||^2 + w_s sum_j ||theta''_swing,j||^2
+ w_t sum_j ||lambda_xy,j||^2 (the spec's ``torque_weight``, ``swing_weight``,
``tangential_weight``: the joint torques, the joint accelerations of the swing legs 0 and 3, the
stance toes' tangential ground forces), as residual rows sqrt(2 w) times each.  Eq. (21) alone
is flat on a family of gaits: at gait 1 (K = 11) the active rows leave a 20-dimensional null
space and 17 of the reduced Hessian's eigenvalues are zero to round-off (within 5.3e-12 of
||H_L||_F = 16.4; :mod:`qdz.solver.implicit` measures it), and such a point has no derivative
with respect to the spec.  The family is (a) the internal force between the two stance toes,
one per node: lambda_1 = -lambda_2 along the line joining the toes with the connection wrench
carrying it between the bipeds and the stance legs' torques J^T lambda, which no trunk motion
sees (the redundantly actuated closed chain of two stance legs); and (b) the swing legs'
trajectory: Bezier coefficients and accelerations of the swing leg's joints with the trunk's
motion unchanged, the stance legs' torques taking up the swing leg's reaction.  The torque term
sees (b) only through the swing leg's small inertia (a unit null vector carries 1e-4 of its
squared norm in u), so it needs w_u ~ 1e-4 to lift the curvature above the flag and then
reshapes the gait (posture, trunk motion).  The tangential-force term sees (a) fully and costs
the gait nearly nothing (the internal force goes to 0 along the family); the swing-acceleration
term sees (b), but the swing accelerations are large and the optimum lowers them by crouching
(measured in docs/decisions.md#gait-uniqueness).  :mod:`qdz.gait.spec` gives the weights that
make the paper's gaits unique (``UNIQUENESS_WEIGHTS``) and their effect.

Jacobians are assembled node by node: ``jax.jacfwd`` of the per-node
constraint function, vmapped over the nodes, and of the small boundary functions, scattered into
the dense matrix through the layout's index arrays.  :meth:`GaitNLP.eq_jac` equals
``jax.jacfwd(nlp.eq)`` to round-off (tested).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import threading
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from qdz.gait import bezier
from qdz.gait.collocation import hermite_simpson_defects
from qdz.gait.spec import GaitParams, GaitSpec
from qdz.robot import params as robot_params
from qdz.robot.decomposition import biped_eom_residual, symmetric_impact_residual_from_terms
from qdz.robot.dynamics import (
    paired_position_terms,
    paired_velocity_terms,
    position_terms,
    terms_shape,
    velocity_terms,
)
from qdz.robot.model import FRONT_LEGS, REAR_LEGS, Robot
from qdz.solver import JacobianStructure, WarmStart

#: Toes in stance during the step, and the toes that swing and strike at t = T.
STANCE = (1, 2)
SWING = (0, 3)
#: The side of the centreline each stance toe stands on: +1 left (y > 0: toe 1, RL), -1 right
#: (toe 2, FR).
_LATERAL_SIDE = (1.0, -1.0)
#: The base's height coordinate z in q (the base coordinates are x, y, z, yaw, pitch, roll).
BASE_HEIGHT = 2
GRAVITY = 9.81
#: Constraint blocks in the order of the rows of :meth:`GaitNLP.eq` and :meth:`GaitNLP.ineq`.
NODE_EQ = ("dynamics", "stance_acceleration", "virtual_acceleration")
DEFECTS = (
    "defect_q_integration",
    "defect_q_interpolation",
    "defect_dq_integration",
    "defect_dq_interpolation",
)
BOUNDARY_EQ = ("initial_virtual", "impact_height", "impact", "periodic_q", "periodic_dq", "origin")
EQ_BLOCKS = NODE_EQ + DEFECTS + BOUNDARY_EQ
BOUNDARY_INEQ = ("impact_friction", "liftoff_velocity", "stance_width")
INEQ_BLOCKS = ("friction", "swing_height", "clearance") + BOUNDARY_INEQ


#: The node fields of :class:`Variables` (a value per node); the others are shared by the nodes.
NODE_FIELDS = ("q", "dq", "ddq", "u", "lam", "lam_c")
#: The fields of :class:`Variables` each node block and boundary block depends on (at its own
#: node for the node fields): the sparsity the solver's Gram is assembled in
#: (:meth:`GaitNLP._jacobian_structure`; a test checks it against dense Jacobians).
BLOCK_FIELDS = {
    "dynamics": NODE_FIELDS,
    "stance_acceleration": ("q", "dq", "ddq"),
    "virtual_acceleration": ("ddq", "alpha", "T"),
    "initial_virtual": ("q", "dq", "alpha", "T"),
    "impact_height": ("q",),
    "impact": ("q", "dq", "dq_plus", "Lambda", "Lambda_c"),
    "friction": ("lam",),
    "swing_height": ("q",),
    "clearance": ("q",),
    "impact_friction": ("Lambda",),
    "liftoff_velocity": ("q", "dq_plus"),
    "stance_width": ("q",),
}


# --------------------------------------------------------------------------------------------
# Decision variables and their layout
# --------------------------------------------------------------------------------------------
@struct.dataclass
class Variables:
    """The decision variables of one gait NLP (K nodes, n coordinates, n_out virtual outputs).

    Attributes:
      q, dq, ddq: (K, n) coordinates and their time derivatives at the nodes (n = 12 for the front
        biped, 18 for the quadruped).
      u: (K, 12) joint torques, paper order (legs 0, 1, 2, 3; decomposed: u_f for legs 0, 2 and
        u_r for legs 1, 3).
      lam: (K, 2, 3) world-frame ground forces on the stance toes 1 and 2.
      lam_c: (K, c) connection wrench (c = 6 decomposed, 0 full).
      alpha: (n_out, M + 1) Bezier coefficients of the virtual outputs (the joints of q).
      T: () step duration.
      dq_plus: (n,) post-impact velocity.
      Lambda: (2, 3) impact impulses on the striking toes 0 and 3.
      Lambda_c: (c,) connection impulse (decomposed only).
    """

    q: Any
    dq: Any
    ddq: Any
    u: Any
    lam: Any
    lam_c: Any
    alpha: Any
    T: Any
    dq_plus: Any
    Lambda: Any
    Lambda_c: Any


@struct.dataclass
class NodeVars:
    """The variables of one node (a slice of :class:`Variables` along K)."""

    q: Any
    dq: Any
    ddq: Any
    u: Any
    lam: Any
    lam_c: Any


def node_vars(v: Variables) -> NodeVars:
    return NodeVars(q=v.q, dq=v.dq, ddq=v.ddq, u=v.u, lam=v.lam, lam_c=v.lam_c)


@dataclasses.dataclass(frozen=True, eq=False)
class Layout:
    """Flat-vector layout of :class:`Variables`: ``ravel``/``unravel`` and the index of each entry.

    Attributes:
      shapes: a Variables of shape tuples.
      size: length of z.
      index: a Variables of int arrays: ``index.q[k]`` are the positions of q at node k in z.
    """

    shapes: Variables
    size: int
    index: Variables

    @classmethod
    def create(cls, n_nodes: int, n: int, n_out: int, degree: int, n_connection: int) -> Layout:
        K, c = n_nodes, n_connection
        shapes = Variables(
            q=(K, n),
            dq=(K, n),
            ddq=(K, n),
            u=(K, 12),
            lam=(K, 2, 3),
            lam_c=(K, c),
            alpha=(n_out, degree + 1),
            T=(),
            dq_plus=(n,),
            Lambda=(2, 3),
            Lambda_c=(c,),
        )
        leaves, treedef = jax.tree.flatten(shapes, is_leaf=lambda x: isinstance(x, tuple))
        sizes = [int(np.prod(s)) for s in leaves]
        offsets = np.concatenate([[0], np.cumsum(sizes)])
        index = jax.tree.unflatten(
            treedef,
            [np.arange(o, o + m).reshape(s) for o, m, s in zip(offsets[:-1], sizes, leaves)],
        )
        return cls(shapes=shapes, size=int(offsets[-1]), index=index)

    def unravel(self, z) -> Variables:
        """z (..., size) -> Variables (leading batch axes kept); numpy in, numpy out (no eager
        dispatch of ~25 small device programs when a solution is composed: ~1 s on a fresh CPU)."""
        z = z if isinstance(z, np.ndarray) else jnp.asarray(z)
        batch = z.shape[:-1]
        return jax.tree.map(
            lambda idx: z[..., idx.reshape(-1)].reshape(batch + idx.shape), self.index
        )

    def ravel(self, v: Variables):
        """Variables -> z (..., size); the inverse of :meth:`unravel`."""
        leaves = jax.tree.leaves(v)
        xp = bezier.array_namespace(*leaves)  # numpy in, numpy out (as unravel)
        idx = jax.tree.leaves(self.index)
        batch = np.shape(leaves[0])[: np.ndim(leaves[0]) - idx[0].ndim]
        return xp.concatenate([xp.reshape(a, batch + (-1,)) for a in leaves], axis=-1)

    def full(self, value: float, **fields) -> Variables:
        """A Variables filled with ``value`` except the given fields (broadcast to shape)."""
        return jax.tree.map(
            lambda s: np.full(s, value, float), self.shapes, is_leaf=lambda x: isinstance(x, tuple)
        ).replace(
            **{
                k: np.broadcast_to(np.asarray(v, float), getattr(self.shapes, k)).copy()
                for k, v in fields.items()
            }
        )


# --------------------------------------------------------------------------------------------
# The two models: decomposed front biped, full quadruped
# --------------------------------------------------------------------------------------------
#: The formulation inside :meth:`Formulation.shapes_only` on this thread (its attribute
#: ``formulation``).
_SHAPES_ONLY = threading.local()


class Formulation:
    """What the NLP needs from a model (see :class:`Decomposed` and :class:`Full`).

    A model is split in two: :meth:`terms`, the MJX rigid-body terms at (q, q') (the expensive part,
    evaluated once per node), and :meth:`algebra`, everything else at a node as cheap algebra on
    those terms.  The NLP differentiates through :meth:`terms` only along q and q'.

    Attributes:
      name: 'decomposed' or 'full'.
      n: coordinates of the decision trajectory.  n_connection: size of lambda_c (6 or 0).
      joints: (n_out,) indices of the virtual outputs (the joints) in q.
      compose_matrix: (18, n) C with q_quad = C q.
      relabel: (n, n) the relabeling R in the decision coordinates.
      dynamics_rows, impact_rows: residual sizes; impact_momentum: bool mask of the momentum rows.
    """

    name: str
    n: int
    n_connection: int

    def __init__(self, robot: Robot):
        self.robot = robot
        self.joints = np.arange(6, self.n)

    @property
    def n_out(self) -> int:
        return len(self.joints)

    def terms(self, q, dq, rp=None):
        """The rigid-body terms at (q, dq) (``rp``: the robot's traced parameters,
        :class:`qdz.robot.params.RobotParams`, or None for the robot's own values as constants):
        :meth:`velocity` of :meth:`position`, each through one
        ``jax.jit`` per formulation: MJX's Python is traced once per argument shape, and every
        other use in a program (the values, their Jacobians, under vmap, inside ``eval_shape``)
        transforms those jaxprs instead of tracing MJX again.  The gait solve uses the terms at
        six places, whose tracing, repeated, would be three quarters of the solver program's."""
        if getattr(_SHAPES_ONLY, "formulation", None) is self:
            return jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), self._terms_shape())
        return self._terms_jit(q, dq, rp)

    @functools.cached_property
    def _terms_jit(self):
        return jax.jit(lambda q, dq, rp: self.velocity(self.position(q, rp), dq, rp))

    def position(self, q, rp=None):
        """The terms' q-dependent half at q (:func:`qdz.robot.dynamics.position_terms`; a pytree
        that :meth:`velocity` takes), through one ``jax.jit``."""
        return self._position_jit(q, rp)

    def velocity(self, a, dq, rp=None):
        """The terms at (q, dq) from :meth:`position`'s ``a`` at q (the same ``rp``), through one
        ``jax.jit``."""
        return self._velocity_jit(a, dq, rp)

    @functools.cached_property
    def _position_jit(self):
        return jax.jit(self._position)

    @functools.cached_property
    def _velocity_jit(self):
        return jax.jit(self._velocity)

    @contextlib.contextmanager
    def shapes_only(self):
        """Within it :meth:`terms` gives zeros of the terms' shapes (:meth:`_terms_shape`), for
        ``jax.eval_shape`` of the constraints without tracing MJX (:attr:`GaitNLP.eq_shapes`).
        Only on the calling thread: another thread tracing a solver program meanwhile (a sweep's
        batches side by side) still gets the real terms."""
        before = getattr(_SHAPES_ONLY, "formulation", None)
        _SHAPES_ONLY.formulation = self
        try:
            yield
        finally:
            _SHAPES_ONLY.formulation = before

    def _position(self, q, rp):
        raise NotImplementedError

    def _velocity(self, a, dq, rp):
        raise NotImplementedError

    def _terms_shape(self):
        raise NotImplementedError

    def algebra(
        self, t, q, dq, ddq, u, lam, lam_c, dq_plus, Lambda, Lambda_c
    ) -> dict[str, jax.Array]:
        """At one node, from the terms t at (q, dq), unscaled:

        dynamics (dynamics_rows,): EOM residual (N, N m); toe_p, toe_vel (J dq), toe_acc
        (J ddq + J' dq), post_vel (J dq_plus): each (4, 3), toes 0..3; impact (impact_rows,):
        the impact residual with (q, dq) as the pre-impact state."""
        raise NotImplementedError

    def joint_bounds(self) -> np.ndarray:
        """(n_out, 2) bounds on the output joints."""
        return self._output_bounds(self.robot.joint_range)

    def joint_rate_bounds(self) -> np.ndarray:
        """(n_out, 2) bounds on the output joints' rates: the robot's speed limits, +-."""
        v = self.robot.velocity_limit
        return self._output_bounds(np.stack([-v, v], axis=1))

    def _output_bounds(self, rng: np.ndarray) -> np.ndarray:
        """(n_out, 2) bounds on the output joints from bounds (12, 2) on the quadruped's joints."""
        return np.array(rng, float)

    def compose_alpha(self, alpha):
        """(12, M + 1) quadruped Bezier coefficients from the formulation's ``alpha`` (NumPy for
        NumPy, else JAX)."""
        return bezier.array_namespace(alpha).asarray(self.compose_matrix[6:, 6:]) @ alpha


class Full(Formulation):
    """The quadruped's own 18-DOF dynamics (1) and impact (2): the paper's baseline."""

    name = "full"
    n = 18
    n_connection = 0

    def __init__(self, robot: Robot):
        super().__init__(robot)
        self.compose_matrix = np.eye(18)
        self.relabel = np.asarray(robot.relabel, float)
        self.dynamics_rows = 18
        self.impact_rows = 24
        self.impact_momentum = np.arange(24) < 18

    def _position(self, q, rp):
        quad = self.robot.quad
        return position_terms(quad, q, robot_params.model_of(quad, quad, rp))

    def _velocity(self, a, dq, rp):
        quad = self.robot.quad
        return velocity_terms(quad, a, dq, robot_params.model_of(quad, quad, rp))

    def _terms_shape(self):
        return terms_shape(self.robot.quad)

    def algebra(self, t, q, dq, ddq, u, lam, lam_c, dq_plus, Lambda, Lambda_c):
        r = t.D @ ddq + t.H - jnp.asarray(self.robot.quad.B) @ u
        for k, toe in enumerate(STANCE):
            r = r - t.J[toe].T @ lam[k]
        imp = t.D @ (dq_plus - dq)
        for k, toe in enumerate(SWING):
            imp = imp - t.J[toe].T @ Lambda[k]
        imp = jnp.concatenate([imp] + [t.J[toe] @ dq_plus for toe in SWING])
        return {
            "dynamics": r,
            "toe_p": t.p,
            "toe_vel": t.J @ dq,
            "toe_acc": t.J @ ddq + t.Jdot_dq,
            "post_vel": t.J @ dq_plus,
            "impact": imp,
        }


class Decomposed(Formulation):
    """The front biped with the rear biped on the symmetric-gait ansatz q_r = A q_f (eqs. 12-14).

    Per node, 24 dynamics rows: the front biped's eq. (14), D_f q_f'' + H_f - B_f u_f - J_f2^T
    lambda_2 + J_c^T lambda_c, and the rear biped's eq. (5) at (A q_f, A q_f', A q_f''),
    D_r q_r'' + H_r - B_r u_r - J_r1^T lambda_1 - J_c^T lambda_c (as in
    :func:`qdz.robot.decomposition.biped_eom_residual`).  Their base rows summed are h_c of eq. (8).
    The impact is eq. (20), 30 rows.
    """

    name = "decomposed"
    n = 12
    n_connection = 6

    def __init__(self, robot: Robot):
        super().__init__(robot)
        A = np.asarray(robot.ansatz, float)
        self.A = A
        C = np.zeros((18, 12))
        C[robot.front_coords, np.arange(12)] = 1.0
        C[robot.rear_coords[6:], :] = A[6:, :]
        self.compose_matrix = C
        # R_f = E_f R C: the next step's front-biped state from this step's.
        self.relabel = np.asarray(robot.relabel, float)[robot.front_coords] @ C
        self.dynamics_rows = 24
        self.impact_rows = 30
        self.impact_momentum = np.concatenate(
            [np.ones(12), np.zeros(3), np.ones(12), np.zeros(3)]
        ).astype(bool)
        self._uf = np.concatenate([np.arange(3 * leg, 3 * leg + 3) for leg in FRONT_LEGS])
        self._ur = np.concatenate([np.arange(3 * leg, 3 * leg + 3) for leg in REAR_LEGS])

    def _terms_shape(self):
        return terms_shape(self.robot.front), terms_shape(self.robot.rear)

    def _position(self, q, rp):
        # Both bipeds in one batched MJX pass (they differ only in where the hips sit).
        r = self.robot
        Aq = jnp.asarray(self.A) @ q
        return paired_position_terms(r.front, r.rear, q, Aq, self._fields(rp))

    def _velocity(self, a, dq, rp):
        r = self.robot
        Adq = jnp.asarray(self.A) @ dq
        return paired_velocity_terms(r.front, r.rear, a, dq, Adq, self._fields(rp))

    def _fields(self, rp):
        """The two bipeds' MJX fields at the quadruped's parameters rp (None: their own)."""
        if rp is None:
            return None
        r = self.robot
        return tuple(robot_params.fields_of(r.quad, m, rp) for m in (r.front, r.rear))

    def algebra(self, t, q, dq, ddq, u, lam, lam_c, dq_plus, Lambda, Lambda_c):
        A = jnp.asarray(self.A)
        r = self.robot
        tf, tr = t
        i2, i1 = FRONT_LEGS.index(2), REAR_LEGS.index(1)
        front = biped_eom_residual(
            tf, jnp.asarray(r.front.B), ddq, u[self._uf], lam[1:2], lam_c, (i2,), -1.0
        )
        rear = biped_eom_residual(
            tr, jnp.asarray(r.rear.B), A @ ddq, u[self._ur], lam[0:1], lam_c, (i1,), +1.0
        )
        order = lambda f, b: jnp.stack([f[0], b[0], f[1], b[1]])  # noqa: E731  (toes 0, 1, 2, 3)
        Jr = tr.J @ A
        imp = symmetric_impact_residual_from_terms(
            tf, tr, A, dq, dq_plus, Lambda[0], Lambda[1], Lambda_c
        )
        return {
            "dynamics": jnp.concatenate([front, rear]),
            "toe_p": order(tf.p, tr.p),
            "toe_vel": order(tf.J @ dq, Jr @ dq),
            "toe_acc": order(tf.J @ ddq + tf.Jdot_dq, Jr @ ddq + tr.Jdot_dq),
            "post_vel": order(tf.J @ dq_plus, Jr @ dq_plus),
            "impact": imp,
        }

    def _output_bounds(self, rng):
        """The front joints' bounds intersected with the rear joints' bounds pulled back through
        A."""
        lo, hi = rng[self.robot.front_coords[6:] - 6].copy().T
        for i, rear in enumerate(self.robot.rear_coords[6:] - 6):
            row = self.A[6 + i, 6:]
            j = int(np.flatnonzero(row)[0])
            a, b = rng[rear] if row[j] > 0 else -rng[rear][::-1]
            lo[j], hi[j] = max(lo[j], a), min(hi[j], b)
        return np.stack([lo, hi], axis=1)


FORMULATIONS = {"decomposed": Decomposed, "full": Full}


# --------------------------------------------------------------------------------------------
# The NLP
# --------------------------------------------------------------------------------------------
@struct.dataclass
class Shared:
    """The variables every node's algebra sees (the impact's, used at the last node only)."""

    alpha: Any
    T: Any
    dq_plus: Any
    Lambda: Any
    Lambda_c: Any


def shared_vars(v: Variables) -> Shared:
    return Shared(alpha=v.alpha, T=v.T, dq_plus=v.dq_plus, Lambda=v.Lambda, Lambda_c=v.Lambda_c)


@dataclasses.dataclass(frozen=True, eq=False)
class GaitNLP:
    """The gait NLP for one robot, formulation, node count and Bezier degree (the static choices of
    a :class:`~qdz.gait.spec.GaitSpec`); the traced :class:`~qdz.gait.spec.GaitParams` are
    arguments.

    Functions follow :func:`qdz.solver.solve`'s conventions: ``f(z, params)``.  Everything jits
    and vmaps over (z, params); one compilation serves every spec with these static choices.

    Attributes:
      robot, formulation, n_nodes (K), degree (M), layout.
      force_scale: m g (N), divides the dynamics rows.
      momentum_scale: m sqrt(g l) (N s), divides the impact's momentum rows (l: ``reach``).
      reach: the leg's length from the hip-pitch joint to the toe (m).
      eq_names, ineq_names: block names in the order of the rows of :meth:`eq` and :meth:`ineq`.
    """

    robot: Robot
    formulation: Formulation
    n_nodes: int
    degree: int
    layout: Layout
    force_scale: float
    momentum_scale: float
    reach: float
    eq_names = EQ_BLOCKS
    ineq_names = INEQ_BLOCKS

    @classmethod
    def create(
        cls, robot: Robot, formulation: str = "decomposed", n_nodes: int = 11, degree: int = 5
    ) -> GaitNLP:
        if n_nodes < 3 or n_nodes % 2 == 0:
            raise ValueError(f"n_nodes must be odd and >= 3, got {n_nodes}")
        if formulation not in FORMULATIONS:
            raise ValueError(
                f"formulation must be one of {sorted(FORMULATIONS)}, got {formulation!r}"
            )
        form = FORMULATIONS[formulation](robot)
        layout = Layout.create(n_nodes, form.n, form.n_out, degree, form.n_connection)
        reach = leg_reach(robot)
        weight = robot.mass * GRAVITY
        return cls(
            robot=robot,
            formulation=form,
            n_nodes=n_nodes,
            degree=degree,
            layout=layout,
            force_scale=weight,
            momentum_scale=robot.mass * float(np.sqrt(GRAVITY * reach)),
            reach=reach,
        )

    @classmethod
    def from_spec(cls, robot: Robot, spec: GaitSpec) -> GaitNLP:
        return cls.create(robot, spec.formulation, spec.nodes, spec.bezier_degree)

    # ---- sizes and names ------------------------------------------------------------------
    @property
    def n_intervals(self) -> int:
        return (self.n_nodes - 1) // 2

    @property
    def phases(self) -> np.ndarray:
        """(K,) node phases s_j = t_j / T."""
        return np.linspace(0.0, 1.0, self.n_nodes)

    @functools.cached_property
    def _block_shapes(self):
        """Both blocks' shapes from one abstract evaluation of :meth:`blocks`, with the terms'
        shapes in place of MJX (which would take seconds to trace; a process that reads the solver
        program back traces nothing)."""
        with self.formulation.shapes_only():
            eq, ineq = jax.eval_shape(
                self.blocks, jax.ShapeDtypeStruct((self.layout.size,), float), _params_template()
            )
        return {k: eq[k].shape for k in EQ_BLOCKS}, {k: ineq[k].shape for k in INEQ_BLOCKS}

    @property
    def eq_shapes(self) -> dict[str, tuple[int, ...]]:
        """Block name -> (entries, rows per entry): entries are nodes, intervals, or 1."""
        return self._block_shapes[0]

    @property
    def ineq_shapes(self) -> dict[str, tuple[int, ...]]:
        return self._block_shapes[1]

    def cold_warm_start(self) -> WarmStart:
        """The :class:`qdz.solver.WarmStart` of a lane that starts cold (NaN penalty), sized from
        the blocks' shapes: m_e equalities, m_i inequalities and 2 n bounds, without tracing MJX."""
        m_e = sum(int(np.prod(self.eq_shapes[k])) for k in EQ_BLOCKS)
        m_i = sum(int(np.prod(self.ineq_shapes[k])) for k in INEQ_BLOCKS)
        return WarmStart.cold(m_e, m_i + 2 * self.layout.size)

    # ---- one node ----------------------------------------------------------------------------
    def _node(self, t, nv: NodeVars, sh: Shared, s, mu) -> dict[str, jax.Array]:
        """Every per-node quantity the constraints select from, scaled, from the terms t."""
        f = self.formulation
        a = f.algebra(
            t, nv.q, nv.dq, nv.ddq, nv.u, nv.lam, nv.lam_c, sh.dq_plus, sh.Lambda, sh.Lambda_c
        )
        b, db, ddb = bezier.evaluate_with_derivatives(sh.alpha, s)
        stance, swing = np.array(STANCE), np.array(SWING)
        lam = nv.lam
        L = sh.Lambda
        imp = a["impact"]
        return {
            "dynamics": a["dynamics"] / self.force_scale,
            "stance_acceleration": a["toe_acc"][stance].reshape(-1),
            "virtual_acceleration": nv.ddq[f.joints] - ddb / sh.T**2,
            "virtual": jnp.concatenate([nv.q[f.joints] - b, nv.dq[f.joints] - db / sh.T]),
            "stance_height": a["toe_p"][stance, 2],
            "stance_velocity": a["toe_vel"][stance].reshape(-1),
            "swing_height": a["toe_p"][swing, 2],
            "impact": jnp.where(f.impact_momentum, imp / self.momentum_scale, imp),
            "friction": _pyramid(lam, mu),
            "impact_friction": _pyramid(L, mu),
            "liftoff_velocity": -a["post_vel"][stance, 2],
            "stance_width": a["toe_p"][stance, 1] * np.array(_LATERAL_SIDE),
        }

    def _node_values(self, z, p):
        v = self.layout.unravel(z)
        s = jnp.asarray(self.phases)

        def one(nv, sk):
            return self._node(
                self.formulation.terms(nv.q, nv.dq, p.robot), nv, shared_vars(v), sk, p.friction
            )

        return jax.vmap(one)(node_vars(v), s)

    def _node_jacobians(self, z, p):
        """Per-node values and their dense Jacobian rows, each (K, rows, size), by name."""
        lay = self.layout
        v = lay.unravel(z)
        sh = shared_vars(v)
        s = jnp.asarray(self.phases)

        f = self.formulation

        def one(nv, sk):
            def through_state(a, q, dq):
                t = f.velocity(a, dq, p.robot)
                return self._node(t, nv.replace(q=q, dq=dq), sh, sk, p.friction), t

            # Forward mode over (q, q'), as jax.jacfwd, but MJX's q-dependent half (kinematics,
            # mass matrix, contact Jacobians) sees only q's n tangents: q' does not reach it, and
            # jacfwd would push 2 n tangents through it, n of them zero.
            Js, out, t = _state_jacobian(
                lambda q: f.position(q, p.robot), through_state, nv.q, nv.dq
            )

            def rest(ddq, u, lam, lam_c, shared):
                return self._node(
                    t, nv.replace(ddq=ddq, u=u, lam=lam, lam_c=lam_c), shared, sk, p.friction
                )

            Jr = jax.jacfwd(rest, argnums=(0, 1, 2, 3, 4))(nv.ddq, nv.u, nv.lam, nv.lam_c, sh)
            return out, {k: tuple(Js[k]) + tuple(Jr[k]) for k in out}

        out, jac = jax.vmap(one)(node_vars(v), s)
        idx = lay.index
        inputs = (idx.q, idx.dq, idx.ddq, idx.u, idx.lam, idx.lam_c, shared_vars(idx))
        axes = (0, 0, 0, 0, 0, 0, None)
        dense = {}
        for name in out:
            dense[name] = _dense_node_rows(jac[name], inputs, axes, lay.size)
        return out, dense

    # ---- second derivatives ------------------------------------------------------------------
    def _weights(self, z, p, w_eq, w_ineq):
        """Cotangents of the per-node quantities and of the global blocks whose weighted sum is
        w_eq . eq + w_ineq . ineq (up to constants): the transpose of the row selection."""
        node0 = jax.tree.map(
            lambda a: jnp.zeros(a.shape, a.dtype), jax.eval_shape(self._node_values, z, p)
        )
        glob0 = jax.tree.map(
            lambda a: jnp.zeros(a.shape, a.dtype), jax.eval_shape(self._global_eq, z, p)
        )

        def select(node, glob):
            e = _flat(self._select_eq(node, glob), EQ_BLOCKS)
            i = _flat(self._select_ineq(node, p, jacobian=True), INEQ_BLOCKS)  # the linear part
            return e, i

        _, vjp = jax.vjp(select, node0, glob0)
        return vjp((w_eq, w_ineq))

    def _node_local_index(self) -> np.ndarray:
        """(K, n_local) positions in z of each node's variables followed by the shared ones."""
        idx = self.layout.index
        K = self.n_nodes
        shared = np.concatenate([np.ravel(a) for a in jax.tree.leaves(shared_vars(idx))])
        per = [
            np.concatenate(
                [np.ravel(getattr(idx, f)[k]) for f in ("q", "dq", "ddq", "u", "lam", "lam_c")]
            )
            for k in range(K)
        ]
        return np.stack([np.concatenate([a, shared]) for a in per])

    def lagrangian_hessian(self, z, p: GaitParams, w_eq, w_ineq):
        """The Hessian (size, size) of w_eq . eq(z) + w_ineq . ineq(z): the constraint curvature of
        the Lagrangian, which Gauss–Newton leaves out.

        Node by node: with x_s = (q, q') (through MJX) and x_r the node's other
        variables and the shared ones (algebra on the terms), the blocks are d2/dx_s2 (forward over
        reverse through MJX, 2n tangents), d2/dx_r dx_s (forward over the algebra's reverse) and
        d2/dx_r2 (algebra only).  The global blocks (Hermite–Simpson defects, periodicity, origin)
        are linear in every variable but T and bilinear in T, so their Hessian is the row and
        column of T alone.  Equals ``jax.hessian`` of the weighted sum to round-off (tested)."""
        lay = self.layout
        v = lay.unravel(z)
        n = self.formulation.n
        W_node, W_glob = self._weights(z, p, w_eq, w_ineq)
        phases = jnp.asarray(self.phases)
        local = self._node_local_index()
        x_all = jnp.asarray(z)[local]  # (K, n_local)
        sh0 = shared_vars(v)
        nv_shapes = NodeVars(
            q=(n,), dq=(n,), ddq=(n,), u=(12,), lam=(2, 3), lam_c=(self.formulation.n_connection,)
        )
        sizes = [
            int(np.prod(s))
            for s in jax.tree.leaves(nv_shapes, is_leaf=lambda x: isinstance(x, tuple))
        ]
        sh_leaves, sh_def = jax.tree.flatten(sh0)
        sh_sizes = [int(np.size(a)) for a in sh_leaves]
        sh_shapes = [np.shape(a) for a in sh_leaves]

        def split(xr):
            parts = np.cumsum([0] + sizes[2:] + sh_sizes)
            chunks = [xr[a:b] for a, b in zip(parts[:-1], parts[1:])]
            ddq, u, lam, lam_c = chunks[0], chunks[1], chunks[2].reshape(2, 3), chunks[3]
            shared = jax.tree.unflatten(
                sh_def, [c.reshape(s) for c, s in zip(chunks[4:], sh_shapes)]
            )
            return ddq, u, lam, lam_c, shared

        def one(x, sk, Wk):
            xs, xr = x[: 2 * n], x[2 * n :]

            def ell_t(t, xs, xr):
                ddq, u, lam, lam_c, shared = split(xr)
                nv = NodeVars(q=xs[:n], dq=xs[n:], ddq=ddq, u=u, lam=lam, lam_c=lam_c)
                out = self._node(t, nv, shared, sk, p.friction)
                return sum(jnp.vdot(Wk[k], out[k]) for k in out)

            def ell(xs, xr):
                return ell_t(self.formulation.terms(xs[:n], xs[n:], p.robot), xs, xr)

            H_ss = jax.jacfwd(jax.grad(ell, 0), 0)(xs, xr)
            H_rs = jax.jacfwd(jax.grad(ell, 1), 0)(xs, xr)
            t = self.formulation.terms(xs[:n], xs[n:], p.robot)
            H_rr = jax.hessian(lambda xr: ell_t(t, xs, xr))(xr)
            return jnp.block([[H_ss, H_rs.T], [H_rs, H_rr]])

        blocks = jax.vmap(one)(x_all, phases, W_node)
        H = jnp.zeros((lay.size, lay.size), blocks.dtype)
        H = H.at[local[:, :, None], local[:, None, :]].add(blocks)
        iT = int(lay.index.T)

        def ell_g(zz):
            return sum(jnp.vdot(W_glob[k], b) for k, b in self._global_eq(zz, p).items())

        row = jax.grad(lambda zz: jax.grad(ell_g)(zz)[iT])(jnp.asarray(z))
        return H.at[iT, :].add(row).at[:, iT].add(row).at[iT, iT].add(-row[iT])

    # ---- blocks that are not per node ----------------------------------------------------------
    def _global_eq(self, z, p):
        v = self.layout.unravel(z)
        f = self.formulation
        iq, pq = hermite_simpson_defects(v.q, v.dq, v.T)
        idq, pdq = hermite_simpson_defects(v.dq, v.ddq, v.T)
        R = jnp.asarray(f.relabel)
        shift = jnp.zeros(f.n).at[0].set(p.speed * v.T)
        return {
            "defect_q_integration": iq,
            "defect_q_interpolation": pq,
            "defect_dq_integration": idq,
            "defect_dq_interpolation": pdq,
            "periodic_q": (R @ v.q[-1] - shift - v.q[0])[None],
            "periodic_dq": (R @ v.dq_plus - v.dq[0])[None],
            "origin": v.q[:1, :1],
        }

    # ---- selections: which node rows make which block --------------------------------------
    def _select_eq(self, node, glob):
        K = self.n_nodes
        out = {
            "dynamics": node["dynamics"],
            "stance_acceleration": node["stance_acceleration"],
            "virtual_acceleration": node["virtual_acceleration"],
        }
        out.update({k: glob[k] for k in DEFECTS})
        out.update(
            {
                "initial_virtual": node["virtual"][:1],
                "impact_height": node["swing_height"][K - 1 :],
                "impact": node["impact"][K - 1 :],
            }
        )
        out.update({k: glob[k] for k in ("periodic_q", "periodic_dq", "origin")})
        return {k: out[k] for k in EQ_BLOCKS}

    def _select_ineq(self, node, p, jacobian=False):
        K, mid = self.n_nodes, self.n_intervals
        h_mid = node["swing_height"][mid : mid + 1]
        if jacobian:
            clearance = jnp.concatenate([-h_mid, h_mid], axis=1)
        else:
            clearance = jnp.concatenate([p.clearance_min - h_mid, h_mid - p.clearance_max], axis=1)
        out = {
            "friction": node["friction"],
            "swing_height": -node["swing_height"][1 : K - 1],
            "clearance": clearance,
            "impact_friction": node["impact_friction"][K - 1 :],
            "liftoff_velocity": node["liftoff_velocity"][K - 1 :],
            "stance_width": (0.0 if jacobian else p.stance_width) - node["stance_width"][:1],
        }
        return {k: out[k] for k in INEQ_BLOCKS}

    # ---- residuals -----------------------------------------------------------------------------
    def eq_blocks(self, z, p: GaitParams) -> dict[str, jax.Array]:
        """Equality residuals by block name, each (entries, rows) (see the module docstring)."""
        return self._select_eq(self._node_values(z, p), self._global_eq(z, p))

    def ineq_blocks(self, z, p: GaitParams) -> dict[str, jax.Array]:
        """Inequality residuals (g <= 0) by block name, each (entries, rows)."""
        return self._select_ineq(self._node_values(z, p), p)

    def blocks(self, z, p: GaitParams) -> tuple[dict[str, jax.Array], dict[str, jax.Array]]:
        """(:meth:`eq_blocks`, :meth:`ineq_blocks`) from one evaluation of the nodes."""
        node = self._node_values(z, p)
        return self._select_eq(node, self._global_eq(z, p)), self._select_ineq(node, p)

    def eq(self, z, p: GaitParams):
        """Equality residual vector (m_e,): the blocks of :meth:`eq_blocks`, flattened in order."""
        return _flat(self.eq_blocks(z, p), EQ_BLOCKS)

    def ineq(self, z, p: GaitParams):
        """Inequality vector (m_i,), g <= 0."""
        return _flat(self.ineq_blocks(z, p), INEQ_BLOCKS)

    def residual(self, z, p: GaitParams):
        """Cost residual (6 K + 12 K + 6 K + 4 K,): sqrt(2) (q_b' - v e_x) at every node, then
        sqrt(2 w_u) u, sqrt(2 w_s) theta''_swing (the joint accelerations of the swing legs 0 and
        3, :attr:`swing_rows`) and sqrt(2 w_t) lambda_xy (the stance toes' tangential ground
        forces) at every node (w_u, w_s, w_t: the spec's ``torque_weight``, ``swing_weight``,
        ``tangential_weight``), so 0.5 ||r||^2 = sum_j ||q_b'^j - v e_x||^2 + w_u sum_j ||u_j||^2
        + w_s sum_j ||theta''_swing,j||^2 + w_t sum_j ||lambda_xy,j||^2: eq. (21) measured from
        the gait's mean base velocity (v = the spec's speed; identical to eq. (21) for the
        stepping gaits, v = 0) plus the regularisers.  See the module docstring for why the amble
        needs the shift and why the regularisers.  Each weight enters through :func:`_root`, whose
        tangent at a weight 0 is 0 (the rows are 0 there for every weight tangent but the
        weight's own, whose derivative by sqrt is infinite: a derivative by a weight needs it
        > 0)."""
        v = self.layout.unravel(z)
        mean = jnp.zeros(6, dtype=v.dq.dtype).at[0].set(p.speed)
        base = jnp.sqrt(2.0) * (v.dq[:, :6] - mean).reshape(-1)
        cols, signs = self.swing_rows
        return jnp.concatenate(
            [
                base,
                _root(p.torque_weight) * v.u.reshape(-1),
                _root(p.swing_weight) * (v.ddq[:, cols] * signs).reshape(-1),
                _root(p.tangential_weight) * v.lam[..., :2].reshape(-1),
            ]
        )

    @functools.cached_property
    def swing_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """(columns, signs), each (6,): the quadruped's swing-leg joint accelerations (legs 0 and
        3, toes 0 and 3) as signed entries of the decision q'': (C q'')[6 + 3 leg + i] for the
        composition C (:attr:`Formulation.compose_matrix`; the decomposed rear leg 3 is the
        ansatz's image of the front leg 0).  Every such row of C has one entry of +-1 (tested)."""
        C = self.formulation.compose_matrix
        rows = [6 + 3 * leg + i for leg in SWING for i in range(3)]
        cols, signs = [], []
        for r in rows:
            (nz,) = np.flatnonzero(C[r])
            if abs(abs(C[r, nz]) - 1.0) > 0:
                raise ValueError(f"compose_matrix row {r} is not a signed unit row")
            cols.append(int(nz))
            signs.append(float(C[r, nz]))
        return np.array(cols), np.array(signs)

    def cost(self, z, p: GaitParams):
        """The whole cost, 0.5 ||:meth:`residual`||^2 (what the solver minimizes)."""
        r = self.residual(z, p)
        return 0.5 * r @ r

    def base_cost(self, z, p: GaitParams):
        """Eq. (21)'s part of the cost alone, sum_j ||q_b'^j - v e_x||^2 (no regulariser)."""
        r = self.residual(z, p)[: 6 * self.n_nodes]
        return 0.5 * r @ r

    # ---- Jacobians -----------------------------------------------------------------------------
    def eq_jac(self, z, p: GaitParams):
        """Jacobian of :meth:`eq` (m_e, size), assembled node by node (:meth:`constraints_jac`)."""
        return self.constraints_jac(z, p)[2]

    def ineq_jac(self, z, p: GaitParams):
        """Jacobian of :meth:`ineq` (m_i, size), node by node (:meth:`constraints_jac`)."""
        return self.constraints_jac(z, p)[3]

    def residual_jac(self, z, p):
        """Jacobian of :meth:`residual`: one constant entry per row, sqrt(2), sqrt(2 w_u),
        +-sqrt(2 w_s) and sqrt(2 w_t)."""
        lay = self.layout
        K = self.n_nodes
        cols = self._residual_columns()
        _, signs = self.swing_rows
        vals = jnp.concatenate(
            [
                jnp.full(cols[0].size, jnp.sqrt(2.0)),
                jnp.full(cols[1].size, _root(p.torque_weight)),
                _root(p.swing_weight) * jnp.asarray(np.tile(signs, K)),
                jnp.full(cols[3].size, _root(p.tangential_weight)),
            ]
        )
        cols = np.concatenate(cols)
        rows = np.arange(cols.size)
        return jnp.zeros((rows.size, lay.size), vals.dtype).at[rows, cols].set(vals)

    def _residual_columns(self):
        """The column of z each row of :meth:`residual` reads, per term (base velocity, torque,
        swing-leg acceleration, tangential force), each (K * rows per node,) in node order."""
        idx = self.layout.index
        return [
            idx.dq[:, :6].reshape(-1),
            idx.u.reshape(-1),
            idx.ddq[:, self.swing_rows[0]].reshape(-1),
            idx.lam[..., :2].reshape(-1),
        ]

    def constraints(self, z, p: GaitParams):
        """(eq(z), ineq(z)) from one evaluation of the node terms."""
        node = self._node_values(z, p)
        e = self._select_eq(node, self._global_eq(z, p))
        i = self._select_ineq(node, p)
        return _flat(e, EQ_BLOCKS), _flat(i, INEQ_BLOCKS)

    def constraints_jac(self, z, p: GaitParams):
        """(eq, ineq, eq_jac, ineq_jac) at z from one node-wise linearization."""
        node, dense = self._node_jacobians(z, p)
        glob = self._global_eq(z, p)
        glob_jac = jax.jacfwd(self._global_eq)(z, p)
        size = self.layout.size
        Je = self._select_eq(dense, glob_jac)
        Ji = self._select_ineq(dense, p, jacobian=True)
        return (
            _flat(self._select_eq(node, glob), EQ_BLOCKS),
            _flat(self._select_ineq(node, p), INEQ_BLOCKS),
            jnp.concatenate([Je[k].reshape(-1, size) for k in EQ_BLOCKS]),
            jnp.concatenate([Ji[k].reshape(-1, size) for k in INEQ_BLOCKS]),
        )

    def jacobians(self) -> dict[str, Callable]:
        """The ``jac=`` argument of :func:`qdz.solver.solve`: node-wise Jacobians and Lagrangian
        Hessian, and the combined evaluations so that each iterate computes the MJX terms once."""
        return {
            "eq": self.eq_jac,
            "ineq": self.ineq_jac,
            "residual": self.residual_jac,
            "constraints": self.constraints,
            "constraints_jac": self.constraints_jac,
            "lagrangian_hessian": self.lagrangian_hessian,
            "structure": self.jacobian_structure(),
        }

    def jacobian_structure(self) -> JacobianStructure:
        """:meth:`_jacobian_structure`, built once per NLP: the solver's and IPOPT's compiled
        callbacks are cached by the ``jac`` hooks, the structure among them by identity (a new
        one per call recompiled IPOPT's derivatives on every solve, until the process ran out of
        memory mappings)."""
        st = self.__dict__.get("_structure")
        if st is None:
            st = self._jacobian_structure()
            object.__setattr__(self, "_structure", st)
        return st

    def _jacobian_structure(self) -> JacobianStructure:
        """Which rows of the equality and inequality Jacobians touch which columns, as groups
        of (rows, columns): every row is in one group and is zero outside the group's columns.
        The solver assembles J^T W J group by group (:class:`qdz.solver.JacobianStructure`)
        instead of as one dense product, which is where the sparsity of collocation pays.  The
        groups follow what each block depends on (:data:`BLOCK_FIELDS`), by node:

        * node k: its dynamics and stance-acceleration rows (and ``impact_height`` at node
          K-1) over the node's q, q', q'', u, lambda, lambda_c; its virtual-acceleration rows over
          its q'', alpha and T; at node 0 ``initial_virtual`` over q, q', alpha, T; at node K-1
          the impact over q, q', q'+, Lambda, Lambda_c; each inequality block over its fields;
        * interval i, component j: the two position defects over q_j and q'_j at its three nodes
          and T, the two velocity defects over q'_j and q''_j and T (Hermite–Simpson works
          componentwise, eqs. 19-20);
        * the periodicity and origin rows; columns: q and q' at node 0, q at node K-1, q'+, T;
        * the cost residual's rows at node k (:meth:`residual`); columns: q_b' at node k.

        The block elimination (:mod:`qdz.solver.elimination`) is planned on a coarser pattern
        (``pattern_groups``): each node group over the whole state (q, q', q'') of its node
        instead of some of it, an interval's defects over its three nodes' states and T, the
        periodicity over the states of nodes 0 and K-1.  There the state variables of a node
        share one adjacency, and the plan eliminates each node's u, lambda, lambda_c (and the
        impact's q'+, Lambda, Lambda_c), then the midpoints' states, in two levels (on the
        component-wise pattern the states' adjacencies differ and the plan fragments).

        A test checks the claim against the dense Jacobian at random points."""

        K, N = self.n_nodes, self.n_intervals
        idx = self.layout.index
        n = self.formulation.n

        def offsets(shapes, names):
            out, off = {}, 0
            for k in names:
                e, r = shapes[k]
                out[k] = off + np.arange(e * r).reshape(e, r)
                off += e * r
            return out

        def columns(fields, k):
            return np.concatenate(
                [
                    np.ravel(getattr(idx, f)[k] if f in NODE_FIELDS else getattr(idx, f))
                    for f in fields
                ]
            )

        er = offsets(self.eq_shapes, EQ_BLOCKS)
        ir = offsets(self.ineq_shapes, INEQ_BLOCKS)

        def node_groups(rows_of, present):
            """[(rows, fields, node)]: one group per node and distinct field set; a block joins
            the first group of its node whose fields include its own."""
            groups = []
            for k in range(K):
                mine = []  # [fields, rows]
                for block, entry in present(k):
                    fields = BLOCK_FIELDS[block]
                    for g in mine:
                        if set(fields) <= set(g[0]):
                            g[1].append(rows_of[block][entry])
                            break
                    else:
                        mine.append([fields, [rows_of[block][entry]]])
                groups += [(np.concatenate(r), f, k) for f, r in mine]
            return groups

        def eq_present(k):
            out = [(b, k) for b in NODE_EQ]
            if k == K - 1:
                out += [("impact", 0), ("impact_height", 0)]
            if k == 0:
                out.append(("initial_virtual", 0))
            return sorted(out, key=lambda be: -len(BLOCK_FIELDS[be[0]]))

        def ineq_present(k):
            out = [("friction", k)]
            if k == 0:
                out.append(("stance_width", 0))
            if 0 < k < K - 1:
                out.append(("swing_height", k - 1))
            if k == N:
                out.append(("clearance", 0))
            if k == K - 1:
                out += [("impact_friction", 0), ("liftoff_velocity", 0)]
            return sorted(out, key=lambda be: -len(BLOCK_FIELDS[be[0]]))

        state = ("q", "dq", "ddq")
        eq_nodes, ineq_nodes = node_groups(er, eq_present), node_groups(ir, ineq_present)
        eq_groups = [(r, columns(f, k)) for r, f, k in eq_nodes]
        ineq_groups = [(r, columns(f, k)) for r, f, k in ineq_nodes]
        # The elimination's pattern: the same blocks over the whole state of their node.
        pattern_groups = [
            columns(tuple(f) + state * bool(set(f) & set(state)), k)
            for _, f, k in eq_nodes + ineq_nodes
        ]
        for i in range(N):
            nodes = [2 * i, 2 * i + 1, 2 * i + 2]
            for x, xdot, blocks in (("q", "dq", DEFECTS[:2]), ("dq", "ddq", DEFECTS[2:])):
                for j in range(n):
                    rows = np.concatenate([er[b][i].reshape(-1, n)[:, j] for b in blocks])
                    cols = np.concatenate(
                        [getattr(idx, x)[nodes, j], getattr(idx, xdot)[nodes, j], [int(idx.T)]]
                    )
                    eq_groups.append((rows, cols))
            pattern_groups.append(
                np.concatenate(
                    [np.ravel(getattr(idx, f)[nodes]) for f in ("q", "dq", "ddq")] + [[int(idx.T)]]
                )
            )
        rows = np.concatenate([er["periodic_q"][0], er["periodic_dq"][0], er["origin"][0]])
        cols = np.concatenate([idx.q[0], idx.dq[0], idx.q[K - 1], idx.dq_plus, [int(idx.T)]])
        eq_groups.append((rows, cols))
        pattern_groups.append(
            np.concatenate([cols] + [np.ravel(getattr(idx, f)[[0, K - 1]]) for f in state])
        )
        # The cost residual's terms (:meth:`residual`), each node's rows over that node's columns:
        # sqrt(2) q_b' (6 rows), sqrt(2 w_u) u (12), sqrt(2 w_s) theta''_swing (6), sqrt(2 w_t)
        # lambda_xy (4).
        residual_groups, start = [], 0
        for cols in self._residual_columns():
            per = cols.size // K
            residual_groups += [
                (start + per * k + np.arange(per), np.unique(cols[per * k : per * (k + 1)]))
                for k in range(K)
            ]
            start += cols.size
        return JacobianStructure.create(
            eq_groups, ineq_groups, self.layout.size, residual_groups, pattern_groups
        )

    def typical_scale(self, z0):
        """(size,) a typical magnitude of each variable: per field of :class:`Variables`, the
        largest |value| in z0 (the initial guess), at least 1.  The solver's damping treats a
        change of this size in every variable alike (torques of 10 N m and forces of 100 N are
        not damped as if they were angles)."""
        v = self.layout.unravel(jnp.asarray(z0))
        mags = jax.tree.map(
            lambda a, s: jnp.full(s, jnp.maximum(1.0, jnp.max(jnp.abs(a), initial=0.0))),
            v,
            self.layout.shapes,
            is_leaf=lambda x: isinstance(x, tuple),
        )
        return self.layout.ravel(mags)

    def bounds(self, p: GaitParams):
        """(lower, upper), each (size,): see the module docstring.  NumPy arrays when every leaf of
        ``p`` is NumPy, else JAX (inside jit too)."""
        lay = self.layout
        f = self.formulation
        inf = np.inf
        jb = f.joint_bounds()
        qlo = np.full(lay.shapes.q, -inf)
        qhi = np.full(lay.shapes.q, inf)
        qlo[:, f.joints], qhi[:, f.joints] = jb[:, 0], jb[:, 1]
        vb = f.joint_rate_bounds()
        dqlo, dqhi = np.full(lay.shapes.dq, -inf), np.full(lay.shapes.dq, inf)
        dqlo[:, f.joints], dqhi[:, f.joints] = vb[:, 0], vb[:, 1]
        lam_lo = np.full(lay.shapes.lam, -inf)
        lam_lo[..., 2] = 0.0
        Lam_lo = np.full(lay.shapes.Lambda, -inf)
        Lam_lo[..., 2] = 0.0
        xp = bezier.array_namespace(*jax.tree.leaves(p))  # NumPy params: NumPy bounds, no eager jnp
        tau = xp.minimum(p.torque_limit, xp.asarray(self.robot.torque_limit))
        height = np.arange(lay.shapes.q[1]) == BASE_HEIGHT
        qlo, qhi = (
            xp.where(height, p.base_height_min, qlo),
            xp.where(height, p.base_height_max, qhi),
        )
        lower = lay.full(-inf, lam=lam_lo, Lambda=Lam_lo, dq=dqlo, dq_plus=dqlo[0]).replace(
            q=qlo, u=xp.broadcast_to(-tau, lay.shapes.u), T=p.period_min
        )
        upper = lay.full(inf, dq=dqhi, dq_plus=dqhi[0]).replace(
            q=qhi, u=xp.broadcast_to(tau, lay.shapes.u), T=p.period_max
        )
        return lay.ravel(lower), lay.ravel(upper)

    # ---- reports -------------------------------------------------------------------------------
    def diagnostics(self, z, p: GaitParams) -> dict[str, jax.Array]:
        """Quantities implied by the constraints but not imposed as rows (see the module
        docstring): the stance toes' height (2,) and velocity (6,) at node 0."""
        node = self._node_values(z, p)
        return {
            "initial_stance_height": node["stance_height"][0],
            "initial_stance_velocity": node["stance_velocity"][0],
        }

    @functools.cached_property
    def _blocks(self):
        """:meth:`blocks`, jitted (compiled once per NLP; :meth:`violations`)."""
        return jax.jit(self.blocks)

    def split_blocks(self, c, g) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """:meth:`blocks` from the flat vectors :meth:`eq` (m_e,) and :meth:`ineq` (m_i,) (numpy):
        each block is its slice, in EQ_BLOCKS / INEQ_BLOCKS order, reshaped."""
        out = []
        for flat, shapes, names in (
            (c, self.eq_shapes, EQ_BLOCKS),
            (g, self.ineq_shapes, INEQ_BLOCKS),
        ):
            flat = np.asarray(flat, float)
            sizes = [int(np.prod(shapes[k])) for k in names]
            if flat.shape != (sum(sizes),):
                raise ValueError(f"expected {sum(sizes)} rows, got shape {flat.shape}")
            parts = np.split(flat, np.cumsum(sizes)[:-1])
            out.append({k: part.reshape(shapes[k]) for k, part in zip(names, parts)})
        return out[0], out[1]

    def violations(self, z, p: GaitParams, blocks=None) -> dict[str, np.ndarray]:
        """Per block, the largest violation at each entry (node, interval or 1): |c| for equalities,
        max(g, 0) for inequalities, as numpy arrays (entries,); bounds as 'bounds' (1,).
        ``blocks``: :meth:`blocks` at (z, p) when the caller has them (else evaluated here)."""
        if blocks is None:
            blocks = self._blocks(jnp.asarray(z, float), p)
        eq, ineq = jax.device_get(blocks)
        out = {k: np.max(np.abs(np.asarray(b)), axis=-1) for k, b in eq.items()}
        out.update({k: np.max(np.maximum(np.asarray(b), 0.0), axis=-1) for k, b in ineq.items()})
        lo, hi = self.bounds(jax.tree.map(np.asarray, p))
        zz = np.asarray(z)
        out["bounds"] = np.array(
            [max(np.max(np.maximum(lo - zz, 0.0)), np.max(np.maximum(zz - hi, 0.0)))]
        )
        return out

    # ---- composition --------------------------------------------------------------------------
    def to_full(self, v: Variables) -> Variables:
        """The same point as a full-body NLP's Variables (identity for the full formulation):
        q = C q_f and likewise for the rates, alpha composed for all 12 joints; the connection
        wrench and impulse are dropped (they are internal to the decomposition)."""
        f = self.formulation
        xp = bezier.array_namespace(v.q)  # numpy in, numpy out
        C = xp.asarray(f.compose_matrix)
        K = v.q.shape[-2]
        return Variables(
            q=v.q @ C.T,
            dq=v.dq @ C.T,
            ddq=v.ddq @ C.T,
            u=v.u,
            lam=v.lam,
            lam_c=xp.zeros((K, 0)),
            alpha=f.compose_alpha(v.alpha),
            T=v.T,
            dq_plus=C @ v.dq_plus,
            Lambda=v.Lambda,
            Lambda_c=xp.zeros(0),
        )


def _root(w):
    """sqrt(2 w) for a weight w >= 0, with tangent 0 at w = 0 (jnp.sqrt's is infinite there, and
    times a zero weight tangent gives NaN in every derivative of the residual)."""
    positive = w > 0
    return jnp.where(positive, jnp.sqrt(2.0 * jnp.where(positive, w, 1.0)), 0.0)


def _flat(blocks: dict, names) -> jax.Array:
    return jnp.concatenate([blocks[k].reshape(-1) for k in names])


def _pyramid(f, mu):
    """The friction pyramid |f_x|, |f_y| <= mu f_z of forces f (k, 3) as g <= 0 rows (4 k,)."""
    return jnp.concatenate(
        [
            f[:, 0] - mu * f[:, 2],
            -f[:, 0] - mu * f[:, 2],
            f[:, 1] - mu * f[:, 2],
            -f[:, 1] - mu * f[:, 2],
        ]
    )


def _params_template() -> GaitParams:
    z = jax.ShapeDtypeStruct((), jnp.result_type(float))
    return GaitParams(
        period_min=z,
        period_max=z,
        clearance_min=z,
        clearance_max=z,
        speed=z,
        torque_limit=z,
        friction=z,
        stance_width=z,
        base_height_min=z,
        base_height_max=z,
        torque_weight=z,
        swing_weight=z,
        tangential_weight=z,
    )


def leg_reach(robot: Robot) -> float:
    """Distance from the hip-pitch joint of leg 0 to its toe with all joints at zero (m)."""
    import mujoco

    m = robot.quad.mj_model
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, robot.joint_names[1])
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, robot.config.legs[0].toe)
    return float(np.linalg.norm(d.site_xpos[sid] - d.xanchor[jid]))


def lateral_reach(robot: Robot) -> float:
    """An upper bound on how far a toe of leg 0 can stand from the trunk's centreline with the
    trunk level (m): the hip-roll axis's distance from it, plus (triangle inequality) the hip-roll
    to hip-pitch anchors' distance and :func:`leg_reach`."""
    import mujoco

    m = robot.quad.mj_model
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    roll, pitch = (
        mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, robot.joint_names[i]) for i in (0, 1)
    )
    return float(
        abs(d.xanchor[roll][1])
        + np.linalg.norm(d.xanchor[pitch] - d.xanchor[roll])
        + leg_reach(robot)
    )


def _dense_node_rows(J, idx, axes, size):
    """Dense rows (K, r, size) from per-node Jacobians.

    J is a tuple over inputs of pytrees whose leaves are (K, r, *input_shape); idx the matching
    index pytrees; axes says per input whether it is per node (0: index leaves (K, *shape)) or
    shared by all nodes (None: index leaves (*shape)).

    :class:`Layout` keeps each leaf contiguous in z (a per-node leaf node after node), so the
    dense rows are the leaves' blocks concatenated in z's order: a per-node leaf's (K, r, S)
    spread on its (K, K S) block diagonal, a shared leaf's as it is, zeros between.  One
    concatenation instead of a scatter-add per leaf with full index arrays: gait 4's node
    Jacobians jitted alone take 6.7 ms this way, 9.0 ms by scatter-adds; the same entries bit for
    bit."""
    pieces = []
    K = r = None
    for jt, it, ax in zip(J, idx, axes):
        for j, i in zip(jax.tree.leaves(jt), jax.tree.leaves(it)):
            i = np.asarray(i)
            K, r = j.shape[0], int(np.prod(j.shape[1 : j.ndim - (i.ndim - (1 if ax == 0 else 0))]))
            if i.size == 0:
                continue
            start = int(i.reshape(-1)[0])
            if not np.array_equal(i.reshape(-1), start + np.arange(i.size)):
                raise ValueError(
                    "_dense_node_rows needs each input leaf contiguous in z, node after node"
                )
            j = j.reshape(K, r, -1)
            if ax == 0:
                S = j.shape[-1]
                j = jnp.where(
                    np.eye(K, dtype=bool)[:, None, :, None], j[:, :, None, :], 0.0
                ).reshape(K, r, K * S)
            pieces.append((start, j))
    pieces.sort(key=lambda sp: sp[0])
    out, at = [], 0
    for start, j in pieces:
        if start < at:
            raise ValueError("_dense_node_rows: input leaves overlap in z")
        if start > at:
            out.append(jnp.zeros((K, r, start - at), j.dtype))
        out.append(j)
        at = start + j.shape[-1]
    if at < size:
        out.append(jnp.zeros((K, r, size - at), pieces[0][1].dtype))
    return jnp.concatenate(out, axis=-1)


def _state_jacobian(position, through, q, dq):
    """(Js, out, aux) for out, aux = through(position(q), q, dq): Js maps each leaf of out to its
    Jacobians (d/dq, d/dq') of shapes out.shape + q.shape, as ``jax.jacfwd(..., argnums=(0, 1))``
    gives them; ``position`` is differentiated along q's directions only.  Integer leaves of
    position's output (MJX's data carries some) get float0 tangents."""
    n = q.shape[0]
    eye = jnp.eye(n, dtype=q.dtype)
    a, a_dot = jax.vmap(lambda e: jax.jvp(position, (q,), (e,)), out_axes=(None, 0))(eye)

    def lanes(x, xd):  # the q lanes' tangents, then zeros for the q' lanes
        if not jnp.issubdtype(jnp.result_type(x), jnp.inexact):
            return np.zeros((2 * n,) + np.shape(x), jax.dtypes.float0)
        return jnp.concatenate([xd, jnp.zeros_like(xd)])

    a_dot = jax.tree.map(lanes, a, a_dot)
    zero = jnp.zeros_like(eye)
    q_dot, dq_dot = jnp.concatenate([eye, zero]), jnp.concatenate([zero, eye])
    (out, aux), (out_dot, _) = jax.vmap(
        lambda ad, qd, dqd: jax.jvp(through, (a, q, dq), (ad, qd, dqd)),
        in_axes=(0, 0, 0),
        out_axes=(None, 0),
    )(a_dot, q_dot, dq_dot)
    Js = jax.tree.map(lambda x: (jnp.moveaxis(x[:n], 0, -1), jnp.moveaxis(x[n:], 0, -1)), out_dot)
    return Js, out, aux
