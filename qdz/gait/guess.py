"""The initial guess of the gait NLP, built from a standing pose and the gait spec alone.

No per-gait tuning: every number below comes from the robot model or the spec, plus two
robot-independent constants, :data:`STANDING_HEIGHT` and :data:`SAMPLES`.

1. Standing pose: hip roll 0, each toe straight below its hip-pitch joint at a depth of
   ``STANDING_HEIGHT`` times the leg's reach (hip-pitch joint to toe, leg straight), knee bent the
   way the joint limits allow; the base is level, at the height that puts the toes on the floor.
2. Toe paths relative to the hips, over the step (phase s = t / T, duration T the middle of the
   spec's bounds, speed v, clearance c the middle of the spec's bounds):
   the stance toe goes from +vT/2 to -vT/2 (the body passes over it), the swing toe from -vT/2 to
   +vT/2 and rises by c * 16 s^2 (1 - s)^2 (c at mid-step).  Inverse kinematics (MuJoCo C,
   Gauss–Newton on hip pitch and knee) at ``SAMPLES`` phases, then a least-squares Bezier fit gives
   alpha; the joint trajectory at the nodes is the Bezier polynomial itself, so q, q' and q'' are
   consistent.  The rear legs follow by the ansatz (or compose, for the full formulation).
3. Base: x = v t, level, at the standing height.
4. Torques, contact forces and the connection wrench: at each node the dynamics residual is
   affine in them; its least-squares solution (MuJoCo C terms) is the guess.  The same for the
   impulses at the impact.  q'+ = R^-1 q'(0), so the velocity periodicity holds.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from qdz.gait import bezier
from qdz.gait.nlp import Decomposed, GaitNLP, Variables
from qdz.gait.spec import GaitParams
from qdz.robot.dynamics import Terms
from qdz.robot.model import Robot
from qdz.robot.reference import c_terms

#: Standing toe depth below the hip-pitch joint, as a fraction of the leg's reach (a spec's
#: ``standing_height`` overrides it).  The cost of eq. (21) does not fix the posture, so the guess
#: does.  The posture decided whether a gait survived the PD law (22): at 0.8, base 0.42 m, gaits
#: 3, 4 and the amble rolled over within 2.5 s; at 0.65, base 0.37 m, they walked
#: (docs/decisions.md#standing-height).  Those replays used MuJoCo's pyramidal friction cones,
#: whose direction-dependent friction tipped marginal gaits over (the scene now uses elliptic
#: cones: docs/decisions.md#elliptic-cones), and the other postures were not replayed again.  The
#: paper gives no standing height.
STANDING_HEIGHT = 0.65
#: Phases sampled for the Bezier fit of the guess (a few times the degree; 21 is plenty for M <= 8).
SAMPLES = 21
#: Inverse kinematics: Gauss–Newton iterations and the position tolerance (m).
IK_ITERATIONS = 100
IK_TOL = 1e-12
#: Largest joint change (rad) per inverse-kinematics iteration.
IK_MAX_STEP = 0.3


class _Kinematics:
    """MuJoCo C forward kinematics of the quadruped for the guess."""

    def __init__(self, robot: Robot):
        self.robot = robot
        self.m = robot.quad.mj_model
        self.d = mujoco.MjData(self.m)
        self.mech = robot.quad
        names = robot.joint_names
        self.pitch_anchor = [
            mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_JOINT, names[3 * leg + 1])
            for leg in range(4)
        ]

    def forward(self, q):
        self.d.qpos[:] = self.mech.to_qpos(q)
        mujoco.mj_kinematics(self.m, self.d)
        mujoco.mj_comPos(self.m, self.d)

    def toe(self, q, leg):
        self.forward(q)
        return self.d.site_xpos[self.mech.point_sites[leg]].copy()

    def ik(self, q, leg, target_rel, knee0: float):
        """Hip pitch and knee of ``leg`` placing its toe at ``target_rel`` (x and z relative to the
        hip-pitch joint) with hip roll 0; q (18,) gives the base (level) and the other legs."""
        q = q.copy()
        sl = self.robot.leg_slice(leg)
        q[sl] = [0.0, 0.0, knee0]
        site = self.mech.point_sites[leg]
        cols = [self.mech.qpos_of[sl.start + 1], self.mech.qpos_of[sl.start + 2]]
        for _ in range(IK_ITERATIONS):
            self.forward(q)
            err = (self.d.site_xpos[site] - self.d.xanchor[self.pitch_anchor[leg]])[
                [0, 2]
            ] - target_rel
            if np.max(np.abs(err)) < IK_TOL:
                break
            jp = np.zeros((3, self.m.nv))
            mujoco.mj_jacSite(self.m, self.d, jp, None, site)
            # The anchor does not move with hip pitch or knee, so the toe's Jacobian is the error's.
            Jx = jp[[0, 2]][:, cols]
            dx = np.linalg.lstsq(Jx, err, rcond=None)[0]
            # A full Gauss-Newton step can overshoot far from the solution (deep crouches start
            # with a knee far from its final bend): steps are clipped to IK_MAX_STEP.
            q[[sl.start + 1, sl.start + 2]] -= dx * min(
                1.0, IK_MAX_STEP / max(np.max(np.abs(dx)), 1e-300)
            )
        else:
            raise RuntimeError(
                f"inverse kinematics of leg {leg} did not converge (target {target_rel})"
            )
        return q[sl].copy()


def _knee_start(robot: Robot) -> float:
    """A knee angle strictly inside the knee's range, on the side of its limits (bent)."""
    lo, hi = robot.joint_range[2]
    if np.isfinite(lo) and np.isfinite(hi):
        return float(lo + 0.3 * (hi - lo)) if lo >= 0 else float(hi - 0.3 * (hi - lo))
    return 1.0


def standing_pose(robot: Robot, reach: float, standing_height: float | None = None) -> np.ndarray:
    """q (18,) of the standing pose (see the module docstring); ``standing_height`` defaults to
    :data:`STANDING_HEIGHT`."""
    kin = _Kinematics(robot)
    q = np.zeros(18)
    knee0 = _knee_start(robot)
    depth = (STANDING_HEIGHT if standing_height is None else standing_height) * reach
    for leg in range(4):
        q[robot.leg_slice(leg)] = kin.ik(q, leg, np.array([0.0, -depth]), knee0)
    q[2] = -min(kin.toe(q, leg)[2] for leg in range(4))
    return q


def initial_guess(nlp: GaitNLP, p: GaitParams, standing_height: float | None = None) -> Variables:
    """The initial guess for ``nlp`` at the spec numbers ``p`` (one spec, not a batch), standing
    ``standing_height`` (a fraction of the leg's reach; default :data:`STANDING_HEIGHT`) deep."""
    robot = nlp.robot
    f = nlp.formulation
    pp = jax.tree.map(float, p)
    T = 0.5 * (pp.period_min + pp.period_max)
    c = 0.5 * (pp.clearance_min + pp.clearance_max)
    v = pp.speed
    kin = _Kinematics(robot)
    height = STANDING_HEIGHT if standing_height is None else standing_height
    q_stand = standing_pose(robot, nlp.reach, height)
    depth = height * nlp.reach
    knee0 = _knee_start(robot)

    # Front biped's joints over the step: leg 0 swings, leg 2 stands; the rear legs mirror them.
    s = np.linspace(0.0, 1.0, SAMPLES)
    front = Decomposed(robot)
    front_joints = robot.front_coords[6:]
    theta = np.zeros((SAMPLES, 6))
    for j, sj in enumerate(s):
        swing = np.array([v * T * (sj - 0.5), -depth + c * 16.0 * sj**2 * (1.0 - sj) ** 2])
        stance = np.array([v * T * (0.5 - sj), -depth])
        qj = q_stand.copy()
        qj[robot.leg_slice(0)] = kin.ik(q_stand, 0, swing, knee0)
        qj[robot.leg_slice(2)] = kin.ik(q_stand, 2, stance, knee0)
        theta[j] = qj[front_joints]
    alpha_f = bezier.fit(theta, s, nlp.degree)

    K = nlp.n_nodes
    sk = nlp.phases
    b, db, ddb = (np.asarray(x).T for x in bezier.evaluate_with_derivatives(alpha_f, sk))
    qf = np.zeros((K, 12))
    dqf = np.zeros((K, 12))
    ddqf = np.zeros((K, 12))
    qf[:, 0] = v * T * sk
    qf[:, 2] = q_stand[2]
    dqf[:, 0] = v
    qf[:, 6:], dqf[:, 6:], ddqf[:, 6:] = b, db / T, ddb / T**2
    C = front.compose_matrix if f.name == "full" else np.eye(12)
    q, dq, ddq = qf @ C.T, dqf @ C.T, ddqf @ C.T
    alpha = np.asarray(front.compose_alpha(alpha_f)) if f.name == "full" else alpha_f
    dq_plus = np.linalg.solve(f.relabel, dq[0])

    # Torques, forces and the connection wrench: least squares on the affine dynamics residual.
    dyn, imp = _affine_parts(f)
    terms = [_c_terms(f, q[k], dq[k]) for k in range(K)]
    stacked = jax.tree.map(lambda *a: np.stack(a), *terms)
    r0, G = (np.asarray(a) for a in dyn(stacked, q, dq, ddq))
    x = np.stack([np.linalg.lstsq(G[k], -r0[k], rcond=None)[0] for k in range(K)])
    u, lam, lam_c = x[:, :12], x[:, 12:18].reshape(K, 2, 3), x[:, 18:]
    r0, G = (np.asarray(a) for a in imp(terms[-1], q[-1], dq[-1], dq_plus))
    x = np.linalg.lstsq(G, -r0, rcond=None)[0]
    Lambda, Lambda_c = x[:6].reshape(2, 3), x[6:]
    return Variables(
        q=q,
        dq=dq,
        ddq=ddq,
        u=u,
        lam=lam,
        lam_c=lam_c,
        alpha=alpha,
        T=np.asarray(T),
        dq_plus=dq_plus,
        Lambda=Lambda,
        Lambda_c=Lambda_c,
    )


@functools.cache
def _affine_parts(f):
    """Jitted (r0, G) of the formulation's dynamics and impact residuals, both affine in their
    unknowns x: residual(x) = r0 + G x.  Dynamics: x = (u (12), lam (2, 3), lam_c), per node
    (vmapped over the nodes); impact: x = (Lambda (2, 3), Lambda_c), at the given q'+.  Cached per
    formulation, so that every guess after the first costs no tracing."""
    nc = f.n_connection
    n = f.n
    zeros = lambda *shape: jnp.zeros(shape)  # noqa: E731

    def dyn(t, q, dq, ddq):
        def r(x):
            return f.algebra(
                t,
                q,
                dq,
                ddq,
                x[:12],
                x[12:18].reshape(2, 3),
                x[18:],
                zeros(n),
                zeros(2, 3),
                zeros(nc),
            )["dynamics"]

        x0 = jnp.zeros(18 + nc)
        return r(x0), jax.jacfwd(r)(x0)

    def imp(t, q, dq, dq_plus):
        def r(x):
            return f.algebra(
                t, q, dq, dq, zeros(12), zeros(2, 3), zeros(nc), dq_plus, x[:6].reshape(2, 3), x[6:]
            )["impact"]

        x0 = jnp.zeros(6 + nc)
        return r(x0), jax.jacfwd(r)(x0)

    return jax.jit(jax.vmap(dyn)), jax.jit(imp)


def _c_terms(f, q, dq):
    """The formulation's terms from MuJoCo C (numpy), as :class:`~qdz.robot.dynamics.Terms`."""
    if f.name == "full":
        return Terms(**c_terms(f.robot.quad, q, dq))
    A = f.A
    return (Terms(**c_terms(f.robot.front, q, dq)), Terms(**c_terms(f.robot.rear, A @ q, A @ dq)))
