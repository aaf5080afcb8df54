"""Terminal costs: grid density matching (sparse == dense), particle estimates, expected cost."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import minattention  # noqa: F401
from minattention import AffineLaw, LinearSystem, TwoLinkArm, rollout
from minattention.terminal_cost import (
    density_matching_cost,
    density_matching_cost_particles,
    expected_terminal_cost,
    grid_sq_integral,
)
from minattention.density import (
    GaussianDensity,
    SmoothedDelta,
    StateGrid,
    characteristic_density,
    count_particles,
)

GRID = StateGrid([-1.0, -2.0], [1.0, 2.0], [20, 16])


def _dense_cost(mc, target, k=-1):
    """Brute force Σ over every cell of (ρ_c − ψ(x_c))² |cell| (small grids only)."""
    rho = mc.to_dense(k).reshape(-1)
    centres = GRID.linear_center(np.arange(GRID.num_cells))
    psi = np.asarray(target.pdf(centres))
    return float(np.sum((rho - psi) ** 2) * GRID.cell_volume)


@pytest.mark.parametrize(
    "target",
    [
        SmoothedDelta([0.12, 0.3], GRID.spacing),  # inside the box
        SmoothedDelta([0.93, -1.9], GRID.spacing, kernel="peskin4"),  # cut by the box's corner
        SmoothedDelta([0.0, 0.0], [0.31, 0.52]),  # another spacing than the grid's
    ],
    ids=["inside", "corner", "other-spacing"],
)
def test_sparse_density_matching_equals_dense_sum(target):
    rng = np.random.default_rng(0)
    states = rng.normal([0.1, 0.2], [0.3, 0.6], size=(5000, 2, 2))
    mc = count_particles(states, GRID)
    assert mc.outside[-1] > 0  # some mass outside the box, which the integral leaves out
    cost = density_matching_cost(mc, target)
    assert cost == pytest.approx(_dense_cost(mc, target), rel=1e-12)
    assert cost >= 0.0


def test_grid_and_analytic_psi_squared():
    # Peskin's Σ_j φ(r − j)² = 3/8 = ∫φ²: on its own grid the midpoint sum is exact.
    psi = SmoothedDelta([0.123, -0.456], GRID.spacing, kernel="peskin4")
    assert grid_sq_integral(psi, GRID) == pytest.approx(float(psi.sq_integral()), rel=1e-13)
    # The cosine kernel's grid sum only approximates ∫φ² (offset-dependent, within 0.1% here).
    psi = SmoothedDelta([0.123, -0.456], GRID.spacing)
    assert grid_sq_integral(psi, GRID) == pytest.approx(float(psi.sq_integral()), rel=1e-3)
    # A target outside the box contributes nothing on the grid; the cost is then ∫ρ².
    far = SmoothedDelta([5.0, 5.0], GRID.spacing)
    mc = count_particles(np.random.default_rng(1).normal(0, 0.2, size=(500, 2)), GRID)
    cells, rho = mc.cell_densities(0)
    assert grid_sq_integral(far, GRID) == 0.0
    assert density_matching_cost(mc, far) == pytest.approx(np.sum(rho**2) * GRID.cell_volume, rel=1e-14)
    assert density_matching_cost(mc, far, target_sq="analytic") == pytest.approx(
        np.sum(rho**2) * GRID.cell_volume + float(far.sq_integral()), rel=1e-14
    )
    assert density_matching_cost(mc, far, target_sq=0.0) == pytest.approx(np.sum(rho**2) * GRID.cell_volume)


def test_density_matching_converges_to_the_exact_integral():
    # ρ = N(μ1, Σ1) sampled, ψ = N(μ2, Σ2): ∫(ρ − ψ)² in closed form.
    m1, S1 = np.array([0.1, 0.2]), np.diag([0.09, 0.25])
    m2, S2 = np.array([-0.1, 0.4]), np.diag([0.04, 0.16])
    rho, psi = GaussianDensity(m1, S1), GaussianDensity(m2, S2)
    cross = float(GaussianDensity(m2, S1 + S2).pdf(m1))
    exact = float(rho.sq_integral()) - 2 * cross + float(psi.sq_integral())
    x = rho.sample(jax.random.key(3), 100_000)
    # Particle estimate with the exact densities at the particles (what characteristics give).
    est = float(density_matching_cost_particles(x, rho.pdf(x), psi))
    assert est == pytest.approx(exact, rel=0.02)
    # Grid estimate: biased upward by Σ p(1 − p)/(N |cell|), then the midpoint-rule error.
    grid = StateGrid([-3.0, -3.0], [3.0, 3.0], [60, 60])
    mc = count_particles(np.asarray(x), grid)
    grid_est = density_matching_cost(mc, psi, target_sq="analytic")
    # E[Σ ρ_c² |cell|] = Σ (p_c² + p_c (1 − p_c)/N) / |cell|: the upward bias is ≤ 1/(N |cell|).
    bias = 1.0 / (100_000 * grid.cell_volume)
    print(f"exact {exact:.5f} particle {est:.5f} grid {grid_est:.5f} bias bound {bias:.5f}")
    assert exact - 0.02 * exact <= grid_est <= exact + bias + 0.02 * exact


def test_expected_terminal_cost_on_the_arm():
    arm = TwoLinkArm()
    rng = np.random.default_rng(2)
    x = rng.normal([1.4, 1.4, 0.0, 0.0], [0.05, 0.05, 0.5, 0.5], size=(300, 4))
    target = np.array([-0.26, 0.40, 0.0, 0.0])
    W = np.diag([1e5, 1e5, 1.0, 1.0])
    ee = np.asarray(arm.end_effector(x))
    ref = 1e6 * np.mean(np.einsum("ip,pq,iq->i", ee - target, W, ee - target))
    got = float(expected_terminal_cost(x, arm.end_effector, target, gamma=1e6, weight=W))
    assert got == pytest.approx(ref, rel=1e-12)
    plain = float(expected_terminal_cost(x, arm.end_effector, target))
    assert plain == pytest.approx(np.mean(np.sum((ee - target) ** 2, axis=1)), rel=1e-12)
    assert float(expected_terminal_cost(x, None, np.zeros(4))) == pytest.approx(np.mean(np.sum(x**2, 1)))


def test_particle_costs_are_differentiable_through_a_rollout():
    system = LinearSystem(np.array([[0.0, 1.0], [-1.0, -0.3]]), np.array([[0.0], [1.0]]))
    ts = np.linspace(0.0, 0.3, 4)
    rho0 = GaussianDensity([0.0, 0.0], np.diag([0.04, 0.09]))
    psi = GaussianDensity([0.3, 0.1], np.diag([0.02, 0.05]))
    x0s = rho0.sample(jax.random.key(4), 256)
    K = np.array([[-1.0, -0.5]])

    @jax.jit
    def costs(v):
        law = AffineLaw(ts, jnp.broadcast_to(K, (4, 1, 2)), v)
        res = rollout(system, law, x0s, with_log_density=True)
        dens = characteristic_density(rho0, res).density[:, -1]
        xT = res.states[:, -1]
        return jnp.stack(
            [
                expected_terminal_cost(xT, None, jnp.array([0.3, 0.1]), gamma=10.0, weight=jnp.diag(jnp.array([1.0, 0.5]))),
                density_matching_cost_particles(xT, dens, psi),
            ]
        )

    v0 = jnp.full((4, 1), 0.5)
    jac = jax.jacfwd(costs)(v0)
    for k in range(3):
        e = np.zeros((4, 1))
        e[k, 0] = 1e-6
        fd = (np.asarray(costs(v0 + e)) - np.asarray(costs(v0 - e))) / 2e-6
        np.testing.assert_allclose(np.asarray(jac[:, k, 0]), fd, rtol=1e-5, atol=1e-7)
    assert np.all(np.asarray(jac[:, 3, 0]) == 0.0)  # v_T acts on no interval


def testterminal_cost_errors():
    x = np.zeros((5, 4))
    arm = TwoLinkArm()
    with pytest.raises(ValueError, match=r"target must have shape \(4,\) like the features, got shape \(2,\)"):
        expected_terminal_cost(x, arm.end_effector, [0.0, 0.0])
    with pytest.raises(ValueError, match=r"weight must be positive semi-definite"):
        expected_terminal_cost(x, arm.end_effector, np.zeros(4), weight=-np.eye(4))
    with pytest.raises(ValueError, match=r"weight must have shape \(4, 4\), got shape \(2, 2\)"):
        expected_terminal_cost(x, arm.end_effector, np.zeros(4), weight=np.eye(2))
    with pytest.raises(ValueError, match=r"final_states must have shape \[N, n\], got shape \(5, 3, 4\); use states\[:, -1\]"):
        expected_terminal_cost(np.zeros((5, 3, 4)), arm.end_effector, np.zeros(4))
    with pytest.raises(ValueError, match=r"gamma must be >= 0.0, got -1.0"):
        expected_terminal_cost(x, None, np.zeros(4), gamma=-1.0)
    mc = count_particles(np.zeros((3, 2)), GRID)
    with pytest.raises(ValueError, match=r"GaussianDensity has no compact support, so ∫ψ² cannot be summed"):
        density_matching_cost(mc, GaussianDensity([0.0, 0.0], np.eye(2)))
    with pytest.raises(ValueError, match=r"target_sq must be 'grid', 'analytic' or a number, got 'exact'"):
        density_matching_cost(mc, SmoothedDelta([0.0, 0.0], [0.1, 0.1]), target_sq="exact")
    with pytest.raises(ValueError, match=r"target has n = 3 states but the grid has n = 2"):
        density_matching_cost(mc, SmoothedDelta([0.0, 0.0, 0.0], [0.1, 0.1, 0.1]))
    with pytest.raises(ValueError, match=r"ψ's support meets 2704 grid cells > max_cells = 100"):
        grid_sq_integral(SmoothedDelta([0.0, 0.0], [1.0, 1.0]), StateGrid([-5.0, -5.0], [5.0, 5.0], [64, 64]), max_cells=100)
    with pytest.raises(ValueError, match=r"final_states must be \[N, n\] and final_densities \[N\]"):
        density_matching_cost_particles(np.zeros((4, 2)), np.zeros(3), SmoothedDelta([0.0, 0.0], [0.1, 0.1]))
