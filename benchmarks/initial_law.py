"""Benchmark of the initial law (issue 3): iLQR reference + TV-LQR gains for Experiments 1 and 2.

Prints, per experiment and elbow: iLQR compile and run time (run = a second identical call),
iterations, terminal end-effector error, TV-LQR compile/run time, ‖K0(t)‖ and ‖v0(t)‖ at the
start, middle and end of the grid; then the P_f comparison (docs/paper-errata-and-choices.md#pf-ordering): spread
of the terminal hand error of closed-loop rollouts of particles drawn from the paper's initial
density around x_init (cosine kernel, half-width 4 cells of 10/256 rad and 600/256 rad/s).

    .venv/bin/python benchmarks/initial_law.py [--gravity 9.81] [--particles 2000] [--seed 0]
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from jax.tree_util import Partial

from _common import GOAL, X_INIT, timed_call  # first: it turns minattention's persistent compilation cache off
import minattention as ma
from minattention import paper
from minattention.experiments import experiment_config
from minattention.initialization import ilqr, initial_law
from minattention.paper import P_F_READINGS, hand_error_cost, inverse_dynamics_controls
from minattention.lqr import tvlqr

DEFAULT_TS = paper.time_grid()  # the paper's 40 intervals of 12.5 ms
DEFAULT_TERMINAL_WEIGHT = paper.TERMINAL_WEIGHT * np.eye(4)  # initial_law's iLQR hand-error weight

_EXPERIMENT2 = experiment_config(2).task  # the shipped experiment2.toml (= paper.EXPERIMENT2_X_INIT, EXPERIMENT2_GOAL)
EXPERIMENTS = {
    1: (X_INIT, GOAL),
    2: (np.array(_EXPERIMENT2.x_init, dtype=float), np.array(_EXPERIMENT2.goal, dtype=float)),
}
#: the paper's ρ0 kernel: half-width 4 cells of 10/256 rad and 600/256 rad/s
HALF_WIDTH = paper.KERNEL_HALF_WIDTH * np.asarray(paper.paper_arm_grid().spacing)  # rad, rad/s


def cosine_kernel_particles(x_center: np.ndarray, n: int, rng: np.random.Generator, scale: float = 1.0):
    """n samples [n, 4] of the tensor-product cosine kernel (1 + cos(π r / w)) / 2w around x_center."""
    w = HALF_WIDTH * scale
    out = np.empty((0, 4))
    while out.shape[0] < n:
        r = rng.uniform(-1.0, 1.0, size=(4 * n, 4))
        keep = np.all(rng.uniform(size=r.shape) < 0.5 * (1.0 + np.cos(np.pi * r)), axis=1)
        out = np.concatenate([out, r[keep]], axis=0)
    return x_center + out[:n] * w


def first_and_run(fn) -> tuple[float, float]:
    """Wall time of the first call of ``fn`` (tracing + compilation when new) and of a second
    identical call (s), each until its result is ready."""
    t = timed_call(lambda: jax.block_until_ready(jax.tree_util.tree_leaves(fn())), reps=1)
    return t["first_s"], t["median_s"]


def norms_at(values: np.ndarray) -> str:
    T = values.shape[0] - 1
    idx = [0, T // 2, T - 1, T]
    return ", ".join(f"t={DEFAULT_TS[i]:.4f}: {values[i]:.4g}" for i in idx)


def warm_start(arm, x0, goal, elbow):
    """The minimum-jerk / inverse-dynamics controls initial_law starts iLQR from."""
    x_goal = np.asarray(arm.inverse_kinematics(goal, elbow=elbow))
    x_goal[0] = x0[0] + np.remainder(x_goal[0] - x0[0] + np.pi, 2 * np.pi) - np.pi
    return inverse_dynamics_controls(arm, DEFAULT_TS, x0, x_goal)


def timing_section(arm) -> None:
    print(f"== timings (g = {arm.params.gravity}) on {jax.devices()[0].device_kind}; 'first' includes "
          "tracing + compilation when the shapes/functions are new, 'run' is a second identical call")
    for exp, (x0, goal) in EXPERIMENTS.items():
        for elbow in ("down", "up"):
            u0 = warm_start(arm, x0, goal, elbow)
            term = Partial(hand_error_cost, arm, jnp.asarray(goal), jnp.asarray(DEFAULT_TERMINAL_WEIGHT))
            call = lambda: ilqr(
                arm, DEFAULT_TS, x0, terminal_cost=term, control_cost_weight=paper.R, controls_init=u0
            )
            t_first, t_run = first_and_run(call)
            ref = call()  # the result (the timed calls return the same)
            lq = lambda: tvlqr(arm, DEFAULT_TS, ref.states, ref.controls, P_f=paper.P_F_POSITION, R=paper.R)
            tl_first, tl_run = first_and_run(lq)
            law = lq()
            K = np.linalg.norm(np.asarray(law.law.K), axis=(1, 2))
            v = np.linalg.norm(np.asarray(law.law.v), axis=1)
            err = np.asarray(arm.end_effector(ref.states[-1])) - goal
            print(
                f"Exp {exp} elbow {elbow:4s}: iLQR {ref.iterations} it ({ref.status}); "
                f"first {t_first:.3f} s, run {t_run * 1e3:.1f} ms | "
                f"TV-LQR first {tl_first:.3f} s, run {tl_run * 1e3:.2f} ms"
            )
            print(
                f"    cost {ref.cost:.5g}; terminal |pos err| = {np.linalg.norm(err[:2]) * 1e3:.4f} mm, "
                f"|vel err| = {np.linalg.norm(err[2:]) * 1e3:.4f} mm/s"
            )
            print(f"    ‖K0‖_F (P_f 'position'): {norms_at(K)}")
            print(f"    ‖v0‖   (P_f 'position'): {norms_at(v)}")
    for exp, (x0, goal) in EXPERIMENTS.items():
        for elbow in ("down", "up"):
            res = initial_law(arm, x0, goal, elbow=elbow)
            print(
                f"Exp {exp} elbow {elbow:4s}: joint excursion {np.round(res.joint_excursion, 3)} rad, "
                f"travel {np.round(res.joint_travel, 3)} rad, |final joint error| "
                f"{np.abs(res.joint_goal_error[:2]).max():.2e} rad, extra turn: {res.extra_turn}"
            )


def pf_section(arm, n_particles: int, seed: int, scale: float) -> None:
    print(
        f"== P_f readings: terminal hand error of {n_particles} closed-loop particles "
        f"(cosine kernel x {scale:g} around x_init, half-widths {np.round(HALF_WIDTH * scale, 4)}), "
        f"g = {arm.params.gravity}, elbow down"
    )
    print("   reading        method      |pos err| mean / p95 / max (mm)     |vel err| mean / p95 / max (mm/s)   pos std (mm)")
    for exp, (x0, goal) in EXPERIMENTS.items():
        rng = np.random.default_rng(seed + exp)
        particles = jnp.asarray(cosine_kernel_particles(x0, n_particles, rng, scale))
        for reading in P_F_READINGS:
            for method in ("discrete", "continuous"):
                if method == "continuous" and reading != "position":
                    continue
                res = initial_law(arm, x0, goal, P_f=reading, lqr_method=method)
                out = ma.rollout(arm, res.law, particles)
                hand = np.asarray(arm.end_effector(out.states[:, -1]))
                pos = np.linalg.norm(hand[:, :2] - goal[:2], axis=1) * 1e3
                vel = np.linalg.norm(hand[:, 2:] - goal[2:], axis=1) * 1e3
                std = np.sqrt(np.sum(np.var(hand[:, :2], axis=0))) * 1e3
                fin = np.isfinite(pos)
                stats = lambda a: f"{np.mean(a):9.3g} / {np.percentile(a, 95):9.3g} / {np.max(a):9.3g}" if np.all(np.isfinite(a)) else f"non-finite in {np.sum(~np.isfinite(a))} particles"
                print(f"Exp {exp} {reading:12s} {method:10s}  {stats(pos)}    {stats(vel)}    {std if fin.all() else float('nan'):.3g}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gravity", type=float, default=0.0)
    parser.add_argument("--particles", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scale", type=float, default=1.0, help="scale of the particle cloud")
    parser.add_argument("--skip-pf", action="store_true")
    args = parser.parse_args()
    arm = ma.TwoLinkArm(gravity=args.gravity)
    timing_section(arm)
    if not args.skip_pf:
        pf_section(arm, args.particles, args.seed, args.scale)


if __name__ == "__main__":
    main()
