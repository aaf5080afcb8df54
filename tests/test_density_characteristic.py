"""Characteristic densities: exact for the discretised flow of a linear sampled-data system.

One RK4 step of ``ẋ = A x + B u`` with ``u = K_k x_k + v_k`` held is the affine map
``x ↦ M_k x + c_k`` with (h = Δt / s, s RK4 substeps)

    R = I + hA + (hA)²/2 + (hA)³/6 + (hA)⁴/24,   P = I + hA/2 + (hA)²/6 + (hA)³/24,
    S = Σ_{i<s} R^i,   M_k = R^s + S h P B K_k,   c_k = S h P B v_k,

computed here in closed form, independently of ``rollout``. The pushforward of ρ0 through
``x_k = Φ_k x_0 + d_k`` is ``ρ0(Φ_k⁻¹ (x − d_k)) / |det Φ_k|``.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import minattention  # noqa: F401
from minattention import AffineLaw, LinearSystem, rollout
from minattention.density import GaussianDensity, SmoothedDelta, characteristic_density

A = np.array([[0.0, 1.0, 0.0], [-2.0, -0.4, 0.5], [0.3, 0.0, -1.0]])
B = np.array([[0.0, 0.0], [1.0, 0.0], [0.2, 1.0]])
SYSTEM = LinearSystem(A, B)  # one instance: the rollout compiles once for it
T = 6
TS = np.linspace(0.0, 0.6, T + 1)


def _law(seed=0):
    rng = np.random.default_rng(seed)
    K = -np.array([[2.0, 1.0, 0.0], [0.0, 0.5, 1.5]]) + 0.3 * rng.normal(size=(T + 1, 2, 3))
    v = rng.normal(size=(T + 1, 2))
    return AffineLaw(TS, K, v)


def affine_flow(A, B, law, substeps=1):
    """Closed-form (Φ_k [T+1, n, n], d_k [T+1, n]) of the sampled-data RK4 flow x_k = Φ_k x_0 + d_k."""
    n = A.shape[0]
    I = np.eye(n)
    Phi, d = [I], [np.zeros(n)]
    for k in range(law.num_intervals):
        h = float(law.ts[k + 1] - law.ts[k]) / substeps
        Z = h * A
        R = I + Z + Z @ Z / 2 + Z @ Z @ Z / 6 + Z @ Z @ Z @ Z / 24
        P = I + Z / 2 + Z @ Z / 6 + Z @ Z @ Z / 24
        S = sum(np.linalg.matrix_power(R, i) for i in range(substeps))
        G = S @ (h * P @ B)
        M = np.linalg.matrix_power(R, substeps) + G @ np.asarray(law.K[k])
        c = G @ np.asarray(law.v[k])
        Phi.append(M @ Phi[-1])
        d.append(M @ d[-1] + c)
    return np.array(Phi), np.array(d)


@pytest.mark.parametrize("substeps", [1, 3])
@pytest.mark.parametrize(
    "rho0",
    [
        GaussianDensity([0.5, -0.2, 1.0], [[0.2, 0.05, 0.0], [0.05, 0.1, 0.02], [0.0, 0.02, 0.3]]),
        SmoothedDelta([0.5, -0.2, 1.0], [0.1, 0.05, 0.2], kernel="peskin4"),
    ],
    ids=["gaussian", "peskin4"],
)
def test_characteristic_density_is_exact_for_linear_systems(rho0, substeps):
    law = _law()
    x0s = rho0.sample(jax.random.key(1), 64)
    res = rollout(SYSTEM, law, x0s, substeps=substeps, with_log_density=True)
    char = characteristic_density(rho0, res)
    assert char.density.shape == (64, T + 1) and char.log_density.shape == (64, T + 1)

    Phi, d = affine_flow(A, B, law, substeps)
    states = np.asarray(res.states)
    # The rollout really is the affine flow (so the comparison below is about densities).
    np.testing.assert_allclose(states, np.einsum("kij,nj->nki", Phi, np.asarray(x0s)) + d, rtol=1e-11, atol=1e-12)
    for k in range(T + 1):
        back = np.linalg.solve(Phi[k], (states[:, k] - d[k]).T).T
        exact = np.asarray(rho0.pdf(back)) / abs(np.linalg.det(Phi[k]))
        assert np.all(exact > 0)
        np.testing.assert_allclose(np.asarray(char.density[:, k]), exact, rtol=1e-8)
    np.testing.assert_allclose(np.asarray(char.log_density), np.log(np.asarray(char.density)), rtol=1e-12)
    # Same result from the explicit (x0s, log_density_change) form.
    again = characteristic_density(rho0, x0s, res.log_density_change)
    np.testing.assert_array_equal(np.asarray(again.density), np.asarray(char.density))


def test_characteristic_density_is_differentiable():
    rho0 = GaussianDensity([0.5, -0.2, 1.0], np.diag([0.2, 0.1, 0.3]))
    x0s = rho0.sample(jax.random.key(2), 8)
    base = _law(1)

    @jax.jit
    def mean_log_density(K):
        res = rollout(SYSTEM, base.replace(K=K), x0s, with_log_density=True)
        return jnp.mean(characteristic_density(rho0, res).log_density[:, -1])

    K0 = jnp.asarray(base.K)
    g = jax.grad(mean_log_density)(K0)
    # Against central differences on a few entries.
    for (k, i, j) in [(0, 0, 0), (2, 1, 2), (5, 0, 1)]:
        e = np.zeros(K0.shape)
        e[k, i, j] = 1e-6
        fd = (float(mean_log_density(K0 + e)) - float(mean_log_density(K0 - e))) / 2e-6
        assert float(g[k, i, j]) == pytest.approx(fd, rel=1e-5, abs=1e-8)
    # The last grid point's gain acts on no interval.
    np.testing.assert_array_equal(np.asarray(g[T]), 0.0)


def test_characteristic_density_errors():
    rho0 = GaussianDensity([0.0, 0.0, 0.0], np.eye(3))
    x0s = np.zeros((5, 3))
    with pytest.raises(ValueError, match=r"log_density_change must have shape \(5, \*\), got shape \(4, 7\)"):
        characteristic_density(rho0, x0s, np.zeros((4, 7)))
    with pytest.raises(ValueError, match=r"x0s must have shape \[N, n\], got shape \(3,\)"):
        characteristic_density(rho0, np.zeros(3), np.zeros((1, 7)))
    res = rollout(SYSTEM, _law(), x0s)
    with pytest.raises(ValueError, match=r"no log_density_change; call rollout\(\.\.\., with_log_density=True\)"):
        characteristic_density(rho0, res)
    with pytest.raises(TypeError, match=r"log_density_change \[N, T\+1\] is required"):
        characteristic_density(rho0, x0s)
    with pytest.raises(TypeError, match=r"initial_density must have log_pdf"):
        characteristic_density(object(), x0s, np.zeros((5, 7)))
