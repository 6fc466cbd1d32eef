"""Robot parameters as traced inputs (qdz.robot.params): MJX at moved parameters against MuJoCo's C
engine with the same parameters written into its model, Proposition 1 at moved parameters, the
named parameters' directions, and the gait NLP with the robot traced."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import ROOT

import qdz
from qdz.robot import decomposition as dc
from qdz.robot import dynamics as dyn
from qdz.robot import params as rp
from qdz.robot.reference import MJX_VS_C_RTOL, RECOMPOSE_RTOL, c_terms, rel_err

#: States of the session's random set compared here (the MJX-against-C tests of test_dynamics.py
#: use all 20 at the robot's own parameters; 5 cover every term at moved ones).
STATES = 5
#: A move of every kind of parameter at once: the trunk 2 kg heavier with its centre of mass
#: shifted, every body's inertia 20 % larger, the lower legs 3 cm longer, one hip 1 cm forward.
TRUNK_MASS, TRUNK_COM, INERTIA_SCALE, LEG, HIP = 2.0, (0.02, -0.01, 0.005), 1.2, 0.03, 0.01
#: The gait NLP's values with the robot traced at its own parameters against the programs with it
#: as constants: the same operations, so round-off only (measured 0); 1e-13 of the largest value
#: leaves room for XLA folding the constants in another order.
TRACED_RTOL = 1e-13
#: jax.jvp of the NLP's constraints along a robot parameter against central differences of step
#: 1e-6 (of a parameter of size 0.03 to 20): truncation ~h^2 |f'''| ~1e-12 and round-off
#: ~eps |f| / h ~1e-9 of the largest derivative (measured 1e-10), so 1e-7.
FD_STEP, FD_RTOL = 1e-6, 1e-7
#: The NLP's values are taken at its guess plus this much seeded noise (rad, m, ... per entry).
Z_NOISE = 0.05


def moved(robot, lateral: bool = True) -> rp.RobotParams:
    """The robot's parameters moved by every kind of change at once (TRUNK_MASS ... HIP; the
    trunk's lateral centre of mass and the hip, which break the robot's left/right symmetry, only
    with ``lateral``)."""
    m = robot.quad.mj_model
    p = rp.nominal(robot)
    d = lambda name: rp.parameter_direction(robot, name)  # noqa: E731
    trunk = robot.config.trunk
    steps = [(d("trunk_mass"), TRUNK_MASS), (d("lower_leg_length"), LEG)]
    steps += [(d(f"com_{a}[{trunk}]"), x) for a, x in zip("xyz", TRUNK_COM)]
    if lateral:
        hip = m.body(int(m.jnt_bodyid[m.joint(robot.joint_names[0]).id])).name
        steps.append((d(f"pos_x[{hip}]"), HIP))
    else:
        steps[-2] = (steps[-2][0], 0.0)  # com_y
    for direction, x in steps:
        p = jax.tree.map(lambda a, b, x=x: a + x * b, p, direction)
    return p.replace(body_inertia=p.body_inertia * INERTIA_SCALE)


@pytest.fixture(scope="module")
def at_moved(robot, states):
    """MJX's quadruped and biped terms at the moved parameters, for the first STATES states."""
    q, dq = (jnp.asarray(x[:STATES]) for x in states[:2])
    p = moved(robot)
    fi, ri = robot.front_coords, robot.rear_coords

    @jax.jit
    @jax.vmap
    def evaluate(q, dq):
        quad = dyn.terms(robot.quad, q, dq, rp.model_of(robot.quad, robot.quad, p))
        fields = tuple(rp.fields_of(robot.quad, m, p) for m in (robot.front, robot.rear))
        front, rear = dyn.paired_terms(
            robot.front, robot.rear, q[fi], dq[fi], q[ri], dq[ri], fields
        )
        return quad, dc.recompose(robot, dc.BipedTerms(front=front, rear=rear))

    quad, recomposed = jax.tree.map(np.asarray, evaluate(q, dq))
    return dict(p=p, q=np.asarray(q), dq=np.asarray(dq), quad=quad, recomposed=recomposed)


@pytest.mark.parametrize("key", ["D", "H", "p", "J", "Jdot_dq"])
def test_terms_at_moved_parameters_match_mujoco_c(robot, at_moved, key):
    """MJX with the parameters traced in, against the C engine with them written into its model."""
    fields = rp.fields_of(robot.quad, robot.quad, at_moved["p"])
    mech = dataclasses.replace(robot.quad, mj_model=rp.c_model(robot.quad, fields))
    for i in range(STATES):
        ref = c_terms(mech, at_moved["q"][i], at_moved["dq"][i])[key]
        err = rel_err(getattr(at_moved["quad"], key)[i], ref)
        assert err <= MJX_VS_C_RTOL, f"{key} at state {i}: MJX vs C rel err {err:.2e}"
    nominal = c_terms(robot.quad, at_moved["q"][0], at_moved["dq"][0])[key]
    assert rel_err(getattr(at_moved["quad"], key)[0], nominal) > 1e3 * MJX_VS_C_RTOL, (
        "the move changes the terms"
    )


@pytest.mark.parametrize("key", ["D", "H", "p", "J", "Jdot_dq"])
def test_bipeds_recompose_the_quadruped_at_moved_parameters(at_moved, key):
    """Proposition 1 holds at any parameters: each biped sees the quadruped's through its own body
    ids with half the trunk, so the two sum to the quadruped."""
    for i in range(STATES):
        err = rel_err(getattr(at_moved["recomposed"], key)[i], getattr(at_moved["quad"], key)[i])
        assert err <= RECOMPOSE_RTOL, f"{key} at state {i}: rel err {err:.2e}"


def test_named_parameters_move_what_they_name(robot):
    m = robot.quad.mj_model
    trunk = m.body(robot.config.trunk).id
    d = rp.parameter_direction(robot, "trunk_mass")
    assert float(d.body_mass[trunk]) == 1.0 and float(jnp.sum(jnp.abs(d.body_mass))) == 1.0
    d = rp.parameter_direction(robot, "trunk_com_z")
    np.testing.assert_array_equal(d.body_ipos[trunk], [0.0, 0.0, 1.0])
    d = rp.parameter_direction(robot, f"com_y[{robot.config.trunk}]")
    np.testing.assert_array_equal(d.body_ipos[trunk], [0.0, 1.0, 0.0])
    with pytest.raises(qdz.InputError, match="not a robot parameter"):
        rp.parameter_direction(robot, "wing_span")
    with pytest.raises(qdz.InputError, match="no body 'tail'"):
        rp.parameter_direction(robot, "mass[tail]")


def _foot_body_robot(tmp_path):
    """qd12 with each contact site moved onto a child body of the calf (a foot body), the MJCF
    layout where lower_leg_length moves a body instead of a site."""
    asset = (ROOT / "assets" / "qd12" / "qd12.xml").read_text()
    for leg in ("FR", "FL", "RR", "RL"):
        old = (
            f'<geom name="{leg}" class="foot"/>\n'
            f'            <site name="{leg}_foot" class="foot_site"/>'
        )
        new = (
            f'<body name="{leg}_foot_body" pos="0 0 -0.1"><geom name="{leg}" class="foot"'
            f' pos="0 0 -0.113"/><site name="{leg}_foot" class="foot_site" pos="0 0 -0.113"/>'
            "</body>"
        )
        assert old in asset, leg
        asset = asset.replace(old, new)
    (tmp_path / "qd12_feet.xml").write_text(asset)
    cfg = (ROOT / "configs" / "robots" / "qd12.yaml").read_text()
    cfg = cfg.replace("../../assets/qd12/qd12.xml", str(tmp_path / "qd12_feet.xml"))
    (tmp_path / "qd12_feet.yaml").write_text(cfg)
    return qdz.load_robot(tmp_path / "qd12_feet.yaml")


@pytest.mark.parametrize("layout", ["site on the knee's body", "foot body"])
def test_lower_leg_length_moves_each_contact_point_away_from_its_knee(robot, tmp_path, layout):
    """A unit of lower_leg_length lengthens every leg's knee-to-contact distance by 1 m (measured
    by the C engine's kinematics of the moved model), whether the contact site sits on the
    knee's body (the Vision 60) or on a body below it."""
    r = robot if layout.startswith("site") else _foot_body_robot(tmp_path)
    p = jax.tree.map(
        lambda a, b: a + LEG * b, rp.nominal(r), rp.parameter_direction(r, "lower_leg_length")
    )
    fields = rp.fields_of(r.quad, r.quad, p)
    before = rp.lower_leg_length(r)
    after = rp.lower_leg_length(r, rp.c_model(r.quad, fields))
    np.testing.assert_allclose(after - before, LEG, rtol=0, atol=1e-12)


@pytest.fixture(scope="module")
def small_nlp(robot):
    from qdz.gait.guess import initial_guess
    from qdz.gait.nlp import GaitNLP
    from qdz.gait.spec import load_spec

    spec = load_spec(ROOT / "configs" / "paper" / "gait1.yaml").replace(nodes=3)
    nlp = GaitNLP.from_spec(robot, spec)
    z = jnp.asarray(nlp.layout.ravel(initial_guess(nlp, spec.params(robot), 0.45)), float)
    # Off the guess, whose level trunk leaves the terms flat along some parameters (its
    # centre of mass' height moves no gravity torque at zero pitch).
    z = z + Z_NOISE * jnp.asarray(np.random.default_rng(0).standard_normal(z.shape))
    return nlp, spec, z


def test_gait_nlp_with_the_robot_traced(robot, small_nlp):
    """The NLP's constraints and residual with the robot traced: at its own parameters the values
    of the programs with the robot as constants; one program for any parameters; and jax.jvp
    along each named parameter equal to central differences."""
    nlp, spec, z = small_nlp
    const, traced = spec.params(robot), spec.params(robot, traced_robot=True)
    traces = []

    def values(z, p):
        traces.append(1)
        return jnp.concatenate([nlp.eq(z, p), nlp.ineq(z, p), nlp.residual(z, p)])

    fn = jax.jit(values)
    ref = fn(z, const)
    assert rel_err(fn(z, traced), ref) <= TRACED_RTOL
    heavier = traced.replace(robot=moved(robot))
    assert rel_err(fn(z, heavier), ref) > 1e-6
    assert len(traces) == 2, "one program with the robot as constants, one for any robot"
    zero = jax.tree.map(jnp.zeros_like, traced)
    for name in rp.NAMED:
        d = zero.replace(robot=rp.parameter_direction(robot, name))
        _, jvp = jax.jvp(lambda p: fn(z, p), (traced,), (d,))
        step = lambda s: jax.tree.map(lambda a, b: a + s * FD_STEP * b, traced, d)  # noqa: E731
        fd = (fn(z, step(1.0)) - fn(z, step(-1.0))) / (2 * FD_STEP)
        scale = float(jnp.max(jnp.abs(fd)))
        assert scale > 0, name
        err = float(jnp.max(jnp.abs(jvp - fd))) / scale
        assert err <= FD_RTOL, (name, err, scale)
    assert len(traces) == 2, "the derivatives and the differences reuse the one program"


#: A robot written at moved parameters and loaded back: MjSpec.to_xml prints 6 significant digits,
#: so a field comes back within half a unit of its 6th digit, 5e-6 of its size (measured 3.3e-6
#: on an inertia); a field written to the wrong body or frame is off by its change, 1e-2 or more.
WRITTEN_RTOL = 5e-6


def test_a_robot_written_at_moved_parameters_loads_back_with_them(robot, tmp_path):
    p = moved(robot, lateral=False)  # a robot config must stay left/right symmetric
    cfg = rp.write_robot(robot, p, tmp_path, name="vision60_moved")
    back = qdz.load_robot(cfg)
    for field in rp.FIELDS:
        got, want = getattr(rp.nominal(back), field), getattr(p, field)
        np.testing.assert_allclose(got, want, rtol=WRITTEN_RTOL, atol=1e-15, err_msg=field)
    np.testing.assert_allclose(
        rp.lower_leg_length(back), rp.lower_leg_length(robot) + LEG, rtol=WRITTEN_RTOL
    )
    with pytest.raises(qdz.InputError, match="exists"):
        rp.write_robot(robot, p, tmp_path, name="vision60_moved")


def test_sensitivity_directions_include_the_robot_when_it_is_traced(robot):
    """``qdz sensitivity --robot``: the spec's directions and the robot's named ones, each a
    GaitParams of the traced parameters' structure (so that they stack into one program's
    argument); without the robot traced, the spec's alone."""
    from qdz.gait.spec import load_spec
    from qdz.workflows.sensitivity import directions

    spec = load_spec(ROOT / "configs" / "paper" / "gait4.yaml")
    plain = directions(spec, spec.params(robot), robot)
    assert not set(rp.NAMED) & set(plain)
    p = spec.params(robot, traced_robot=True)
    dirs = directions(spec, p, robot)
    assert set(dirs) == set(plain) | set(rp.NAMED)
    tree = jax.tree.structure(p)
    assert all(jax.tree.structure(d) == tree for d in dirs.values())
    leg = dirs["lower_leg_length"]
    assert float(leg.clearance_min) == 0.0 and float(jnp.sum(jnp.abs(leg.robot.site_pos))) > 0
    assert float(jnp.sum(jnp.abs(dirs["clearance"].robot.site_pos))) == 0.0
