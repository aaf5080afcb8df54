"""Picture of the arm's Liouville density ρ(·, t) under a simple stabilising affine law.

Particles are drawn exactly from the paper's ρ0 (cosine smoothed delta at x_init = 0 on the
paper's grid spacing) and rolled out on the paper's time grid (40 intervals on [0, 0.5] s) under
a constant PD law toward Experiment 1's goal, scaled by the mass matrix at the goal,
``u = M_g (kp (q_goal − q) − kd q̇)`` (an affine law u = K x + v with constant K, v).

Top row: the particle cloud in (q1, q2) at four grid times, coloured by the characteristic
density log10 ρ(x_k, t_k) (exact along each particle). Rows 2–3: the marginals of q1 and q2, as a
fine particle histogram and as the Monte Carlo (Algorithm 2) density on the paper's 256⁴ grid
(steps of 10/256 rad): the cloud shrinks to a few grid cells, which is what the grid can resolve.

    .venv/bin/python examples/density_picture.py        # writes docs/figures/density.png
    .venv/bin/python examples/density_picture.py --out /tmp/density.png --particles 2000
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import minattention as ma  # noqa: E402
from minattention.density import characteristic_density, count_particles  # noqa: E402
from minattention.paper import paper_arm_grid, paper_arm_initial_density, time_grid  # noqa: E402

GOAL = np.array([-0.26, 0.40, 0.0, 0.0])  # Experiment 1's hand state (X, Y, Ẋ, Ẏ)
KP, KD = 150.0, 24.0  # 1/s², 1/s (closed loop ≈ critically damped near the goal)
NUM = 20_000
TIMES = (0, 8, 20, 40)  # grid indices: t = 0, 0.1, 0.25, 0.5 s
OUT = Path(__file__).resolve().parents[1] / "docs" / "figures" / "density.png"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=OUT, help=f"the figure (default {OUT})")
    parser.add_argument("--particles", type=int, default=NUM, help=f"particles drawn from rho0 (default {NUM})")
    args = parser.parse_args()
    num = args.particles

    arm = ma.TwoLinkArm()
    q_goal = arm.inverse_kinematics(GOAL)[:2]
    Mg = np.asarray(arm.mass_matrix(jnp.asarray(q_goal)))
    K = -Mg @ np.hstack([KP * np.eye(2), KD * np.eye(2)])
    ts = time_grid()  # the paper's 40 intervals on [0, 0.5] s
    law = ma.AffineLaw.constant(ts, K, Mg @ (KP * q_goal))

    rho0 = paper_arm_initial_density()
    x0s = rho0.sample(jax.random.key(0), num)
    res = ma.rollout(arm, law, x0s, with_log_density=True)
    char = characteristic_density(rho0, res)
    grid = paper_arm_grid()
    mc = count_particles(res.states, grid, ts)
    states = np.asarray(res.states)
    log10_rho = np.asarray(char.log_density) / np.log(10.0)

    fig, axes = plt.subplots(3, len(TIMES), figsize=(15, 10.5), constrained_layout=True)
    for col, k in enumerate(TIMES):
        q = states[:, k, :2]
        ax = axes[0, col]
        sc = ax.scatter(q[:, 0], q[:, 1], c=log10_rho[:, k], s=2, cmap="viridis", rasterized=True)
        fig.colorbar(sc, ax=ax, label="log10 ρ (characteristic)", shrink=0.85)
        if k == TIMES[-1]:
            ax.plot(*q_goal, "r+", ms=14, mew=2, label="goal q")
            ax.legend(loc="lower left", fontsize=8)
        ax.set_title(f"t = {ts[k]:.3f} s  (k = {k})")
        ax.set_xlabel("q1 (rad)")
        ax.set_ylabel("q2 (rad)")
        ax.ticklabel_format(useOffset=False)
        for row, d in ((1, 0), (2, 1)):
            ax = axes[row, col]
            lo, hi = np.percentile(q[:, d], [0.0, 100.0])
            pad = max(0.05 * (hi - lo), 1e-4)
            ax.hist(q[:, d], bins=60, range=(lo - pad, hi + pad), density=True, color="0.75",
                    label="particle histogram")
            marg = mc.marginal(k, [d])  # 1/rad, on the paper's 10/256 rad cells
            edges = grid.edges(d)
            occupied = np.nonzero(marg)[0]
            sl = slice(max(occupied.min() - 1, 0), min(occupied.max() + 2, grid.cells[d]))
            ax.stairs(marg[sl], edges[sl.start : sl.stop + 1], color="C3", lw=1.6,
                      label="Monte Carlo, paper grid")
            ax.set_xlim(min(lo - pad, edges[sl.start]), max(hi + pad, edges[sl.stop]))
            ax.set_xlabel(f"q{d + 1} (rad)")
            ax.set_ylabel(f"ρ(q{d + 1}) (1/rad)")
            if col == 0:
                ax.legend(fontsize=8, loc="upper right")
    fig.suptitle(
        f"Arm density under u = M_g (kp (q_goal − q) − kd q̇), kp = {KP:g}, kd = {KD:g}; N = {num} particles "
        f"from the paper's ρ0 (cosine, 8 cells across); mass inside the box at T: "
        f"{mc.mass_inside()[-1]:.3f}, outside: {int(mc.outside[-1])}",
        fontsize=11,
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
