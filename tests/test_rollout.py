"""Particle rollouts under a sampled-data affine law: shapes, RK4 in closed form for linear
systems, the discrete Liouville log-density (exact and in the Δt → 0 limit), substeps,
jit / vmap / grad through rollouts, and input validation."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from minattention import AffineLaw, LinearSystem, TwoLinkArm, closed_loop_divergence, linearize, rollout
from minattention.errors import InputValueError, ShapeError
from minattention.simulate import RolloutResult, rk4_step, step

# ---------------------------------------------------------------------------------------------
# Independent closed form of one sampled-data RK4 interval for ẋ = A x + B u, u = K x_k + v.
#   one RK4 step of length h with u held:  y ↦ E y + h F B u,
#   E = I + Z + Z²/2 + Z³/6 + Z⁴/24,  F = I + Z/2 + Z²/6 + Z³/24,  Z = h A;
#   s substeps:  x_{k+1} = E^s x_k + G u,  G = Σ_{j<s} E^j h F B;  so M_k = E^s + G K_k.
# ---------------------------------------------------------------------------------------------


def rk4_affine_map(A, B, dt, substeps=1):
    n = A.shape[0]
    h = dt / substeps
    Z = h * A
    I = np.eye(n)
    Z2 = Z @ Z
    Z3 = Z2 @ Z
    E = I + Z + Z2 / 2 + Z3 / 6 + Z3 @ Z / 24
    F = I + Z / 2 + Z2 / 6 + Z3 / 24
    G1 = h * F @ B
    Es = np.linalg.matrix_power(E, substeps)
    G = sum(np.linalg.matrix_power(E, j) for j in range(substeps)) @ G1
    return Es, G


def linear_reference(A, B, ts, K, v, x0, substeps=1):
    """States [T+1, n] and −Σ log|det M_k| [T+1] computed in NumPy from the closed form."""
    xs, logs = [x0], [0.0]
    for k in range(len(ts) - 1):
        Es, G = rk4_affine_map(A, B, ts[k + 1] - ts[k], substeps)
        M = Es + G @ K[k]
        xs.append(M @ xs[-1] + G @ v[k])
        logs.append(logs[-1] - np.log(abs(np.linalg.det(M))))
    return np.array(xs), np.array(logs)


@pytest.fixture
def linear_case(rng):
    n, m, T = 3, 2, 12
    A = rng.normal(scale=1.5, size=(n, n))
    B = rng.normal(size=(n, m))
    ts = np.concatenate([[0.0], np.cumsum(rng.uniform(0.02, 0.08, T))])  # non-uniform grid
    K = rng.normal(scale=2.0, size=(T + 1, m, n))
    v = rng.normal(size=(T + 1, m))
    x0s = rng.normal(size=(5, n))
    return A, B, ts, K, v, x0s


def test_rollout_shapes_and_controls(rng):
    arm = TwoLinkArm()
    T, N = 6, 5
    ts = np.linspace(0.0, 0.3, T + 1)
    law = AffineLaw(ts, rng.normal(size=(T + 1, 2, 4)), rng.normal(size=(T + 1, 2)))
    x0s = rng.normal(scale=0.3, size=(N, 4))
    res = rollout(arm, law, x0s, with_log_density=True)
    assert isinstance(res, RolloutResult)
    assert res.states.shape == (N, T + 1, 4)
    assert res.controls.shape == (N, T, 2)
    assert res.log_density_change.shape == (N, T + 1)
    assert res.states.dtype == res.controls.dtype == res.log_density_change.dtype == jnp.float64
    np.testing.assert_array_equal(np.asarray(res.states[:, 0]), x0s)
    np.testing.assert_array_equal(np.asarray(res.log_density_change[:, 0]), 0.0)
    # controls are the held u_k = K_k x_k + v_k
    S, K, v = np.asarray(res.states), np.asarray(law.K), np.asarray(law.v)
    want_u = np.einsum("kmn,pkn->pkm", K[:-1], S[:, :-1]) + v[:-1]
    np.testing.assert_allclose(np.asarray(res.controls), want_u, rtol=1e-13, atol=1e-13)
    # each interval is one RK4 step with u held
    for k in (0, T - 1):
        nxt = jax.vmap(lambda x, u: rk4_step(arm, x, u, ts[k], ts[k + 1] - ts[k]))(S[:, k], want_u[:, k])
        np.testing.assert_allclose(S[:, k + 1], np.asarray(nxt), rtol=1e-13, atol=1e-13)
    # same states without the log density, which is then None
    res2 = rollout(arm, law, x0s)
    assert res2.log_density_change is None
    np.testing.assert_allclose(np.asarray(res2.states), S, rtol=1e-14, atol=1e-14)
    # one state [n] is one particle; integer input is accepted
    one = rollout(arm, law, x0s[2])
    assert one.states.shape == (1, T + 1, 4)
    np.testing.assert_allclose(np.asarray(one.states[0]), S[2], rtol=1e-14, atol=1e-14)
    assert rollout(arm, law, np.zeros((1, 4), dtype=int)).states.dtype == jnp.float64


def test_rk4_step_and_step_closed_form_linear(rng):
    A = rng.normal(size=(3, 3))
    B = rng.normal(size=(3, 2))
    sys = LinearSystem(A, B)
    x, K, v = rng.normal(size=3), rng.normal(size=(2, 3)), rng.normal(size=2)
    dt = 0.3
    E, G = rk4_affine_map(A, B, dt)
    u = K @ x + v
    np.testing.assert_allclose(np.asarray(rk4_step(sys, x, u, 0.0, dt)), E @ x + G @ u, rtol=1e-13)
    np.testing.assert_allclose(np.asarray(step(sys, x, K, v, 0.0, dt)), (E + G @ K) @ x + G @ v, rtol=1e-13)
    Es, Gs = rk4_affine_map(A, B, dt, 5)
    np.testing.assert_allclose(np.asarray(step(sys, x, K, v, 0.0, dt, 5)), (Es + Gs @ K) @ x + Gs @ v, rtol=1e-13)
    # RK4 is exact to fourth order: one step agrees with expm to O(dt⁵)
    from scipy.linalg import expm

    np.testing.assert_allclose(E, expm(dt * A), atol=10 * np.max(np.abs(dt * A)) ** 5)


@pytest.mark.parametrize("substeps", [1, 3])
def test_linear_log_density_equals_closed_form_determinants(linear_case, substeps):
    A, B, ts, K, v, x0s = linear_case
    res = rollout(LinearSystem(A, B), AffineLaw(ts, K, v), x0s, substeps=substeps, with_log_density=True)
    ref_logs = None
    for p, x0 in enumerate(x0s):
        xs, logs = linear_reference(A, B, ts, K, v, x0, substeps)
        np.testing.assert_allclose(np.asarray(res.states[p]), xs, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.asarray(res.log_density_change[p]), logs, rtol=0, atol=1e-12)
        ref_logs = logs
    assert np.max(np.abs(ref_logs)) > 0.1  # the volume really changes along the way


def test_linear_log_density_converges_to_minus_integral_of_trace(rng):
    """−Σ log|det M_k| → −∫ tr(A + B K(t)) dt, first order in Δt; K ≠ 0 matters."""
    A = rng.normal(size=(3, 3))
    B = rng.normal(size=(3, 2))
    K0, K1 = rng.normal(size=(2, 3)), rng.normal(size=(2, 3))
    t_end = 1.0
    exact = -(t_end * np.trace(A + B @ K0) + np.trace(B @ K1) * (1 - np.cos(t_end)))
    open_loop = -t_end * np.trace(A)
    sys = LinearSystem(A, B)
    errs = []
    for T in (10, 20, 40, 80):
        ts = np.linspace(0.0, t_end, T + 1)
        law = AffineLaw(ts, K0 + np.sin(ts)[:, None, None] * K1, np.ones((T + 1, 2)))
        ld = np.asarray(rollout(sys, law, np.zeros((1, 3)), with_log_density=True).log_density_change)
        errs.append(abs(ld[0, -1] - exact))
    errs = np.asarray(errs)
    np.testing.assert_allclose(errs[:-1] / errs[1:], 2.0, rtol=0.15)
    assert errs[-1] < 0.05 * abs(exact - open_loop)
    assert abs(exact - open_loop) > 0.5  # the feedback's share of the volume change


def test_arm_log_density_converges_to_closed_loop_divergence_integral():
    """For the arm, the sampled-data log density tends to −∫ ∇ₓ·f(x, K x + v) dt along the
    trajectory (first order in Δt), which differs from −∫ tr(∂f/∂x) dt (the feedback term)."""
    arm = TwoLinkArm(gravity=9.81)
    t_end = 0.4
    K0 = -np.array([[3.0, 0.5, 0.06, 0.01], [0.5, 2.0, 0.01, 0.04]])
    v0 = np.array([1.0, -0.5])
    x0 = np.array([[0.3, 0.8, 0.5, -1.0]])

    def make_law(T):
        ts = np.linspace(0.0, t_end, T + 1)
        Ks = K0 * (1.0 + 0.5 * np.sin(4 * ts))[:, None, None]
        return AffineLaw(ts, Ks, np.broadcast_to(v0, (T + 1, 2)))

    # reference: trapezoid of the divergence along a fine-grid trajectory
    T_fine = 2000
    fine = make_law(T_fine)
    xs = rollout(arm, fine, x0).states[0]
    div = jax.jit(jax.vmap(lambda x, K: closed_loop_divergence(arm, x, K, jnp.asarray(v0))))(xs, fine.K)
    trA = jax.jit(jax.vmap(lambda x, K: jnp.trace(linearize(arm, x, K @ x + v0).A)))(xs, fine.K)
    dt = t_end / T_fine
    exact = -float(np.sum((div[1:] + div[:-1]) / 2) * dt)
    open_loop = -float(np.sum((trA[1:] + trA[:-1]) / 2) * dt)
    assert abs(exact - open_loop) > 1.0  # the feedback's share of the volume change
    lds = []
    for T in (20, 40, 80):
        ld = rollout(arm, make_law(T), x0, with_log_density=True).log_density_change
        lds.append(float(ld[0, -1]))
    errs = np.abs(np.asarray(lds) - exact)
    np.testing.assert_allclose(errs[:-1] / errs[1:], 2.0, rtol=0.1)
    # Richardson extrapolation of the first-order sequence lands on the integral
    assert abs(2 * lds[2] - lds[1] - exact) < 0.02 * abs(exact - open_loop)


def test_substeps_converge_at_fourth_order(rng):
    """On the paper's grid (40 intervals of 12.5 ms) the states converge as (Δt/substeps)⁴."""
    arm = TwoLinkArm(gravity=9.81)
    ts = np.linspace(0.0, 0.5, 41)
    law = AffineLaw.constant(ts, -np.array([[2.0, 0.0, 0.2, 0.0], [0.0, 1.0, 0.0, 0.1]]), np.array([0.5, -0.5]))
    x0s = np.concatenate([rng.uniform(-1, 1, (4, 2)), rng.uniform(-3, 3, (4, 2))], axis=1)
    ref = rollout(arm, law, x0s, substeps=32).states
    errs = []
    for s in (1, 2, 4):
        errs.append(float(jnp.max(jnp.abs(rollout(arm, law, x0s, substeps=s).states - ref))))
    errs = np.asarray(errs)
    orders = np.log2(errs[:-1] / errs[1:])
    assert np.all(np.abs(orders - 4.0) < 0.2), (errs, orders)
    assert 1e-9 < errs[-1] < 1e-5
    # substeps=s is the composition of s RK4 steps with the control held at u_k
    res2 = rollout(arm, law, x0s, substeps=2)
    x, K, v = x0s[0], np.asarray(law.K[0]), np.asarray(law.v[0])
    u = K @ x + v
    h = 0.0125 / 2
    y = rk4_step(arm, rk4_step(arm, jnp.asarray(x), u, 0.0, h), u, h, h)
    np.testing.assert_allclose(np.asarray(res2.states[0, 1]), np.asarray(y), rtol=1e-13, atol=1e-13)


class _Clock:
    """ẋ = (t³, u): explicitly time-dependent (a plain, non-pytree class)."""

    state_dim, control_dim = 2, 1

    def dynamics(self, x, u, t):
        return jnp.stack([t**3, u[0]])


@pytest.mark.parametrize("substeps", [1, 3])
def test_rollout_passes_stage_times(substeps):
    """RK4 integrates a cubic in t exactly (Simpson), so x1(t_k) = x1(t_0) + (t_k⁴ − t_0⁴)/4 holds
    to rounding only if every stage and substep sees its own time t_k + c·h."""
    ts = np.array([0.3, 0.35, 0.5, 0.9, 1.0, 1.6])
    law = AffineLaw(ts, np.zeros((6, 1, 2)), np.full((6, 1), 2.0))
    res = rollout(_Clock(), law, np.array([[1.0, -1.0]]), substeps=substeps)
    x = np.asarray(res.states[0])
    np.testing.assert_allclose(x[:, 0], 1.0 + (ts**4 - ts[0] ** 4) / 4, rtol=0, atol=1e-14)
    np.testing.assert_allclose(x[:, 1], -1.0 + 2.0 * (ts - ts[0]), rtol=0, atol=1e-14)


def test_rollout_under_jit_with_law_built_from_tracers(rng):
    arm = TwoLinkArm()
    ts = np.linspace(0.0, 0.2, 5)
    K = rng.normal(size=(5, 2, 4))
    v = rng.normal(size=(5, 2))
    x0s = rng.normal(scale=0.3, size=(3, 4))

    @jax.jit
    def final_states(K, v, x0s):
        res = rollout(arm, AffineLaw(ts, K, v), x0s)
        return res.states[:, -1], res.controls[:, -1]

    got = final_states(K, v, x0s)
    ref = rollout(arm, AffineLaw(ts, K, v), x0s)
    np.testing.assert_allclose(np.asarray(got[0]), np.asarray(ref.states[:, -1]), rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(np.asarray(got[1]), np.asarray(ref.controls[:, -1]), rtol=1e-12, atol=1e-13)
    # a different law gives a different answer from the same compiled function
    got2 = final_states(K, v + 1.0, x0s)
    assert not np.allclose(np.asarray(got2[0]), np.asarray(got[0]))


def test_vmap_over_a_batch_of_laws(rng):
    arm = TwoLinkArm()
    ts = np.linspace(0.0, 0.2, 5)
    laws = [AffineLaw(ts, rng.normal(size=(5, 2, 4)), rng.normal(size=(5, 2))) for _ in range(3)]
    batch = jax.tree_util.tree_map(lambda *leaves: jnp.stack(leaves), *laws)
    assert isinstance(batch, AffineLaw) and batch.K.shape == (3, 5, 2, 4)
    x0s = rng.normal(scale=0.3, size=(2, 4))
    states = jax.vmap(lambda law: rollout(arm, law, x0s).states)(batch)
    assert states.shape == (3, 2, 5, 4)
    for i, law in enumerate(laws):
        np.testing.assert_allclose(np.asarray(states[i]), np.asarray(rollout(arm, law, x0s).states), rtol=1e-12, atol=1e-13)


def test_grad_through_rollout_wrt_feedforward(rng):
    arm = TwoLinkArm(gravity=9.81)
    ts = np.linspace(0.0, 0.2, 6)
    K = rng.normal(size=(6, 2, 4))
    v = rng.normal(size=(6, 2))
    x0s = rng.normal(scale=0.3, size=(3, 4))
    goal = jnp.array([-0.26, 0.40, 0.0, 0.0])

    def loss(v):
        res = rollout(arm, AffineLaw(ts, K, v), x0s)
        return jnp.sum((arm.end_effector(res.states[:, -1]) - goal) ** 2)

    g = np.asarray(jax.jit(jax.grad(loss))(jnp.asarray(v)))
    assert g.shape == (6, 2)
    np.testing.assert_array_equal(g[-1], 0.0)  # v_T acts on no interval
    eps = 1e-6
    for k, j in [(0, 0), (0, 1), (2, 1), (4, 0)]:
        e = np.zeros_like(v)
        e[k, j] = eps
        fd = (float(loss(v + e)) - float(loss(v - e))) / (2 * eps)
        assert g[k, j] == pytest.approx(fd, rel=1e-6, abs=1e-9)
    assert np.max(np.abs(g[:-1])) > 1e-3


def test_grad_of_linear_log_density_wrt_gain(linear_case):
    """∂/∂K_k [−Σ log|det(E + G K_j)|] = −Gᵀ M_k⁻ᵀ (closed form); the law is built from tracers."""
    A, B, ts, K, v, x0s = linear_case
    sys = LinearSystem(A, B)
    gK = jax.grad(
        lambda K: rollout(sys, AffineLaw(ts, K, v), x0s[:1], with_log_density=True).log_density_change[0, -1]
    )(jnp.asarray(K))
    for k in (0, 5, len(ts) - 2):
        Es, G = rk4_affine_map(A, B, ts[k + 1] - ts[k])
        M = Es + G @ K[k]
        np.testing.assert_allclose(np.asarray(gK[k]), -G.T @ np.linalg.inv(M).T, rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(gK[-1]), 0.0)


# ---------------------------------------------------------------------------------------------
# validation


class _BadArm:
    state_dim, control_dim = 4, 2

    def __init__(self, out):
        self._out = out

    def dynamics(self, x, u, t):
        return self._out(x, u)


def _law(T=3, m=2, n=4):
    ts = np.linspace(0.0, 0.3, T + 1)
    return AffineLaw(ts, np.zeros((T + 1, m, n)), np.zeros((T + 1, m)))


@pytest.mark.parametrize(
    "system,law,x0s,kw,exc,match",
    [
        (TwoLinkArm(), _law(), np.zeros((3, 3)), {}, ShapeError, r"x0s must have shape \(\*, 4\), got shape \(3, 3\)"),
        (TwoLinkArm(), _law(), np.zeros((2, 3, 4)), {}, ShapeError, r"x0s must have shape \(\*, 4\), got shape \(2, 3, 4\)"),
        (TwoLinkArm(), _law(), np.zeros((0, 4)), {}, ShapeError, r"x0s must hold at least one particle, got shape \(0, n\)"),
        (TwoLinkArm(), _law(), np.full((2, 4), np.nan), {}, InputValueError, r"x0s contains 8 NaN/inf value"),
        (
            TwoLinkArm(),
            _law(n=3),
            np.zeros((2, 4)),
            {},
            ShapeError,
            r"law has K of shape \[T\+1, m, n\] = \[\*, 2, 3\] but the system has m = 2 controls and n = 4 states",
        ),
        (
            TwoLinkArm(),
            _law(m=1),
            np.zeros((2, 4)),
            {},
            ShapeError,
            r"= \[\*, 1, 4\] but the system has m = 2 controls",
        ),
        (TwoLinkArm(), _law(), np.zeros((2, 4)), {"substeps": 0}, InputValueError, r"substeps must be >= 1, got 0"),
        (TwoLinkArm(), _law(), np.zeros((2, 4)), {"keep": "last"}, InputValueError,
         r"keep must be one of 'trajectory', 'final'; got 'last'"),
        (TwoLinkArm(), _law(), np.zeros((2, 4)), {"substeps": 2.0}, InputValueError, r"substeps must be an integer, got 2\.0"),
        (
            _BadArm(lambda x, u: x[:3]),
            _law(),
            np.zeros((2, 4)),
            {},
            ShapeError,
            r"_BadArm\.dynamics\(x, u, t\) must return shape \(4,\) .* got \(3,\)",
        ),
        (
            _BadArm(lambda x, u: (x > 0).astype(jnp.int32)),
            _law(),
            np.zeros((2, 4)),
            {},
            ShapeError,
            r"_BadArm\.dynamics must return floats, got dtype int32",
        ),
    ],
)
def test_rollout_rejects_bad_inputs(system, law, x0s, kw, exc, match):
    with pytest.raises(exc, match=match):
        rollout(system, law, x0s, **kw)


def test_rollout_rejects_non_law():
    with pytest.raises(TypeError, match=r"law must be an AffineLaw, got dict"):
        rollout(TwoLinkArm(), {"K": 0}, np.zeros(4))
    with pytest.raises(TypeError, match=r"lacks 'state_dim'"):
        rollout(object(), _law(), np.zeros(4))


@pytest.mark.parametrize("path", ["components", "generic"])
@pytest.mark.parametrize("plant", ["plain", "saturated_noisy"])
def test_final_only_rollout_equals_the_trajectory_end(rng, path, plant):
    """keep="final" runs the same arithmetic without storing the trajectory: x_T and the total
    log-density change equal the last entries of the full rollout to the last bit, on both
    paths, also with a saturated, noisy plant."""
    arm, n_t = TwoLinkArm(), 9
    ts = np.linspace(0.0, 0.2, n_t)
    law = AffineLaw(ts, rng.normal(scale=3.0, size=(n_t, 2, 4)), rng.normal(scale=2.0, size=(n_t, 2)))
    x0s = rng.normal(scale=0.3, size=(7, 4))
    extra = {}
    if plant == "saturated_noisy":
        extra = dict(control_limits=(np.array([-1.0, -np.inf]), np.array([1.5, 0.5])),
                     control_noise=rng.normal(scale=0.2, size=(7, n_t - 1, 2)))
    full = rollout(arm, law, x0s, with_log_density=True, path=path, **extra)
    final = rollout(arm, law, x0s, with_log_density=True, path=path, keep="final", **extra)
    assert final.states.shape == (7, 1, 4) and final.controls is None and final.log_density_change.shape == (7, 1)
    np.testing.assert_array_equal(final.states[:, -1], full.states[:, -1])
    np.testing.assert_array_equal(final.log_density_change[:, -1], full.log_density_change[:, -1])
    plain = rollout(arm, law, x0s, path=path, keep="final", **extra)
    assert plain.log_density_change is None
    np.testing.assert_array_equal(plain.states[:, -1], full.states[:, -1])
