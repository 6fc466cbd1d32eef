"""Reference values from MuJoCo's C engine, and the model self-checks of ``qdz check-model``.

:func:`c_terms` computes every rigid-body term with the C engine (``mj_fullM``, ``qfrc_bias``,
``qfrc_passive``, ``mj_jacSite``, ``mj_jacDot``), independently of MJX; the tests and
``qdz check-model`` compare qdz's MJX terms with it.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from qdz.robot.model import Mechanism, Robot

#: MJX against MuJoCo C, relative to the largest entry of the C value.  Both run the same
#: recursive algorithms in float64 with a different order of operations; the measured difference
#: is below 1e-14 (see the tests), and 1e-12 leaves a wide margin while any modelling difference
#: (a wrong inertia, axis or offset) shows at 1e-6 or above.
MJX_VS_C_RTOL = 1e-12
#: Proposition 1 (the two bipeds recompose the quadruped): sums of the same products in another
#: order, so round-off only; same bound as above.
RECOMPOSE_RTOL = 1e-12
#: Decomposed against full solves of eqs. (1)/(2) and (3)-(7)/(19): two different linear systems
#: with the same solution.  A backward-stable solve has forward error ~ cond(K) * eps; the
#: condition numbers of these KKT matrices at random Vision 60 states are up to ~1e6, so
#: round-off reaches ~1e-10 relative; 1e-8 is the bound.
SOLVE_RTOL = 1e-8


def rel_err(a, b) -> float:
    """max |a - b| relative to the largest |b| (absolute where all |b| < 1)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return (
        float(np.max(np.abs(a - b)) / max(np.max(np.abs(b), initial=0.0), 1.0)) if b.size else 0.0
    )


def c_terms(mech: Mechanism, q: np.ndarray, dq: np.ndarray) -> dict[str, np.ndarray]:
    """The terms of :class:`qdz.robot.dynamics.Terms` from MuJoCo's C engine, in the mechanism's
    coordinates: D (n, n), H (n,), p (k, 3), J (k, 3, n), Jdot_dq (k, 3)."""
    m = mech.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = mech.to_qpos(q)
    d.qvel[:] = mech.to_qpos(dq)
    mujoco.mj_forward(m, d)
    idx = mech.qpos_of
    D = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, D)
    J, Jd, p = [], [], []
    for s in mech.point_sites:
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jp, jr, s)
        jdp, jdr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacDot(m, d, jdp, jdr, d.site_xpos[s], m.site_bodyid[s])
        J.append(jp[:, idx])
        Jd.append(jdp @ d.qvel)
        p.append(d.site_xpos[s].copy())
    return {
        "D": D[np.ix_(idx, idx)],
        "H": (d.qfrc_bias - d.qfrc_passive)[idx],
        "p": np.array(p),
        "J": np.array(J).reshape(len(p), 3, len(idx)),
        "Jdot_dq": np.array(Jd).reshape(len(p), 3),
    }


def random_states(robot: Robot, count: int, seed: int = 0):
    """Seeded random quadruped states: q (count, 18) with joints inside their limits (or within
    +-pi/2 where unlimited), base inside a 1 m box and angles within +-0.5 rad, dq (count, 18) in
    +-1.5 per coordinate, u (count, 12) inside the torque limits."""
    rng = np.random.default_rng(seed)
    lo = np.clip(robot.joint_range[:, 0], -np.pi / 2, None)
    hi = np.clip(robot.joint_range[:, 1], None, np.pi / 2)
    base = np.concatenate(
        [rng.uniform(-0.5, 0.5, (count, 3)), rng.uniform(-0.5, 0.5, (count, 3))], 1
    )
    joints = rng.uniform(lo, hi, (count, 12))
    q = np.concatenate([base, joints], 1)
    dq = rng.uniform(-1.5, 1.5, (count, 18))
    lim = np.where(np.isfinite(robot.torque_limit), robot.torque_limit, 50.0)
    u = rng.uniform(-lim, lim, (count, 12))
    return q, dq, u


@dataclasses.dataclass(frozen=True)
class Check:
    """One self-check: its name, the largest error found, and the tolerance it must meet."""

    name: str
    error: float
    tol: float

    @property
    def passed(self) -> bool:
        return bool(np.isfinite(self.error) and self.error <= self.tol)


def run_checks(robot: Robot, count: int = 5, seed: int = 0) -> list[Check]:
    """Compare qdz's dynamics with MuJoCo C and with themselves across the decomposition at
    ``count`` random states; see the tolerance constants of this module."""
    import jax
    import jax.numpy as jnp

    from qdz.robot import decomposition as dc
    from qdz.robot import dynamics as dyn

    @jax.jit
    @jax.vmap
    def evaluate(q, dq, u):
        t = dyn.terms(robot.quad, q, dq)
        bt = dc.biped_terms(robot, q, dq)
        full = dyn.constrained_dynamics_from_terms(t, jnp.asarray(robot.quad.B) @ u, (1, 2))
        dec = dc.decomposed_dynamics(robot, q, dq, u, (1, 2))
        imp = dyn.impact_map(robot.quad, q, dq, (0, 3))
        dimp = dc.decomposed_impact(robot, q, dq, (0, 3))
        mirrored = dyn.points(robot.quad, jnp.asarray(robot.relabel) @ q)
        return t, bt, dc.recompose(robot, bt), full, dec[:2], imp, dimp[:2], mirrored

    q, dq, u = random_states(robot, count, seed)
    t, bt, tc, full, dec, imp, dimp, mirrored = jax.device_get(evaluate(q, dq, u))
    errs: dict[str, float] = {}

    def worst(name, a, b):
        errs[name] = max(errs.get(name, 0.0), rel_err(a, b))

    for i in range(count):
        ref = c_terms(robot.quad, q[i], dq[i])
        for key in ref:
            worst(f"quadruped {key}: MJX vs MuJoCo C", getattr(t, key)[i], ref[key])
        for which, tb in (("front", bt.front), ("rear", bt.rear)):
            idx = getattr(robot, f"{which}_coords")
            ref_b = c_terms(robot.biped(which), q[i][idx], dq[i][idx])
            for key in ("D", "H", "J"):
                worst(f"{which} biped {key}: MJX vs MuJoCo C", getattr(tb, key)[i], ref_b[key])
        for key in ("D", "H", "J", "Jdot_dq"):
            worst(f"Proposition 1: bipeds recompose {key}", getattr(tc, key)[i], getattr(t, key)[i])
        worst("OL-Dyn (3)-(7) = eq. (1): accelerations", dec[0][i], full[0][i])
        worst("OL-Dyn (3)-(7) = eq. (1): toe forces", dec[1][i], full[1][i])
        worst("impact (19) = impact (2): velocities", dimp[0][i], imp[0][i])
        worst("impact (19) = impact (2): impulses", dimp[1][i], imp[1][i])
        # Relabeling R is the world reflection y -> -y with legs 0<->2, 1<->3 swapped.
        worst(
            "relabeling R: toes of R q mirror the toes of q",
            mirrored[i][[2, 3, 0, 1]],
            t.p[i] * np.array([1.0, -1.0, 1.0]),
        )
    checks = []
    for name, err in errs.items():
        tol = (
            MJX_VS_C_RTOL
            if "MuJoCo C" in name or "relabeling" in name
            else RECOMPOSE_RTOL
            if "Proposition" in name
            else SOLVE_RTOL
        )
        checks.append(Check(name, err, tol))
    checks.append(
        Check("relabeling: R R = I", rel_err(robot.relabel @ robot.relabel, np.eye(18)), 0.0)
    )
    return checks
