"""Steer a Gaussian cloud of a double integrator to a target Gaussian density ψ (the paper's
density-matching terminal term γ ∫(ρ(x, T) − ψ(x))² dx, through the Python API).

System ẍ = u (x = (position, velocity), A = [[0, 1], [0, 0]], B = [[0], [1]]), ρ0 = N(0, 0.2² I),
ψ = N((1, 0), Σ_ψ) with Σ_ψ = [[0.01, −0.006], [−0.006, 0.0225]] (σ = 0.1 m, 0.15 m/s,
correlation −0.4), T = 2 s on 40 intervals, γ = 10. The start law is TV-LQR around the
minimum-energy path to ψ's mean: it brings the mean there but squeezes the cloud far below Σ_ψ
(so ∫ρ_T² and the mismatch are large). L-BFGS (solve's default for a density target) then trades
the terminal term against attention.

For a linear system under an affine law ρ_T is exactly Gaussian (the RK4 step is an affine map),
so the mismatch is also reported in closed form, next to the particle estimate on fresh particles
and Algorithm 2's grid estimate. The figure shows ρ_T (fresh particles, and its 1σ/2σ ellipses)
against ψ's contours, for the start and the optimised law.

    .venv/bin/python examples/density_target.py          # writes docs/figures/density_target.png
    .venv/bin/python examples/density_target.py --particles 256 --out /tmp/dt.png
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

import minattention as ma
from minattention.density import GaussianDensity, StateGrid, monte_carlo_density
from minattention.terminal_cost import density_matching_cost

A = np.array([[0.0, 1.0], [0.0, 0.0]])
B = np.array([[0.0], [1.0]])
HORIZON, INTERVALS, GAMMA = 2.0, 40, 10.0
RHO0 = GaussianDensity([0.0, 0.0], 0.2**2 * np.eye(2))
PSI = GaussianDensity([1.0, 0.0], [[0.01, -0.006], [-0.006, 0.0225]])
LOWER, UPPER = np.array([-3.0, -3.0]), np.array([3.0, 3.0])
OUT = Path(__file__).resolve().parents[1] / "docs" / "figures" / "density_target.png"


def start_law(system, ts):
    """TV-LQR (P_f = 10 I, R = 1) around the minimum-energy path x(s) = 3s² − 2s³ (s = t/T)."""
    mid = (np.asarray(ts[:-1]) + np.asarray(ts[1:])) / 2 / HORIZON
    u = ((6.0 - 12.0 * mid) / HORIZON**2)[:, None]
    held = ma.AffineLaw(ts, np.zeros((INTERVALS + 1, 1, 2)), np.concatenate([u, u[-1:]]))
    reference = ma.rollout(system, held, np.zeros(2)).states[0]
    return ma.tvlqr(system, ts, reference, u, P_f=10.0 * np.eye(2), R=np.eye(1)).law


def final_gaussian(law):
    """Mean and covariance of ρ_T in closed form: x_{k+1} = (Φ + Γ K_k) x_k + Γ v_k (RK4 of a
    linear system with u held is affine in x_k), applied to ρ0's moments."""
    mu, S, eye = np.asarray(RHO0.mean), np.asarray(RHO0.covariance), np.eye(2)
    ts, K, v = np.asarray(law.ts), np.asarray(law.K), np.asarray(law.v)
    for k in range(ts.shape[0] - 1):
        hA = (ts[k + 1] - ts[k]) * A
        Phi = eye + hA + hA @ hA / 2 + hA @ hA @ hA / 6 + hA @ hA @ hA @ hA / 24
        Gam = (ts[k + 1] - ts[k]) * (eye + hA / 2 + hA @ hA / 6 + hA @ hA @ hA / 24) @ B
        M = Phi + Gam @ K[k]
        mu, S = M @ mu + Gam @ v[k], M @ S @ M.T
    return mu, S


def mismatch_closed_form(mu, S):
    """∫(N(μ, S) − ψ)² dx = ∫N² + ∫ψ² − 2 N(μ; μ_ψ, S + Σ_ψ)."""
    sq = lambda C: 1.0 / np.sqrt(np.linalg.det(4 * np.pi * C))
    C = S + np.asarray(PSI.covariance)
    d = mu - np.asarray(PSI.mean)
    cross = np.exp(-0.5 * d @ np.linalg.solve(C, d)) / np.sqrt(np.linalg.det(2 * np.pi * C))
    return float(sq(S) + sq(np.asarray(PSI.covariance)) - 2 * cross)


def ellipse(mu, S, radius):
    angle = np.linspace(0, 2 * np.pi, 200)
    return mu[:, None] + radius * np.linalg.cholesky(S) @ np.stack([np.cos(angle), np.sin(angle)])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--particles", type=int, default=1024, help="particles of the solve (default 1024)")
    parser.add_argument("--out", type=Path, default=OUT, help=f"the figure (default {OUT})")
    args = parser.parse_args()

    system = ma.LinearSystem(A, B)
    ts = jnp.linspace(0.0, HORIZON, INTERVALS + 1)
    problem = ma.AttentionProblem(system, ts, RHO0, target_density=PSI, terminal_weight=GAMMA,
                                  state_lower=LOWER, state_upper=UPPER, num_particles=args.particles, seed=0)
    law0 = start_law(system, ts)
    start = time.perf_counter()
    solution = ma.solve(problem, law0)  # solver=None: LBFGS() for a density target
    wall = time.perf_counter() - start
    start = time.perf_counter()
    ma.solve(problem, law0)  # the same solve again: compiled code reused
    warm = time.perf_counter() - start
    print(f"solve: {solution.solver.name}, {solution.result.name}, {solution.iterations} iterations, "
          f"{solution.evaluations} evaluations, {wall:.2f} s with compilation, {warm:.2f} s warm")
    for name, terms in (("start", solution.initial_terms), ("final", solution.final_terms)):
        print(f"  {name}: eta = {terms['total']:.4g} (terminal {terms['terminal']:.4g}, state attention "
              f"{terms['state_attention']:.4g}, time attention {terms['time_attention']:.4g})")

    fresh = RHO0.sample(jax.random.PRNGKey(7), 20_000)
    grid = StateGrid(LOWER, UPPER, (256, 256))
    print(f"  ∫ψ² = {float(PSI.sq_integral()):.4g}; ∫(ρ_T − ψ)² dx:")
    rows = []
    for name, law in (("start", law0), ("final", solution.law)):
        mu, S = final_gaussian(law)
        exact = mismatch_closed_form(mu, S)
        particle = float(ma.attention_terms(problem, law, x0s=fresh).terminal) / GAMMA
        mc = monte_carlo_density(system, law, RHO0, grid, jax.random.PRNGKey(3), 100_000)
        grid_value = density_matching_cost(mc, PSI, target_sq="analytic")
        print(f"    {name}: closed form {exact:.4g}, particles (N = 20 000, fresh) {particle:.4g}, "
              f"grid (Algorithm 2, N = 10^5, 256² cells) {grid_value:.4g}; mean {np.round(mu, 3).tolist()}, "
              f"std {np.round(np.sqrt(np.diag(S)), 3).tolist()}, corr {S[0, 1] / np.sqrt(S[0, 0] * S[1, 1]):.2f}")
        rows.append((name, law, mu, S, exact))

    fig = Figure(figsize=(9, 5.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2, sharex=True, sharey=True)
    xs = np.linspace(0.55, 1.45, 200)
    ys = np.linspace(-0.55, 0.55, 200)
    X, Y = np.meshgrid(xs, ys)
    psi_grid = np.asarray(PSI.pdf(jnp.stack([X, Y], -1)))
    levels = float(psi_grid.max()) * np.exp(-0.5 * np.array([2.0, 1.0]) ** 2)  # ψ's 2σ, 1σ contours
    show = fresh[:3000]
    for ax, (name, law, mu, S, exact) in zip(axes, rows):
        final = np.asarray(ma.rollout(system, law, show).states[:, -1])
        ax.scatter(final[:, 0], final[:, 1], s=2, color="#1f77b4", alpha=0.3, zorder=1,
                   label="ρ(T): 3000 fresh particles")
        ax.contour(X, Y, psi_grid, levels=levels, colors="#d62728", linewidths=2.0, linestyles=["--", "-"], zorder=2)
        for r, style in ((1, "-"), (2, "--")):
            e = ellipse(mu, S, r)
            ax.plot(e[0], e[1], color="black", lw=1.0, ls=style, zorder=3,
                    label=f"ρ(T): {r}σ ellipse (closed form)")
        title = "start: TV-LQR law" if name == "start" else f"after {solution.iterations} L-BFGS iterations"
        ax.set_title(f"{title}\n∫(ρ(T) − ψ)² dx = {exact:.3g} (closed form)")
        ax.set_xlabel("position x₁ (m)")
        ax.set_xlim(xs[0], xs[-1])
        ax.set_ylim(ys[0], ys[-1])
        ax.set_aspect("equal")
    axes[0].set_ylabel("velocity x₂ (m/s)")
    from matplotlib.lines import Line2D

    handles, labels = axes[1].get_legend_handles_labels()
    handles += [Line2D([], [], color="#d62728", lw=2.0), Line2D([], [], color="#d62728", lw=2.0, ls="--")]
    labels += ["ψ: 1σ contour", "ψ: 2σ contour"]
    fig.legend(handles, labels, loc="outside lower center", ncols=3, fontsize=8, markerscale=4)
    fig.suptitle("Double integrator: ρ(x, T) against the target density ψ (γ = 10, "
                 f"N = {args.particles} particles in the solve)")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=130)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
