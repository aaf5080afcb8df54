"""TV-LQR (minattention.lqr): Riccati recursions against closed forms and SciPy, input checks."""

import numpy as np
import pytest
import scipy.linalg

import minattention as ma
from minattention.errors import InputValueError, ShapeError
from minattention import paper
from minattention.lqr import step_jacobians, tvlqr


def rk4_discretisation(A, B, dt):
    """One held-control RK4 step of ẋ = Ax + Bu, written out (independent of the library)."""
    n = A.shape[0]
    h = dt
    Ad = np.eye(n) + h * A + (h * A) @ (h * A) / 2 + np.linalg.matrix_power(h * A, 3) / 6 + np.linalg.matrix_power(h * A, 4) / 24
    Bd = h * (np.eye(n) + h * A / 2 + (h * A) @ (h * A) / 6 + np.linalg.matrix_power(h * A, 3) / 24) @ B
    return Ad, Bd


def random_system(rng, n, m):
    A = rng.normal(size=(n, n)) * 0.8
    B = rng.normal(size=(n, m))
    return A, B


def zero_reference(T, n, m):
    return np.zeros((T + 1, n)), np.zeros((T, m))


def test_step_jacobians_are_the_rk4_step_matrices():
    rng = np.random.default_rng(0)
    A, B = random_system(rng, 3, 2)
    ts = np.linspace(0.0, 1.0, 11)
    X, U = rng.normal(size=(11, 3)), rng.normal(size=(10, 2))
    Ad, Bd = step_jacobians(ma.LinearSystem(A, B), ts, X, U)
    Ad_ref, Bd_ref = rk4_discretisation(A, B, 0.1)
    np.testing.assert_allclose(Ad, np.broadcast_to(Ad_ref, Ad.shape), rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(Bd, np.broadcast_to(Bd_ref, Bd.shape), rtol=1e-12, atol=1e-13)


def test_discrete_long_horizon_reaches_the_dare_solution():
    rng = np.random.default_rng(1)
    n, m, dt, T = 3, 2, 0.05, 400
    A, B = random_system(rng, n, m)
    Q = np.diag(rng.uniform(0.5, 2.0, n))
    R = np.diag(rng.uniform(0.2, 1.0, m))
    P_f = np.eye(n) * 3.0
    ts = np.linspace(0.0, dt * T, T + 1)
    res = tvlqr(ma.LinearSystem(A, B), ts, *zero_reference(T, n, m), P_f=P_f, R=R, Q=Q)
    Ad, Bd = rk4_discretisation(A, B, dt)
    P_inf = scipy.linalg.solve_discrete_are(Ad, Bd, Q * dt, R * dt)
    K_inf = -np.linalg.solve(R * dt + Bd.T @ P_inf @ Bd, Bd.T @ P_inf @ Ad)
    np.testing.assert_allclose(res.P[0], P_inf, rtol=1e-8)
    np.testing.assert_allclose(res.K[0], K_inf, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(res.P[-1], P_f)
    # Stationary gain is stabilising for the sampled-data loop.
    assert np.max(np.abs(np.linalg.eigvals(Ad + Bd @ K_inf))) < 1.0


def test_scalar_discrete_closed_form():
    # q = 0: w_k = 1/p_k obeys w_k = w_{k+1}/a² + b²/(a² r Δt), solved in closed form.
    a_c, b_c, r, p_f, dt, T = 0.7, 1.3, 0.2, 5.0, 0.1, 30
    ts = np.linspace(0.0, dt * T, T + 1)
    res = tvlqr(ma.LinearSystem([[a_c]], [[b_c]]), ts, *zero_reference(T, 1, 1), P_f=[[p_f]], R=[[r]])
    Ad, Bd = rk4_discretisation(np.array([[a_c]]), np.array([[b_c]]), dt)
    a, b = Ad[0, 0], Bd[0, 0]
    j = np.arange(T, -1, -1.0)  # steps to go at k = 0..T
    c = b**2 / (a**2 * r * dt)
    w = (1 / p_f) * a ** (-2 * j) + c * (1 - a ** (-2 * j)) / (1 - a**-2)
    np.testing.assert_allclose(res.P[:, 0, 0], 1 / w, rtol=1e-10)
    K_ref = -(b * res.P[1:, 0, 0] * a) / (r * dt + b**2 * res.P[1:, 0, 0])
    np.testing.assert_allclose(res.K[:-1, 0, 0], K_ref, rtol=1e-10)


def test_scalar_continuous_closed_form():
    # −ṗ = 2ap − b²p²/r: w = 1/p obeys ẇ = 2aw − b²/r.
    a, b, r, p_f, T = 0.7, 1.3, 0.2, 5.0, 2.0
    ts = np.linspace(0.0, T, 31)
    res = tvlqr(
        ma.LinearSystem([[a]], [[b]]), ts, *zero_reference(30, 1, 1), P_f=[[p_f]], R=[[r]],
        method="continuous",
    )
    c = b**2 / (2 * a * r)
    w = (1 / p_f - c) * np.exp(2 * a * (ts - T)) + c
    np.testing.assert_allclose(res.P[:, 0, 0], 1 / w, rtol=1e-9)
    np.testing.assert_allclose(res.K[:, 0, 0], -b * res.P[:, 0, 0] / r, rtol=1e-12)


def test_continuous_long_horizon_reaches_the_care_solution():
    rng = np.random.default_rng(2)
    n, m = 3, 2
    A, B = random_system(rng, n, m)
    Q, R = np.eye(n), np.diag([0.5, 1.5])
    ts = np.linspace(0.0, 20.0, 401)
    res = tvlqr(ma.LinearSystem(A, B), ts, *zero_reference(400, n, m), P_f=np.eye(n), R=R, Q=Q, method="continuous")
    P_inf = scipy.linalg.solve_continuous_are(A, B, Q, R)
    np.testing.assert_allclose(res.P[0], P_inf, rtol=1e-7)
    np.testing.assert_allclose(res.K[0], -np.linalg.solve(R, B.T @ P_inf), rtol=1e-7, atol=1e-9)


def test_discrete_gain_converges_to_continuous_at_first_order():
    kw = dict(P_f=[[2.0]], R=[[0.3]], Q=[[1.0]])
    sys = ma.LinearSystem([[0.7]], [[1.3]])
    errors = []
    for T in (30, 60):
        ts = np.linspace(0.0, 1.5, T + 1)
        Kd = tvlqr(sys, ts, *zero_reference(T, 1, 1), **kw).K[0]
        Kc = tvlqr(sys, ts, *zero_reference(T, 1, 1), method="continuous", **kw).K[0]
        errors.append(np.max(np.abs(Kd - Kc)))
    assert errors[1] < errors[0]
    assert 1.6 < errors[0] / errors[1] < 2.4  # first order in Δt


def test_law_reproduces_reference_controls_and_last_point():
    rng = np.random.default_rng(4)
    A, B = random_system(rng, 3, 2)
    T = 400  # the DARE/CARE tests' size: same compiled code
    ts = np.linspace(0.0, 20.0, T + 1)
    X, U = rng.normal(size=(T + 1, 3)), rng.normal(size=(T, 2))
    for method in ("discrete", "continuous"):
        res = tvlqr(ma.LinearSystem(A, B), ts, X, U, P_f=np.eye(3) * 10, R=np.eye(2), method=method)
        u_grid = np.einsum("kmn,kn->km", res.law.K, X) + res.law.v
        np.testing.assert_allclose(u_grid[:-1], U, atol=1e-12)
        np.testing.assert_allclose(u_grid[-1], U[-1], atol=1e-12)  # u*_T := u*_{T-1}
        assert res.law.K.shape == (T + 1, 2, 3) and res.P.shape == (T + 1, 3, 3)
    disc = tvlqr(ma.LinearSystem(A, B), ts, X, U, P_f=np.eye(3) * 10, R=np.eye(2))
    np.testing.assert_array_equal(disc.K[-1], disc.K[-2])
    np.testing.assert_allclose(res.K[-1], -np.linalg.solve(np.eye(2), B.T @ (np.eye(3) * 10)))


def test_no_weights_are_guessed_from_the_shapes():
    # A 4-state, 2-control system is not the arm: it gets no arm weights (it used to, silently).
    T = 40
    ts = np.linspace(0.0, 0.5, T + 1)
    X, U = np.zeros((T + 1, 4)), np.zeros((T, 2))
    four_by_two = ma.LinearSystem(np.eye(4), np.ones((4, 2)))
    with pytest.raises(TypeError, match="missing 2 required keyword-only arguments: 'P_f' and 'R'"):
        tvlqr(four_by_two, ts, X, U)
    res = tvlqr(ma.TwoLinkArm(), ts, X, U, P_f=paper.P_F_PRINTED, R=paper.R)
    np.testing.assert_allclose(res.P[-1], paper.P_F_PRINTED)


@pytest.fixture
def lq_args():
    T = 5
    return ma.LinearSystem(np.eye(2), np.ones((2, 1))), np.linspace(0, 1, T + 1), np.zeros((T + 1, 2)), np.zeros((T, 1))


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(P_f=[[1.0, 0.5], [0.0, 1.0]], R=[[1.0]]), InputValueError, r"P_f must be symmetric; max \|P_f - P_f\^T\| = 0\.5"),
        (dict(P_f=[[1.0, 0.0], [0.0, -2.0]], R=[[1.0]]), InputValueError, r"P_f must be positive semi-definite; its smallest eigenvalue is -2"),
        (dict(P_f=np.eye(2), R=[[-1.0]]), InputValueError, r"R must be positive-definite; its smallest eigenvalue is -1"),
        (dict(P_f=np.eye(2), R=[[0.0]]), InputValueError, r"R must be positive-definite"),
        (dict(P_f=np.eye(3), R=[[1.0]]), ShapeError, r"P_f must have shape \(2, 2\), got shape \(3, 3\)"),
        (dict(P_f=np.eye(2), R=np.eye(2)), ShapeError, r"R must have shape \(1, 1\), got shape \(2, 2\)"),
        (dict(P_f=np.eye(2), R=[[1.0]], Q=-np.eye(2)), InputValueError, r"Q must be positive semi-definite"),
        (dict(P_f=np.diag([1.0, 0.0]), R=[[1.0]], method="continuous"), InputValueError, r"P_f must be positive-definite"),
        (dict(P_f=np.eye(2), R=[[1.0]], method="euler"), InputValueError, r"method must be 'discrete' or 'continuous', got 'euler'"),
        (dict(R=[[1.0]]), TypeError, r"missing 1 required keyword-only argument: 'P_f'"),
        (dict(P_f=[[1.0, np.nan], [np.nan, 1.0]], R=[[1.0]]), InputValueError, r"P_f contains 2 NaN/inf"),
    ],
)
def test_bad_weights_raise(lq_args, kwargs, error, match):
    with pytest.raises(error, match=match):
        tvlqr(*lq_args, **kwargs)


def test_bad_reference_shapes_raise(lq_args):
    sys, ts, X, U = lq_args
    with pytest.raises(ShapeError, match=r"states must have shape \[T\+1, n\] = \(6, 2\), got shape \(5, 2\)"):
        tvlqr(sys, ts, X[:-1], U, P_f=np.eye(2), R=[[1.0]])
    with pytest.raises(ShapeError, match=r"controls must have shape \[T, m\] = \(5, 1\) \(one held control per interval\), got shape \(6, 1\)"):
        tvlqr(sys, ts, X, np.zeros((6, 1)), P_f=np.eye(2), R=[[1.0]])
    with pytest.raises(InputValueError, match=r"ts must be strictly increasing"):
        tvlqr(sys, ts[::-1], X, U, P_f=np.eye(2), R=[[1.0]])
