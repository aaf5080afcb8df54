"""Benchmark of the density solvers on the arm (issue 4): Monte Carlo counting and characteristics.

For N = 10³ … 10⁶ particles drawn (exactly) from the paper's arm ρ0 at x_init = 0 and rolled out
under a constant PD law toward Experiment 1's goal on the paper's time grid (40 intervals on
[0, 0.5] s), it prints per N:

* ``rollout`` — ``rollout(..., with_log_density=True)`` run time (compile apart, AOT),
* ``count`` — :func:`count_particles` on the paper's 256⁴ grid (sparse, host NumPy) plus the
  final merge of the chunks, and its peak of traced NumPy memory (tracemalloc),
* ``char`` — :func:`characteristic_density` run time (compile apart),
* ``peak RSS`` — the highest resident-set size above the start of each phase (sampled every
  2 ms by a thread), for the counting and characteristic phases,
* the sparse storage (occupied cells over all 41 times, bytes) — a dense float64 array over the
  grid and the times would take 256⁴ · 41 · 8 B ≈ 1.4 TB.

Particles are processed in chunks of ``--chunk`` (default 125 000) so that N = 10⁶ fits in memory;
counts are merged at the end.

    .venv/bin/python benchmarks/density.py [--sizes 1000,10000,100000,1000000] [--chunk 125000]
"""

from __future__ import annotations

import argparse
import os
import platform
import threading
import time
import tracemalloc

import jax
import jax.numpy as jnp
import numpy as np

from _common import GOAL, timed_once  # first: it turns minattention's persistent compilation cache off
import minattention as ma
from minattention.density import characteristic_density, count_particles
from minattention.paper import paper_arm_grid, paper_arm_initial_density, time_grid

KP, KD = 150.0, 24.0
PAGE = os.sysconf("SC_PAGE_SIZE")


def pd_law(arm: ma.TwoLinkArm) -> ma.AffineLaw:
    """u = M_g (KP (q_goal − q) − KD q̇), constant on the paper's grid (M_g: mass matrix at the goal)."""
    q_goal = arm.inverse_kinematics(GOAL)[:2]
    Mg = np.asarray(arm.mass_matrix(jnp.asarray(q_goal)))
    K = -Mg @ np.hstack([KP * np.eye(2), KD * np.eye(2)])
    return ma.AffineLaw.constant(time_grid(), K, Mg @ (KP * q_goal))


def rss() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * PAGE


class PeakRSS:
    """Highest RSS above the value at entry, sampled every 2 ms in a thread (bytes)."""

    def __enter__(self):
        self.base = rss()
        self.peak = self.base
        self._stop = threading.Event()

        def watch():
            while not self._stop.is_set():
                self.peak = max(self.peak, rss())
                time.sleep(0.002)

        self._thread = threading.Thread(target=watch, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, rss())
        self.extra = self.peak - self.base


def bench(num: int, chunk: int, seed: int) -> dict:
    arm = ma.TwoLinkArm()
    law = pd_law(arm)
    grid = paper_arm_grid()
    rho0 = paper_arm_initial_density()
    key = jax.random.key(seed)
    # Our own jitted wrappers, so that compiling ahead of time (``.lower().compile()``) fills their
    # caches and the timed calls below run without compiling.
    rollout_fn = jax.jit(lambda x0: ma.rollout(arm, law, x0, with_log_density=True))
    char_fn = jax.jit(lambda x0, ldc: characteristic_density(rho0, x0, ldc))
    out = dict(N=num, rollout=0.0, rollout_compile=0.0, count=0.0, char=0.0, char_compile=0.0)
    out.update(count_rss=0, char_rss=0, count_traced=0)
    compiled = set()
    parts, mean_log_rho_T, done, c = [], 0.0, 0, 0

    def rollout_ready(x0s):
        res = rollout_fn(x0s)
        res.states.block_until_ready()
        return res

    def char_ready(x0s, ldc):
        char = char_fn(x0s, ldc)
        char.density.block_until_ready()
        return char

    while done < num:
        m = min(chunk, num - done)
        x0s = rho0.sample(jax.random.fold_in(key, c), m)
        if m not in compiled:
            out["rollout_compile"] += timed_once(lambda: rollout_fn.lower(x0s).compile(), keep=False).wall_s
        res, wall, _ = timed_once(lambda: rollout_ready(x0s))
        out["rollout"] += wall
        states = np.asarray(res.states)

        tracemalloc.start()
        with PeakRSS() as mem:
            counts, wall, _ = timed_once(lambda: count_particles(states, grid, np.asarray(law.ts)))
            parts.append(counts)
            out["count"] += wall
        out["count_traced"] = max(out["count_traced"], tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
        out["count_rss"] = max(out["count_rss"], mem.extra)

        if m not in compiled:
            out["char_compile"] += timed_once(lambda: char_fn.lower(x0s, res.log_density_change).compile(), keep=False).wall_s
            compiled.add(m)
        with PeakRSS() as mem:
            char, wall, _ = timed_once(lambda: char_ready(x0s, res.log_density_change))
            out["char"] += wall
        out["char_rss"] = max(out["char_rss"], mem.extra)
        mean_log_rho_T += float(jnp.sum(char.log_density[:, -1]))
        del res, states, char
        done += m
        c += 1
    tracemalloc.start()
    mc, wall, _ = timed_once(lambda: parts[0].merge(*parts[1:]) if len(parts) > 1 else parts[0])
    out["count"] += wall
    out["count_traced"] = max(out["count_traced"], tracemalloc.get_traced_memory()[1])
    tracemalloc.stop()
    out["occupied"] = int(mc.cells.size)
    out["occupied_T"] = int(mc.offsets[-1] - mc.offsets[-2])
    out["sparse_bytes"] = mc.nbytes
    out["outside_T"] = int(mc.outside[-1])
    out["mass_T"] = float(mc.mass_inside()[-1])
    out["mean_log_rho_T"] = mean_log_rho_T / num
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="1000,10000,100000,1000000")
    parser.add_argument("--chunk", type=int, default=125_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    sizes = [int(float(s)) for s in args.sizes.split(",")]
    print(f"# density solvers on the arm; {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs, jax {jax.__version__} on {jax.default_backend()}; chunk {args.chunk}")
    print("# times in s (compile apart), memory in MB; dense float64 grid x 41 times would be "
          f"{256**4 * 41 * 8 / 1e12:.1f} TB")
    head = (f"{'N':>8} {'rollout':>8} {'(compile)':>9} {'count':>7} {'count MB':>9} {'count RSS':>9} "
            f"{'char':>7} {'(compile)':>9} {'char RSS':>8} {'cells':>8} {'cells(T)':>8} {'sparse MB':>9} "
            f"{'mass(T)':>7} {'E log rho_T':>11}")
    print(head)
    for num in sizes:
        r = bench(num, args.chunk, args.seed)
        print(
            f"{r['N']:>8d} {r['rollout']:>8.2f} {r['rollout_compile']:>9.2f} {r['count']:>7.3f} "
            f"{r['count_traced'] / 1e6:>9.1f} {r['count_rss'] / 1e6:>9.1f} {r['char']:>7.4f} "
            f"{r['char_compile']:>9.2f} {r['char_rss'] / 1e6:>8.1f} {r['occupied']:>8d} {r['occupied_T']:>8d} "
            f"{r['sparse_bytes'] / 1e6:>9.2f} {r['mass_T']:>7.4f} {r['mean_log_rho_T']:>11.3f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
