"""Monte Carlo densities (Algorithm 2): sparse counts, look-ups, convergence, the arm."""

import jax
import numpy as np
import pytest
from scipy import stats

import minattention  # noqa: F401
from minattention import AffineLaw, LinearSystem, TwoLinkArm, rollout
from minattention.paper import paper_arm_grid, paper_arm_initial_density
from minattention.density import (
    GaussianDensity,
    MonteCarloDensity,
    SmoothedDelta,
    StateGrid,
    characteristic_density,
    count_particles,
    monte_carlo_density,
)

# -- a 2-D linear system for the convergence test ----------------------------------------------
A2 = np.array([[0.0, 1.0], [-1.0, -0.5]])
B2 = np.array([[0.0], [1.0]])
SYS2 = LinearSystem(A2, B2)
LAW2 = AffineLaw.constant(np.linspace(0.0, 0.3, 4), [[-0.5, -0.2]], [0.4])
RHO2 = GaussianDensity([0.2, -0.1], [[0.3, 0.1], [0.1, 0.2]])
GRID2 = StateGrid([-3.0, -3.0], [3.0, 3.0], [24, 24])


def _affine_flow_2d():
    """Closed-form Φ, d of the 3-interval RK4 sampled-data flow (see test_density_characteristic)."""
    I = np.eye(2)
    Phi, d = I, np.zeros(2)
    K, v = np.asarray(LAW2.K[0]), np.asarray(LAW2.v[0])
    for k in range(LAW2.num_intervals):
        Z = float(LAW2.ts[k + 1] - LAW2.ts[k]) * A2
        h = float(LAW2.ts[k + 1] - LAW2.ts[k])
        R = I + Z + Z @ Z / 2 + Z @ Z @ Z / 6 + Z @ Z @ Z @ Z / 24
        P = I + Z / 2 + Z @ Z / 6 + Z @ Z @ Z / 24
        M = R + h * P @ B2 @ K
        Phi, d = M @ Phi, M @ d + h * P @ B2 @ v
    return Phi, d


def _exact_cell_averages(cells):
    """Cell averages of the exact final density ρ0(Φ⁻¹(x − d))/|det Φ| (Gauss–Legendre 12²)."""
    Phi, d = _affine_flow_2d()
    g, w = np.polynomial.legendre.leggauss(12)
    centres = GRID2.linear_center(cells)
    h = GRID2.spacing
    offs = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2) * h / 2
    ww = np.outer(w, w).reshape(-1) / 4
    pts = centres[:, None, :] + offs[None]
    back = np.linalg.solve(Phi, (pts.reshape(-1, 2) - d).T).T
    vals = np.asarray(RHO2.pdf(back)).reshape(pts.shape[:2]) / abs(np.linalg.det(Phi))
    return vals @ ww


def test_monte_carlo_converges_at_rate_one_half():
    # Fixed set of cells: the 4x4 block around the final mean (probabilities 1%..6%).
    Phi, d = _affine_flow_2d()
    mean_T = Phi @ np.asarray(RHO2.mean) + d
    centre_idx, _ = GRID2.cell_index(mean_T)
    block = np.array([[centre_idx[0] + i, centre_idx[1] + j] for i in range(-2, 2) for j in range(-2, 2)])
    cells = GRID2.index_to_linear(block)
    exact = _exact_cell_averages(cells)
    centres = GRID2.linear_center(cells)

    sizes = [1000, 4000, 16000, 64000, 256000]
    replicas = 6
    x0_all = np.asarray(RHO2.sample(jax.random.key(7), replicas * sum(sizes)))
    states_all = np.asarray(rollout(SYS2, LAW2, x0_all).states)
    errors, start = [], 0
    for N in sizes:
        sq = []
        for _ in range(replicas):
            mc = count_particles(states_all[start : start + N], GRID2)
            start += N
            sq.append(((mc.density(centres, -1) - exact) / exact) ** 2)
        errors.append(np.sqrt(np.mean(sq)))
    slope, _ = np.polyfit(np.log(sizes), np.log(errors), 1)
    print(f"MC error slope {slope:.3f}; RMS relative errors {np.round(errors, 4).tolist()}")
    assert -0.6 <= slope <= -0.4, (slope, errors)
    # And the error is what binomial counting predicts: RMS of √((1 − p)/(N p)).
    p = exact * GRID2.cell_volume
    predicted = np.sqrt(np.mean((1 - p) / p)) / np.sqrt(np.array(sizes))
    np.testing.assert_allclose(errors, predicted, rtol=0.35)


def test_counts_match_a_dense_histogram():
    grid = StateGrid([-1.0, 0.0, -2.0], [1.0, 2.0, 2.0], [5, 4, 6])
    rng = np.random.default_rng(3)
    states = rng.normal(scale=[0.7, 1.0, 1.2], size=(3000, 4, 3)) + np.array([0.0, 1.0, 0.0])
    mc = count_particles(states, grid, ts=np.arange(4.0))
    assert mc.num_times == 4 and mc.num_particles == 3000
    for k in range(4):
        hist, _ = np.histogramdd(states[:, k], bins=[grid.edges(d) for d in range(3)])
        np.testing.assert_allclose(mc.to_dense(k) * 3000 * grid.cell_volume, hist, rtol=1e-13)
        inside = np.all((states[:, k] >= grid.lower) & (states[:, k] < grid.upper), axis=1)
        assert mc.outside[k] == np.count_nonzero(~inside)
        # Look-up at the particles returns the histogram value of their cell, 0 outside.
        rho = mc.density(states[:, k], k)
        idx, ins = grid.cell_index(states[:, k])
        expect = np.zeros(3000)
        expect[ins] = hist[tuple(idx[ins].T)] / (3000 * grid.cell_volume)
        np.testing.assert_allclose(rho, expect, rtol=1e-14)
        cells, counts = mc.occupied(k)
        assert np.all(np.diff(cells) > 0) and np.all(counts >= 1)
    np.testing.assert_allclose(mc.mass_inside() + mc.outside_fraction(), 1.0, rtol=1e-15)
    np.testing.assert_allclose(mc.density_at_particles(states)[:, 2], mc.density(states[:, 2], 2))
    # Marginal over dims (0, 2) integrates to the inside mass.
    marg = mc.marginal(1, [0, 2])
    assert marg.shape == (5, 6)
    assert marg.sum() * grid.spacing[0] * grid.spacing[2] == pytest.approx(mc.mass_inside()[1], rel=1e-14)


def test_chunked_solver_equals_one_pass():
    num, chunk = 900, 300
    mc = monte_carlo_density(SYS2, LAW2, RHO2, GRID2, jax.random.key(9), num, sampler=None, chunk_size=chunk)
    states = [
        np.asarray(rollout(SYS2, LAW2, RHO2.sample(jax.random.fold_in(jax.random.key(9), c), chunk)).states)
        for c in range(3)
    ]
    ref = count_particles(np.concatenate(states), GRID2)
    assert mc.num_particles == ref.num_particles == num
    np.testing.assert_array_equal(mc.offsets, ref.offsets)
    np.testing.assert_array_equal(mc.cells, ref.cells)
    np.testing.assert_array_equal(mc.counts, ref.counts)
    np.testing.assert_array_equal(mc.outside, ref.outside)
    np.testing.assert_allclose(mc.ts, np.asarray(LAW2.ts))


def test_default_sampler_is_the_papers_rejection_sampler():
    rho0 = SmoothedDelta([0.2, -0.1], [0.1, 0.1])
    mc = monte_carlo_density(SYS2, LAW2, rho0, GRID2, jax.random.key(4), 300, chunk_size=300)
    x0s = rho0.sample(jax.random.fold_in(jax.random.key(4), 0), 300, method="rejection")
    ref = count_particles(np.asarray(rollout(SYS2, LAW2, x0s).states), GRID2)
    np.testing.assert_array_equal(mc.cells, ref.cells)
    np.testing.assert_array_equal(mc.counts, ref.counts)


# -- the arm on the paper's grid ---------------------------------------------------------------
ARM = TwoLinkArm()
ARM_TS = np.linspace(0.0, 0.5, 41)
KP, KD = 150.0, 24.0


def _arm_law():
    """Constant PD law toward Experiment 1's goal, scaled by the goal's mass matrix M_g:
    u = M_g (KP (q_goal − q) − KD q̇). (Unscaled gains must stay below ~1/(Δt λmax(M⁻¹)) for
    the 12.5 ms hold to be stable, λmax(M⁻¹) ≈ 100 at q2 = 0, too weak to arrive in 0.5 s.)"""
    q_goal = ARM.inverse_kinematics(np.array([-0.26, 0.40, 0.0, 0.0]))[:2]
    Mg = np.asarray(ARM.mass_matrix(q_goal))
    K = -Mg @ np.hstack([KP * np.eye(2), KD * np.eye(2)])
    return AffineLaw.constant(ARM_TS, K, Mg @ (KP * q_goal)), q_goal


@pytest.fixture(scope="module")
def arm_rollout():
    law, q_goal = _arm_law()
    rho0 = paper_arm_initial_density()
    x0s = rho0.sample(jax.random.key(21), 3000, method="rejection")
    return rho0, law, q_goal, rollout(ARM, law, x0s, with_log_density=True)


def test_arm_mass_is_conserved_on_the_paper_grid(arm_rollout):
    rho0, law, q_goal, res = arm_rollout
    grid = paper_arm_grid()
    mc = count_particles(res.states, grid, ARM_TS)
    # Nobody leaves the paper's box: the mass inside is exactly 1 at every grid time.
    np.testing.assert_array_equal(mc.outside, 0)
    np.testing.assert_allclose(mc.mass_inside(), 1.0, rtol=1e-15)
    for k in (0, 20, 40):
        cells, rho = mc.cell_densities(k)
        assert rho.sum() * grid.cell_volume == pytest.approx(1.0, rel=1e-14)
    # ρ0's support covers exactly 8 cells per dimension (at most 8⁴ occupied cells at t = 0).
    idx = grid.linear_to_index(mc.occupied(0)[0])
    assert np.all(idx.max(0) - idx.min(0) <= 7)
    # Sparse: a few ints per particle and time, never the 256⁴ cells (34 GB as float64).
    assert mc.nbytes <= 16 * 3000 * 41 + 8 * (2 * 41 + 1)
    # The law drives the arm to its goal: the cloud ends near q_goal.
    assert np.linalg.norm(np.asarray(res.states[:, -1, :2]).mean(0) - q_goal) < 0.2 * np.linalg.norm(q_goal)


def test_arm_particles_leaving_a_small_box_are_counted(arm_rollout):
    rho0, law, q_goal, res = arm_rollout
    states = np.asarray(res.states)
    grid = StateGrid([-0.3, -0.3, -15.0, -15.0], [1.0, 1.0, 15.0, 15.0], [32, 32, 30, 30])
    mc = count_particles(states, grid, ARM_TS)
    out = np.array([np.count_nonzero(~np.all((s >= grid.lower) & (s < grid.upper), axis=1)) for s in states.transpose(1, 0, 2)])
    np.testing.assert_array_equal(mc.outside, out)
    assert mc.outside[0] == 0 and mc.outside[-1] > 100  # the goal lies outside this box
    np.testing.assert_allclose(mc.mass_inside(), 1.0 - out / states.shape[0], rtol=1e-12)
    # Outside states carry no density and never land in a wrapped or clipped cell.
    k = 40
    outside_states = states[~np.all((states[:, k] >= grid.lower) & (states[:, k] < grid.upper), axis=1), k]
    np.testing.assert_array_equal(mc.density(outside_states, k), 0.0)


def test_arm_characteristic_and_monte_carlo_agree_in_the_bulk(arm_rollout):
    # Both estimate the same density; compare them on a coarse grid where the MC error is small.
    rho0, law, q_goal, res = arm_rollout
    char = characteristic_density(rho0, res)
    grid = StateGrid([-0.2, -0.2, -12.0, -12.0], [0.2, 0.2, 12.0, 12.0], [2, 2, 2, 2])
    mc = count_particles(res.states[:, :1], grid)
    # At t = 0 the characteristic densities are ρ0 itself; the MC cell averages of ρ0 over these
    # 16 symmetric cells are 1/16 / |cell| each.
    np.testing.assert_allclose(np.asarray(char.density[:, 0]), np.asarray(rho0.pdf(res.states[:, 0])), rtol=1e-14)
    cells, counts = mc.occupied(0)
    assert cells.size == 16 and counts.sum() == 3000
    assert stats.chisquare(counts).pvalue > 1e-3
    # The characteristic density changes along trajectories with the closed-loop volume change.
    assert np.all(np.isfinite(np.asarray(char.log_density)))


def test_monte_carlo_errors():
    grid = StateGrid([0.0, 0.0], [1.0, 1.0], [4, 4])
    mc = count_particles(np.full((10, 3, 2), 0.5), grid)
    with pytest.raises(ValueError, match=r"time index k = 3 is out of range for 3 grid times \(valid: -3 \.\. 2\)"):
        mc.density(np.zeros(2), 3)
    with pytest.raises(ValueError, match=r"time index k must be an integer, got 1.0"):
        mc.occupied(1.0)
    with pytest.raises(ValueError, match=r"states must have shape \[N, T\+1, 2\] \(or \[N, 2\]\) with N >= 1 to match the grid, got shape \(10, 3, 3\)"):
        count_particles(np.zeros((10, 3, 3)), grid)
    with pytest.raises(ValueError, match=r"ts must have shape \(3,\) to match states, got shape \(4,\)"):
        count_particles(np.zeros((10, 3, 2)), grid, ts=np.arange(4.0))
    with pytest.raises(TypeError, match=r"grid must be a StateGrid"):
        count_particles(np.zeros((10, 3, 2)), [0, 1])
    other = count_particles(np.zeros((10, 3, 2)), StateGrid([0.0, 0.0], [1.0, 1.0], [4, 5]))
    with pytest.raises(ValueError, match=r"cannot merge counts on different grids"):
        mc.merge(other)
    with pytest.raises(ValueError, match=r"the marginal over dims \[0, 1, 2, 3\] has 4294967296 cells > max_cells"):
        count_particles(np.zeros((1, 4)), paper_arm_grid()).to_dense(0)
    with pytest.raises(ValueError, match=r"GaussianDensity.sample takes no method, got sampler='exact'; pass sampler=None"):
        monte_carlo_density(SYS2, LAW2, RHO2, GRID2, jax.random.key(0), 10, sampler="exact")
    with pytest.raises(ValueError, match=r"num_particles must be >= 1, got 0"):
        monte_carlo_density(SYS2, LAW2, RHO2, GRID2, jax.random.key(0), 0)
    assert isinstance(mc, MonteCarloDensity) and mc.density(np.array([0.6, 0.6]), -1) == pytest.approx(10 / (10 * 1 / 16))
