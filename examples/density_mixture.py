"""Split a Gaussian cloud into the two modes of a Gaussian-mixture target density ψ (the paper's
density-matching terminal term γ ∫(ρ(x, T) − ψ(x))² dx with a GaussianMixture, through the Python API).

System: a damped mass on a cubic spring, ẍ = u − x³ − 0.8 ẋ (x = (position, velocity)). It is
nonlinear on purpose: the law is affine, u = K(t) x + v(t), and a *linear* system under an affine
law maps a Gaussian ρ0 to a Gaussian ρ_T, which can never have two modes. Here the law can open
a saddle at x = 0 (K₁ > 0: ẍ ≈ K₁ x − x³, wells at ±√K₁) and the cloud falls to both sides.

ρ0 = N(0, 0.2² I); ψ = ½ N((−1, 0), Σ) + ½ N((1, 0), Σ), Σ = diag(0.15², 0.2²); T = 4 s on 40
intervals, γ = 1000, N = 1024 particles. The start law is u = 0 (the damping squeezes the
uncontrolled cloud's velocities, so ∫ρ_T² and the mismatch are large); L-BFGS with solve's
defaults (ε_tol = 5e-5, at most 500 iterations) converges in ~120 iterations. What it takes
(measured, fresh particles): γ = 10 or 100 stop at a cloud spread between the modes (22-32 % near
each); N = 256 overfits its particles (mismatch 0.44 against 0.29 with N = 1024).

Printed: η before and after; ∫(ρ_T − ψ)² dx on 20 000 fresh particles (the unbiased particle
estimate, out of sample); the fraction of fresh particles near each mode (Mahalanobis distance
< 2 under that mode's Σ; ψ itself puts 43 % there for each mode). The figure shows fresh
particles at T over ψ's contours for the start and the optimised law, and the position marginal
against ψ's.

    .venv/bin/python examples/density_mixture.py        # writes docs/figures/density_mixture.png
    .venv/bin/python examples/density_mixture.py --particles 256 --iterations 100 --out /tmp/dm.png
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

import minattention as ma
from minattention.density import GaussianDensity, GaussianMixture

HORIZON, INTERVALS, GAMMA, DAMPING = 4.0, 40, 1000.0, 0.8
RHO0 = GaussianDensity([0.0, 0.0], 0.2**2 * np.eye(2))
MODES = np.array([[-1.0, 0.0], [1.0, 0.0]])
MODE_COV = np.diag([0.15**2, 0.2**2])
PSI = GaussianMixture([0.5, 0.5], MODES, [MODE_COV, MODE_COV])
LOWER, UPPER = np.array([-3.0, -3.0]), np.array([3.0, 3.0])
OUT = Path(__file__).resolve().parents[1] / "docs" / "figures" / "density_mixture.png"


@dataclass(frozen=True)
class CubicSpring:
    """ẍ = u − x³ − c ẋ: x = (position (m), velocity (m/s)), u = force per unit mass (m/s²)."""

    damping: float = DAMPING
    state_dim = 2
    control_dim = 1
    state_names, state_units = ("x", "ẋ"), ("m", "m/s")

    def dynamics(self, x, u, t):
        return jnp.stack([x[1], u[0] - x[0] ** 3 - self.damping * x[1]])


def near_modes(final: np.ndarray) -> np.ndarray:
    """Fraction of ``final [N, 2]`` within Mahalanobis distance 2 of each mode [2]."""
    inv = np.linalg.inv(MODE_COV)
    d = final[:, None, :] - MODES[None]
    return np.mean(np.einsum("nki,ij,nkj->nk", d, inv, d) < 4.0, axis=0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--particles", type=int, default=1024, help="particles of the solve (default 1024)")
    parser.add_argument("--iterations", type=int, default=500, help="L-BFGS iteration cap (default 500)")
    parser.add_argument("--out", type=Path, default=OUT, help=f"the figure (default {OUT})")
    args = parser.parse_args()

    system = CubicSpring()
    ts = jnp.linspace(0.0, HORIZON, INTERVALS + 1)
    problem = ma.AttentionProblem(system, ts, RHO0, target_density=PSI, terminal_weight=GAMMA,
                                  state_lower=LOWER, state_upper=UPPER, num_particles=args.particles, seed=0)
    law0 = ma.AffineLaw(ts, np.zeros((INTERVALS + 1, 1, 2)), np.zeros((INTERVALS + 1, 1)))  # u = 0
    start = time.perf_counter()
    solution = ma.solve(problem, law0, ma.LBFGS(), max_iterations=args.iterations)
    wall = time.perf_counter() - start
    print(f"solve: {solution.solver.name}, {solution.result.name}, {solution.iterations} iterations, "
          f"{solution.evaluations} evaluations, {wall:.1f} s with compilation")
    for name, terms in (("start", solution.initial_terms), ("final", solution.final_terms)):
        print(f"  {name}: eta = {terms['total']:.4g} (terminal {terms['terminal']:.4g}, state attention "
              f"{terms['state_attention']:.4g}, time attention {terms['time_attention']:.4g})")

    fresh = RHO0.sample(jax.random.PRNGKey(7), 20_000)
    own = near_modes(np.asarray(PSI.sample(jax.random.PRNGKey(8), 20_000)))
    print(f"  ∫ψ² = {float(PSI.sq_integral()):.4g}; on 20 000 fresh particles (ψ's own draws: "
          f"{own[0]:.1%} / {own[1]:.1%} near the modes):")
    rows = []
    for name, law in (("start", law0), ("final", solution.law)):
        mismatch = float(ma.attention_terms(problem, law, x0s=fresh).terminal) / GAMMA
        final = np.asarray(ma.rollout(system, law, fresh).states[:, -1])
        near = near_modes(final)
        print(f"    {name}: ∫(ρ_T − ψ)² dx = {mismatch:.4g}; near the left / right mode {near[0]:.1%} / "
              f"{near[1]:.1%} (neither {1 - near.sum():.1%}); x < 0: {np.mean(final[:, 0] < 0):.1%}")
        rows.append((name, final, mismatch, near))

    fig = Figure(figsize=(13, 4.8), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 3, gridspec_kw=dict(width_ratios=[1, 1, 0.9]))
    xs, ys = np.linspace(-1.8, 1.8, 300), np.linspace(-1.0, 1.0, 200)
    X, Y = np.meshgrid(xs, ys)
    psi_grid = np.asarray(PSI.pdf(jnp.stack([X, Y], -1)))
    peak = float(psi_grid.max())
    levels = peak * np.exp(-0.5 * np.array([2.0, 1.0]) ** 2)  # each mode's 2σ and 1σ contours
    for ax, (name, final, mismatch, near) in zip(axes[:2], rows):
        show = final[:3000]
        ax.contourf(X, Y, psi_grid, levels=np.linspace(0.0, peak, 9)[1:], cmap="Reds", alpha=0.35, zorder=0)
        ax.scatter(show[:, 0], show[:, 1], s=2, color="#1f77b4", alpha=0.35, zorder=1)
        ax.contour(X, Y, psi_grid, levels=levels, colors="#d62728", linewidths=1.8, linestyles=["--", "-"], zorder=2)
        title = "start: u = 0" if name == "start" else f"after {solution.iterations} L-BFGS iterations"
        ax.set_title(f"{title}\n∫(ρ(T) − ψ)² dx = {mismatch:.3g}; near the modes {near[0]:.0%} / {near[1]:.0%}")
        ax.set_xlabel("position x (m)")
        ax.set_xlim(xs[0], xs[-1])
        ax.set_ylim(ys[0], ys[-1])
        ax.set_aspect("equal")
    axes[0].set_ylabel("velocity ẋ (m/s)")
    # position marginal: the final particles against ψ's (a mixture of two 1-D normals)
    ax = axes[2]
    final = rows[1][1]
    ax.hist(final[:, 0], bins=120, range=(xs[0], xs[-1]), density=True, color="#1f77b4", alpha=0.5,
            label="ρ(T), optimised law (20 000 fresh particles)")
    sd = np.sqrt(MODE_COV[0, 0])
    marginal = sum(0.5 * np.exp(-0.5 * ((xs - m) / sd) ** 2) / (sd * np.sqrt(2 * np.pi)) for m in MODES[:, 0])
    ax.plot(xs, marginal, color="#d62728", lw=2.0, label="ψ")
    ax.set_xlabel("position x (m)")
    ax.set_ylabel("density of the position (1/m)")
    ax.set_title("position marginal at T")
    ax.legend(fontsize=8, loc="upper center")
    ax.set_ylim(0, 1.35 * max(marginal.max(), 1e-9))
    fig.suptitle("ẍ = u − x³ − 0.8ẋ: the cloud ρ(T) (blue, 3000 fresh particles) against the two-mode target ψ\n"
                 f"(red: ψ's density, each mode's 1σ and 2σ contours); γ = {GAMMA:g}, N = {args.particles} particles "
                 f"in the solve, T = {HORIZON:g} s")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
