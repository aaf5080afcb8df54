"""Two-link arm: mass matrix, dynamics against an independent Euler–Lagrange derivation, the
errata (docs/paper-errata-and-choices.md#errata), energy, kinematics and inverse kinematics, parameter validation."""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from minattention import AffineLaw, ArmParams, TwoLinkArm, rollout
from minattention.errors import InputValueError, ShapeError, UnreachableGoalError

GRAVITIES = [0.0, 9.81]


def random_states(rng, n, q_scale=math.pi, dq_scale=10.0):
    q = rng.uniform(-q_scale, q_scale, size=(n, 2))
    dq = rng.uniform(-dq_scale, dq_scale, size=(n, 2))
    return np.concatenate([q, dq], axis=1)


# ---------------------------------------------------------------------------------------------
# An independent model: Lagrangian from the centre-of-mass kinematics of the two links.
# ---------------------------------------------------------------------------------------------


def _com_positions(p: ArmParams, q):
    """Centres of mass of link 1 and link 2 in the kinematics frame (gravity along +X)."""
    q1, q12 = q[0], q[0] + q[1]
    c1 = p.S1 * jnp.stack([jnp.cos(q1), jnp.sin(q1)])
    elbow = p.L1 * jnp.stack([jnp.cos(q1), jnp.sin(q1)])
    c2 = elbow + p.S2 * jnp.stack([jnp.cos(q12), jnp.sin(q12)])
    return c1, c2


def reference_lagrangian(p: ArmParams, q, dq):
    """L = T − V written from the links' centre-of-mass velocities (no mass matrix used).

    ``I1, I2`` are inertias about the joints (docs/paper-errata-and-choices.md#erratum-joint-inertias), so the centroidal inertias are
    ``I1 − M1 S1²`` and ``I2 − M2 S2²`` (parallel-axis theorem).
    """
    (c1, c2), (v1, v2) = jax.jvp(lambda qq: _com_positions(p, qq), (q,), (dq,))
    w1, w2 = dq[0], dq[0] + dq[1]
    kinetic = (
        0.5 * p.M1 * v1 @ v1
        + 0.5 * (p.I1 - p.M1 * p.S1**2) * w1**2
        + 0.5 * p.M2 * v2 @ v2
        + 0.5 * (p.I2 - p.M2 * p.S2**2) * w2**2
    )
    potential = -p.gravity * (p.M1 * c1[0] + p.M2 * c2[0])
    return kinetic - potential, kinetic, potential


def reference_dynamics(p: ArmParams, x, u):
    """Euler–Lagrange: d/dt ∂L/∂q̇ − ∂L/∂q = u − B q̇, solved for q̈ by autodiff."""
    q, dq = x[:2], x[2:]
    lag = lambda qq, dd: reference_lagrangian(p, qq, dd)[0]
    H = jax.hessian(lag, argnums=1)(q, dq)  # ∂²L/∂q̇²
    mixed = jax.jacfwd(jax.grad(lag, argnums=1), argnums=0)(q, dq)  # ∂/∂q (∂L/∂q̇)
    dL_dq = jax.grad(lag, argnums=0)(q, dq)
    B = jnp.asarray(p.viscosity)
    ddq = jnp.linalg.solve(H, u - B @ dq + dL_dq - mixed @ dq)
    return jnp.concatenate([dq, ddq])


@partial(jax.jit, static_argnums=0)
def batched_reference_dynamics(p: ArmParams, x, u):
    return jax.vmap(lambda a, b: reference_dynamics(p, a, b))(x, u)


# ---------------------------------------------------------------------------------------------


def test_default_parameters_put_the_hand_at_063():
    arm = TwoLinkArm()
    hand = np.asarray(arm.end_effector(jnp.zeros(4)))
    np.testing.assert_allclose(hand, [0.63, 0.0, 0.0, 0.0], atol=1e-15)
    assert arm.params.gravity == 0.0
    assert arm.state_dim == 4 and arm.control_dim == 2


@pytest.mark.parametrize("g", GRAVITIES)
def test_mass_matrix_symmetric_positive_definite(rng, g):
    arm = TwoLinkArm(gravity=g)
    q = rng.uniform(-10.0, 10.0, size=(2000, 2))
    M = np.asarray(jax.vmap(arm.mass_matrix)(jnp.asarray(q)))
    assert M.shape == (2000, 2, 2)
    np.testing.assert_array_equal(M, np.swapaxes(M, 1, 2))
    eig = np.linalg.eigvalsh(M)
    assert eig.min() > 0.0
    # It is the Hessian of the independent kinetic energy in q̇ (and does not depend on q1).
    dq0 = jnp.zeros(2)
    hess = jax.jit(jax.vmap(
        lambda qq: jax.hessian(lambda d: reference_lagrangian(arm.params, qq, d)[1])(dq0)
    ))(jnp.asarray(q[:200]))
    np.testing.assert_allclose(M[:200], np.asarray(hess), rtol=1e-13, atol=1e-15)


def test_validated_params_always_give_a_positive_definite_mass_matrix(rng):
    """ArmParams' determinant check at cos q2 = ±1 is exactly the condition for M ≻ 0."""
    q = jnp.asarray(rng.uniform(-np.pi, np.pi, size=(400, 2)))
    accepted = rejected = 0
    for _ in range(60):
        kw = dict(
            M1=rng.uniform(0.1, 3.0),
            M2=rng.uniform(0.1, 3.0),
            L1=rng.uniform(0.1, 0.6),
            L2=rng.uniform(0.1, 0.6),
            S1=rng.uniform(0.0, 0.3),
            S2=rng.uniform(0.0, 0.3),
            I1=rng.uniform(0.001, 0.1),
            I2=rng.uniform(0.001, 0.1),
        )
        h = kw["M2"] * kw["L1"] * kw["S2"]
        det_min = kw["I1"] * kw["I2"] + kw["M2"] * kw["L1"] ** 2 * kw["I2"] - h**2
        if det_min <= 0:
            with pytest.raises(InputValueError, match="not positive-definite"):
                ArmParams(**kw)
            rejected += 1
            continue
        accepted += 1
        arm = TwoLinkArm(ArmParams(**kw))
        eig = np.linalg.eigvalsh(np.asarray(jax.vmap(arm.mass_matrix)(q)))
        assert eig.min() > 0
    assert accepted > 5 and rejected > 5


@pytest.mark.parametrize("g", GRAVITIES)
def test_dynamics_equal_independent_euler_lagrange(rng, g):
    arm = TwoLinkArm(gravity=g)
    x = jnp.asarray(random_states(rng, 300))
    u = jnp.asarray(rng.uniform(-5.0, 5.0, size=(300, 2)))
    got = np.asarray(jax.vmap(arm.dynamics)(x, u, jnp.zeros(300)))
    ref = np.asarray(batched_reference_dynamics(arm.params, x, u))
    scale = np.maximum(1.0, np.abs(ref))
    assert np.max(np.abs(got - ref) / scale) < 1e-10
    # the same check with a non-symmetric viscosity matrix (B12 ≠ B21, docs/paper-errata-and-choices.md#erratum-viscosity)
    p = ArmParams(viscosity=((0.07, 0.01), (0.03, 0.02)), gravity=g)
    arm2 = TwoLinkArm(p)
    got2 = np.asarray(jax.vmap(arm2.dynamics)(x, u, jnp.zeros(300)))
    ref2 = np.asarray(batched_reference_dynamics(p, x, u))
    assert np.max(np.abs(got2 - ref2) / np.maximum(1.0, np.abs(ref2))) < 1e-10
    # and M q̈ + b = u holds to rounding
    ddq = got[:, 2:]
    M = jax.vmap(arm.mass_matrix)(x[:, :2])
    b = jax.vmap(arm.bias)(x[:, :2], x[:, 2:])
    np.testing.assert_allclose(np.einsum("kij,kj->ki", M, ddq) + b, u, atol=1e-10)


def test_errata_are_fixed_in_the_bias():
    p = ArmParams(viscosity=((0.0, 0.0), (0.0, 0.0)))
    arm = TwoLinkArm(p)
    h = p.M2 * p.L1 * p.S2
    # Erratum 1: b1's Coriolis term multiplies q̇2 (not q2). At q2 = π/2, q̇ = (0, 1):
    # -h (2·0 + 1)·q̇2·sin q2 = -h ; the printed form would give -h·q2 = -h π/2.
    b = np.asarray(arm.bias(jnp.array([0.3, np.pi / 2]), jnp.array([0.0, 1.0])))
    assert b[0] == pytest.approx(-h, rel=1e-14)
    assert abs(b[0] - (-h * np.pi / 2)) > 0.1 * h
    # b2 = h q̇1² sin q2 (no q̇2 there)
    b = np.asarray(arm.bias(jnp.array([0.3, np.pi / 2]), jnp.array([2.0, 5.0])))
    assert b[1] == pytest.approx(h * 4.0, rel=1e-14)
    assert b[0] == pytest.approx(-h * (4.0 + 5.0) * 5.0, rel=1e-14)
    # Erratum 2: gravity in b1 uses M2 S2 (not M1 S2). At q = (0, π/2): sin q1 = 0, sin q12 = 1.
    g = 9.81
    arm_g = TwoLinkArm(ArmParams(viscosity=((0.0, 0.0), (0.0, 0.0)), gravity=g))
    b = np.asarray(arm_g.bias(jnp.array([0.0, np.pi / 2]), jnp.zeros(2)))
    assert b[0] == pytest.approx(g * p.M2 * p.S2, rel=1e-14)
    assert b[1] == pytest.approx(g * p.M2 * p.S2, rel=1e-14)
    assert abs(b[0] - g * p.M1 * p.S2) > 0.1 * g * p.M2 * p.S2
    # Gravity along +X: q = 0 (hanging along +X) is an equilibrium, q1 = π/2 is pulled back.
    assert np.all(np.asarray(arm_g.dynamics(jnp.zeros(4), jnp.zeros(2))) == 0.0)
    b = np.asarray(arm_g.bias(jnp.array([np.pi / 2, 0.0]), jnp.zeros(2)))
    assert b[0] == pytest.approx(g * (p.M1 * p.S1 + p.M2 * p.L1 + p.M2 * p.S2), rel=1e-14)
    # Erratum 3: b1 carries B11 q̇1 + B12 q̇2, b2 carries B21 q̇1 + B22 q̇2.
    arm_b = TwoLinkArm(ArmParams(viscosity=((1.0, 2.0), (3.0, 4.0))))
    b = np.asarray(arm_b.bias(jnp.zeros(2), jnp.array([1.0, 10.0])))
    np.testing.assert_allclose(b, [1.0 + 20.0, 3.0 + 40.0], rtol=1e-14)


@pytest.mark.parametrize("g", GRAVITIES)
def test_energy_matches_reference_and_power_balance(rng, g):
    """E = T + V of the independent model, and dE/dt along f equals q̇ᵀ(u − B q̇)."""
    arm = TwoLinkArm(gravity=g)
    x = jnp.asarray(random_states(rng, 200))
    u = jnp.asarray(rng.uniform(-5.0, 5.0, size=(200, 2)))
    E = np.asarray(jax.vmap(arm.energy)(x))
    _, T, V = jax.jit(jax.vmap(lambda s: reference_lagrangian(arm.params, s[:2], s[2:])))(x)
    np.testing.assert_allclose(E, np.asarray(T + V), rtol=1e-13, atol=1e-13)

    def power(s, uu):
        return jax.jvp(arm.energy, (s,), (arm.dynamics(s, uu),))[1]

    got = np.asarray(jax.jit(jax.vmap(power))(x, u))
    B = np.asarray(arm.params.viscosity)
    dq = np.asarray(x[:, 2:])
    want = np.einsum("ki,ki->k", dq, np.asarray(u)) - np.einsum("ki,ij,kj->k", dq, B, dq)
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("g", GRAVITIES)
def test_energy_conserved_to_rk4_order(rng, g):
    """No damping, no torque: the rollout's energy error falls as Δt⁴ (fit over 4 step sizes)."""
    arm = TwoLinkArm(ArmParams(viscosity=((0.0, 0.0), (0.0, 0.0)), gravity=g))
    ts = jnp.linspace(0.0, 1.0, 21)  # Δt = 0.05 on the grid, RK4 substeps refine it
    law = AffineLaw.constant(ts, jnp.zeros((2, 4)), jnp.zeros(2))
    x0 = np.concatenate([rng.uniform(-1.0, 1.0, (6, 2)), rng.uniform(-4.0, 4.0, (6, 2))], axis=1)
    E0 = np.asarray(jax.vmap(arm.energy)(jnp.asarray(x0)))
    dts, errs = [], []
    for sub in (4, 8, 16, 32):
        states = rollout(arm, law, x0, substeps=sub).states
        E = np.asarray(jax.vmap(jax.vmap(arm.energy))(states))
        dts.append(0.05 / sub)
        errs.append(np.max(np.abs(E - E0[:, None])))
    errs = np.asarray(errs)
    assert errs[-1] > 1e-13, "error at the smallest step must stay above rounding for the fit"
    assert errs[-1] < 1e-7 * np.max(np.abs(E0))
    order = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert abs(order - 4.0) < 0.3, (order, errs)


def test_end_effector_velocity_is_time_derivative_of_position(rng):
    """Ẋ, Ẏ of φ equal finite differences of X, Y along a rollout (constant torque: smooth)."""
    arm = TwoLinkArm(gravity=9.81)
    T, t_end = 2000, 0.2
    ts = jnp.linspace(0.0, t_end, T + 1)
    h = t_end / T
    law = AffineLaw.constant(ts, np.zeros((2, 4)), rng.normal(size=2))
    x0 = random_states(rng, 4, q_scale=2.0, dq_scale=3.0)
    states = np.asarray(rollout(arm, law, x0).states)
    hand = np.asarray(arm.end_effector(jnp.asarray(states)))  # batched [..., 4] input
    assert hand.shape == (4, T + 1, 4)
    pos, vel = hand[..., :2], hand[..., 2:]
    scale = np.max(np.abs(vel))
    assert scale > 0.5
    # fourth-order centred stencil: error O(h⁴) ≈ 1e-12 here
    fd4 = (-pos[:, 4:] + 8 * pos[:, 3:-1] - 8 * pos[:, 1:-3] + pos[:, :-4]) / (12 * h)
    assert np.max(np.abs(fd4 - vel[:, 2:-2])) < 1e-10 * scale
    # second-order stencil: error falls 4x per halving of h (on h, 2h, 4h)
    errs = []
    for s in (1, 2, 4):
        P, V = pos[:, ::s], vel[:, ::s]
        errs.append(np.max(np.abs((P[:, 2:] - P[:, :-2]) / (2 * h * s) - V[:, 1:-1])))
    np.testing.assert_allclose(np.array(errs[1:]) / np.array(errs[:-1]), 4.0, rtol=0.05)
    # Paper's printed Ẏ (erratum 4: L1 q̇2 cos q1) would be far off.
    p = arm.params
    q1, q2, dq1, dq2 = (states[..., i] for i in range(4))
    dY_printed = p.L1 * dq2 * np.cos(q1) + p.L2 * (dq1 + dq2) * np.cos(q1 + q2)
    assert np.max(np.abs(fd4[..., 1] - dY_printed[:, 2:-2])) > 1e-2


def test_end_effector_batched_matches_single(rng):
    arm = TwoLinkArm()
    x = random_states(rng, 7)
    batched = np.asarray(arm.end_effector(jnp.asarray(x)))
    single = np.stack([np.asarray(arm.end_effector(jnp.asarray(s))) for s in x])
    np.testing.assert_allclose(batched, single, rtol=0, atol=1e-15)


@pytest.mark.parametrize("elbow,sign", [("down", 1.0), ("up", -1.0)])
def test_inverse_kinematics_round_trip(rng, elbow, sign):
    arm = TwoLinkArm()
    p = arm.params
    fk = jax.jit(arm.end_effector)
    for _ in range(40):
        r = rng.uniform(abs(p.L1 - p.L2) + 0.02, p.L1 + p.L2 - 0.02)
        th = rng.uniform(-np.pi, np.pi)
        hand = np.array([r * np.cos(th), r * np.sin(th), *rng.normal(size=2)])
        x = arm.inverse_kinematics(hand, elbow=elbow)
        assert isinstance(x, np.ndarray) and x.shape == (4,)
        assert np.sign(x[1]) == sign
        np.testing.assert_allclose(np.asarray(fk(jnp.asarray(x))), hand, atol=1e-11)
    # joints -> hand -> joints recovers the joint state (q1 modulo 2π)
    for _ in range(40):
        q2 = sign * rng.uniform(0.1, np.pi - 0.1)
        x = np.array([rng.uniform(-np.pi, np.pi), q2, *rng.normal(size=2)])
        back = arm.inverse_kinematics(np.asarray(fk(jnp.asarray(x))), elbow=elbow)
        dq1 = (back[0] - x[0] + np.pi) % (2 * np.pi) - np.pi
        assert abs(dq1) < 1e-10
        np.testing.assert_allclose(back[1:], x[1:], atol=1e-9)


@pytest.mark.parametrize("goal", [(-0.26, 0.40, 0.0, 0.0), (-0.32, 0.27, 0.0, 0.0)])
def test_paper_goals_reachable_with_both_elbows(goal):
    arm = TwoLinkArm()
    down = arm.inverse_kinematics(goal, elbow="down")
    up = arm.inverse_kinematics(goal, elbow="up")
    assert down[1] > 0 > up[1]
    for x in (down, up):
        np.testing.assert_allclose(np.asarray(arm.end_effector(jnp.asarray(x))), goal, atol=1e-12)
        np.testing.assert_allclose(x[2:], 0.0, atol=1e-14)


@pytest.mark.parametrize(
    "hand",
    [
        (0.7, 0.0, 0.0, 0.0),  # beyond L1 + L2 = 0.63
        (0.0, 0.02, 0.0, 0.0),  # inside |L1 − L2| = 0.03
        (0.63, 0.0, 0.0, 0.0),  # on the outer boundary (singular Jacobian)
        (0.0, 0.0, 0.0, 0.0),
    ],
)
def test_inverse_kinematics_unreachable(hand):
    arm = TwoLinkArm()
    with pytest.raises(UnreachableGoalError, match=r"is unreachable: the arm reaches 0\.03 m < r < 0\.63 m"):
        arm.inverse_kinematics(hand)


def test_inverse_kinematics_bad_inputs():
    arm = TwoLinkArm()
    with pytest.raises(InputValueError, match="elbow must be 'up' or 'down', got 'left'"):
        arm.inverse_kinematics((0.3, 0.3, 0.0, 0.0), elbow="left")
    with pytest.raises(ShapeError, match=r"hand must have shape \(4\), got shape \(2,\)"):
        arm.inverse_kinematics((0.3, 0.3))
    with pytest.raises(InputValueError, match="hand contains 1 NaN"):
        arm.inverse_kinematics((0.3, np.nan, 0.0, 0.0))


@pytest.mark.parametrize(
    "kw,match",
    [
        ({"M1": 0.0}, r"ArmParams\.M1 must be a finite positive number, got 0\.0"),
        ({"L2": -0.3}, r"ArmParams\.L2 must be a finite positive number"),
        ({"I1": float("nan")}, r"ArmParams\.I1 must be a finite positive number"),
        ({"M2": float("inf")}, r"ArmParams\.M2 must be a finite positive number"),
        ({"S1": float("inf")}, r"ArmParams\.S1 must be finite"),
        ({"gravity": float("nan")}, r"ArmParams\.gravity must be finite"),
        ({"viscosity": ((0.1, 0.0),)}, r"ArmParams\.viscosity must be a finite 2x2 matrix"),
        ({"viscosity": ((0.1, np.nan), (0.0, 0.1))}, r"ArmParams\.viscosity must be a finite 2x2"),
        ({"I1": 0.001, "I2": 0.001}, r"not positive-definite \(det M <= 0"),
    ],
)
def test_arm_params_invalid_values(kw, match):
    with pytest.raises(InputValueError, match=match):
        ArmParams(**kw)


def test_arm_construction_and_pytree():
    p = ArmParams()
    assert p.viscosity == ((0.05, 0.025), (0.025, 0.05))
    arm_g = TwoLinkArm(gravity=9.81)
    assert arm_g.params == ArmParams(gravity=9.81)
    assert TwoLinkArm(p, gravity=3.0).params.M1 == p.M1
    with pytest.raises(TypeError, match="params must be an ArmParams, got dict"):
        TwoLinkArm({"M1": 1.0})
    # equality / hashing by parameters; viscosity given as a list is normalised to tuples
    assert TwoLinkArm() == TwoLinkArm(ArmParams(viscosity=[[0.05, 0.025], [0.025, 0.05]]))
    assert hash(TwoLinkArm()) == hash(TwoLinkArm(ArmParams()))
    assert TwoLinkArm() != arm_g
    leaves, treedef = jax.tree_util.tree_flatten(arm_g)
    assert leaves == []
    assert jax.tree_util.tree_unflatten(treedef, leaves) == arm_g
    # passed into jit as an argument: parameters are static, each arm gives its own dynamics
    f = jax.jit(lambda arm, x: arm.dynamics(x, jnp.zeros(2)))
    x = jnp.array([0.5, 0.2, 0.0, 0.0])
    assert not np.allclose(np.asarray(f(TwoLinkArm(), x)), np.asarray(f(arm_g, x)))
    np.testing.assert_allclose(np.asarray(f(arm_g, x)), np.asarray(arm_g.dynamics(x, jnp.zeros(2))))
