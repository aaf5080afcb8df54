"""Particle-rollout throughput of the two-link arm under a constant affine law.

Measures particle-steps per second of :func:`minattention.rollout` on the paper's grid
(40 intervals on [0, 0.5] s, one RK4 step per interval) for N = 10³ … 10⁶ particles, with and
without ``with_log_density``; compile time is reported apart from run time (first call minus
the median of the timed calls, all after ``block_until_ready``). A plain Python loop (NumPy RK4
per particle and step, the same arithmetic as ``TwoLinkArm.dynamics``; its states are checked
against the library's) on 20 particles gives the speed-up ratio, measured in the same run.

"Before" is measured in the same run: the arm written with ``jnp.sin``/``jnp.cos`` (scalar libm
calls on XLA's CPU backend) on the generic vmap-of-scan rollout, i.e. the implementation before
the fast path (``minattention.systems.LibmTrigArm``, checked against ``TwoLinkArm.dynamics`` to
1e-12); the library's arm uses ``minattention.fastmath.sincos`` and the structure-of-arrays
rollout (``rollout(..., path="components")``, the default for the arm).

A diagnostic section measures what limits the speed: the cost per element of float64 libm
``sin``/``cos``, of the library's vectorisable ``sincos`` and of a plain multiply-add; the cost
of one arm dynamics evaluation on [N] arrays (4 per particle-step), with the library's
trigonometry and with ``jnp.sin``/``cos``; the rollout kernel without the Python front end (the
public rollout inside our own ``jit``); the three paths (jnp trig + generic, fast trig +
generic (``path="generic"``), fast trig + structure-of-arrays); and the layout variants of the
generic path.

A last section counts page faults per call: the library rollout in this process, the same with ``keep="final"``
(only x_T is kept: the arithmetic without result-sized writes), and the library
rollout in a child process started with ``GLIBC_TUNABLES=glibc.malloc.hugetlb=1`` (glibc then
asks for 2 MiB transparent huge pages for its large allocations, which XLA's CPU buffers are).

Run: ``.venv/bin/python benchmarks/rollout.py [--quick] [--max-n N]``.
Writes ``benchmarks/results/rollout.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from _common import (  # first: cache off
    RESULTS, check_same_dynamics, loadavg, machine_info, numpy_rollout, timed_call, timed_once,
)
import minattention as ma
from minattention import paper
from minattention.fastmath import sincos
from minattention.systems import LibmTrigArm as JnpTrigArm  # the arm before the fast path

TS, INTERVALS = paper.time_grid(), paper.INTERVALS  # the paper's 40 intervals on [0, 0.5] s
GAIN = -np.array([[2.0, 0.0, 0.2, 0.0], [0.0, 1.0, 0.0, 0.1]])
FEEDFORWARD = np.array([0.5, -0.5])


# ---------------------------------------------------------------------------------------------
# timing


_COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
)
_compile_seconds = [0.0]


def _on_event(name, duration, **_):
    if name in _COMPILE_EVENTS:
        _compile_seconds[0] += duration


jax.monitoring.register_event_duration_secs_listener(_on_event)


def throughput(n: int, stats: dict) -> dict:
    """Particle-steps per second (wall) and per CPU-second of a timed rollout of ``n`` particles."""
    return {"particle_steps_per_s": n * INTERVALS / stats["run_s"],
            "particle_steps_per_cpu_s": n * INTERVALS / stats["cpu_s"]}


def timed(fn, reps_for):
    """First call (trace + compile + run; the compile part from JAX's compile events), a
    warm-up call unless the first call already took a minute, then the median of timed calls
    (wall and process CPU time, after ``block_until_ready``)."""
    ready = lambda: jax.block_until_ready(fn())
    before = _compile_seconds[0]
    first = timed_once(ready, keep=False).wall_s
    compile_s = _compile_seconds[0] - before
    warm = first - compile_s
    if first < 60.0:
        warm = timed_once(ready, keep=False).wall_s
    t = timed_call(ready, reps=reps_for(warm), warmup=False, samples=True)  # warm already
    return {
        "first_call_s": first,
        "compile_s": compile_s,
        "run_s": t["median_s"],
        "run_s_all": [float(w) for w in t["walls_s"]],
        "cpu_s": t["cpu_s"],
        "timed_runs": t["reps"],
    }


def reps_policy(quick: bool):
    """Number of timed calls after the warm-up, by the warm-up's duration."""

    def reps_for(warm: float) -> int:
        if warm > 20.0:
            return 1 if quick else 2
        if warm > 3.0:
            return 2 if quick else 3
        return 3 if quick else 5

    return reps_for


def layout_variants(system, law, x0s):
    """The generic path's sampled-data rollout (no log density) in two more layouts, compiled
    separately (the generic path itself is scan-inside-vmap): vmap-inside-scan with particle-major [N, n] carry, and
    vmap-inside-scan with a state-major [n, N] carry. Outputs in the library's layout."""
    from minattention.simulate import step

    ts, K, v = law.ts, law.K, law.v
    xs_in = (K[:-1], v[:-1], ts[:-1], jnp.diff(ts))

    @jax.jit
    def particle_major(x0s):
        def body(x, inp):
            gain, ff, t, dt = inp
            xn = jax.vmap(lambda y: step(system, y, gain, ff, t, dt))(x)
            return xn, (xn, x @ gain.T + ff)

        _, (xs, us) = jax.lax.scan(body, x0s, xs_in)
        return jnp.concatenate([x0s[None], xs]).transpose(1, 0, 2), us.transpose(1, 0, 2)

    @jax.jit
    def state_major(x0s):
        def body(x, inp):
            gain, ff, t, dt = inp
            xn = jax.vmap(lambda y: step(system, y, gain, ff, t, dt), in_axes=1, out_axes=1)(x)
            return xn, (xn, gain @ x + ff[:, None])

        _, (xs, us) = jax.lax.scan(body, x0s.T, xs_in)
        return jnp.concatenate([x0s.T[None], xs]).transpose(2, 0, 1), us.transpose(2, 0, 1)

    return {"vmap_inside_scan_particle_major": particle_major, "vmap_inside_scan_state_major": state_major}


# ---------------------------------------------------------------------------------------------
# diagnostics (the plain Python baseline is _common.numpy_rollout)


def elementwise_costs(arm, n: int = 2_000_000) -> dict:
    """Wall and CPU nanoseconds per element of a few float64 kernels (median of 5), and of one
    arm dynamics evaluation on [n] arrays (the structure-of-arrays rollout does 4 per step):
    ``dynamics`` of a state given as 4 arrays [n] and a control as 2 arrays [n] evaluates
    componentwise, as the structure-of-arrays rollout does, for the library's arm and for the
    jnp-trig one. Its output is unstacked again (``tuple(...)``), so that XLA computes each
    component as its own vectorised fusion: a stacked [4, n] output is built by a concatenate
    fusion that is not vectorised and costs several times more than the arithmetic."""
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.uniform(-3.0, 3.0, n))
    state = tuple(jnp.asarray(rng.uniform(-1.0, 1.0, n)) for _ in range(4))
    control = tuple(jnp.asarray(rng.uniform(-1.0, 1.0, n)) for _ in range(2))
    before = JnpTrigArm(arm.params)
    kernels = {
        "multiply_add": lambda x: x * 1.0001 + 0.5,
        "xla_sin": jnp.sin,
        "xla_cos": jnp.cos,
        "fastmath_sincos (both)": lambda x: sum(sincos(x)),
        "arm_dynamics (one evaluation, library trigonometry)": lambda x: tuple(arm.dynamics(state, control)),
        "arm_dynamics (one evaluation, jnp trigonometry)": lambda x: tuple(before.dynamics(state, control)),
    }
    out = {}
    for name, fn in kernels.items():
        f = jax.jit(fn)
        t = timed_call(lambda: jax.block_until_ready(f(x)), reps=5)  # the first call compiles
        out[name] = {"wall_ns": 1e9 * t["median_s"] / n, "cpu_ns": 1e9 * t["cpu_s"] / n}
    s, c = jax.jit(sincos)(x)
    xn = np.asarray(x)
    out["fastmath_sincos_max_ulp_error_vs_numpy"] = float(max(
        np.max(np.abs(np.asarray(s) - np.sin(xn)) / np.spacing(np.abs(np.sin(xn)))),
        np.max(np.abs(np.asarray(c) - np.cos(xn)) / np.spacing(np.abs(np.cos(xn))))))
    return out


# ---------------------------------------------------------------------------------------------


def fault_profile(fn, reps_for) -> dict:
    """Throughput and minor page faults per call of a warm ``fn`` (median of the timed calls)."""
    import resource

    jax.block_until_ready(fn())
    walls, faults = [], []
    for _ in range(max(3, reps_for(0.0))):  # one call at a time: the faults of each are counted around it
        f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        out, wall, _ = timed_once(lambda: jax.block_until_ready(fn()))
        walls.append(wall)
        faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
        del out
    run = float(np.median(walls))
    return {"run_s": run, "minor_faults_per_call": float(np.median(faults)), "calls": len(walls)}


def _fault_child(n: int) -> None:
    """``--fault-child N``: the library rollout's fault profile at N, one JSON line."""
    arm = ma.TwoLinkArm()
    law = ma.AffineLaw.constant(TS, GAIN, FEEDFORWARD)
    rng = np.random.default_rng(0)
    x0s = jnp.asarray(np.concatenate([rng.uniform(-0.05, 0.05, (n, 2)), rng.uniform(-1.0, 1.0, (n, 2))], axis=1))
    e = fault_profile(lambda: ma.rollout(arm, law, x0s), reps_policy(True))
    e["particle_steps_per_s"] = n * INTERVALS / e["run_s"]
    e["GLIBC_TUNABLES"] = os.environ.get("GLIBC_TUNABLES", "")
    print(json.dumps(e))


def main() -> None:
    if len(sys.argv) == 3 and sys.argv[1] == "--fault-child":
        return _fault_child(int(sys.argv[2]))
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="N up to 10^5, fewer repetitions")
    parser.add_argument("--max-n", type=int, default=None, help="largest N (default 10^6, 10^5 with --quick)")
    parser.add_argument("--out", type=Path, default=RESULTS / "rollout.json")
    args = parser.parse_args()
    max_n = args.max_n or (10**5 if args.quick else 10**6)
    sizes = [n for n in (10**3, 10**4, 10**5, 10**6) if n <= max_n]
    reps_for = reps_policy(args.quick)

    arm = ma.TwoLinkArm()
    ts = TS
    law = ma.AffineLaw.constant(ts, GAIN, FEEDFORWARD)
    rng = np.random.default_rng(0)

    def particles(n):
        q = rng.uniform(-0.05, 0.05, (n, 2))
        dq = rng.uniform(-1.0, 1.0, (n, 2))
        return jnp.asarray(np.concatenate([q, dq], axis=1))

    record: dict = {
        "what": "particle-steps/s of minattention.rollout, TwoLinkArm (g = 0), constant affine law, "
        "40 intervals on [0, 0.5] s, 1 RK4 step per interval",
        "machine": machine_info(),
        "loadavg_start": loadavg(),
        "quick": bool(args.quick),
        "rollout": [],
    }
    print(f"machine: {record['machine']['nproc']} cpus, {record['machine']['cpu_model']}, "
          f"jax {jax.__version__} ({jax.default_backend()}), load {record['loadavg_start']}")

    # --- plain Python loop, and its agreement with the library
    n_py = 20
    x_py = np.asarray(particles(n_py))
    K_np, v_np = np.asarray(law.K), np.asarray(law.v)
    numpy_rollout(arm.params, ts, K_np, v_np, x_py[:2])  # warm-up
    py_run = timed_call(lambda: numpy_rollout(arm.params, ts, K_np, v_np, x_py), reps=3 if not args.quick else 2,
                        warmup=False)["median_s"]
    py_states = numpy_rollout(arm.params, ts, K_np, v_np, x_py)
    lib_states = np.asarray(ma.rollout(arm, law, x_py).states)
    py_agree = float(np.max(np.abs(py_states - lib_states)))
    py_rate = n_py * INTERVALS / py_run
    record["python_loop"] = {
        "particles": n_py,
        "run_s": py_run,
        "particle_steps_per_s": py_rate,
        "max_abs_diff_vs_rollout": py_agree,
    }
    print(f"python loop: N={n_py}: {py_run:.3f} s, {py_rate:.3g} particle-steps/s "
          f"(max |Δx| vs rollout {py_agree:.1e})")

    # --- the library, and the implementation before the fast path (JnpTrigArm), same run
    before_arm = JnpTrigArm(arm.params)
    record["jnp_trig_arm_max_rel_diff_vs_library"] = check_same_dynamics(before_arm, arm, atol=1e-12)
    print(f"{'N':>8} {'log-density':>11} {'compile s':>10} {'run s':>9} {'steps/s':>10} "
          f"{'per cpu-s':>10} {'x python':>9} {'before':>10} {'x before':>9}")
    for n in sizes:
        x0s = particles(n)
        for with_ld in (False, True):
            stats = timed(lambda: ma.rollout(arm, law, x0s, with_log_density=with_ld), reps_for)
            before = timed(lambda: ma.rollout(before_arm, law, x0s, with_log_density=with_ld), reps_for)
            rate = throughput(n, stats)["particle_steps_per_s"]
            before_rate = throughput(n, before)["particle_steps_per_s"]
            entry = {
                "N": n,
                "with_log_density": with_ld,
                **stats,
                **throughput(n, stats),
                "ratio_vs_python_loop": rate / py_rate,
                "before": {**before, **throughput(n, before), "ratio_vs_python_loop": before_rate / py_rate},
                "ratio_vs_before": rate / before_rate,
                "loadavg": loadavg(),
            }
            record["rollout"].append(entry)
            pcs = entry["particle_steps_per_cpu_s"]
            print(f"{n:>8} {str(with_ld):>11} {stats['compile_s']:>10.2f} {stats['run_s']:>9.4f} "
                  f"{rate:>10.3g} {pcs:>10.3g} {rate / py_rate:>9.0f} {before_rate:>10.3g} "
                  f"{rate / before_rate:>9.2f}  load {entry['loadavg']}", flush=True)
        final = timed(lambda: ma.rollout(arm, law, x0s, keep="final"), reps_for)
        record.setdefault("rollout_final_only", []).append({"N": n, **final, **throughput(n, final), "loadavg": loadavg()})
        print(f"{n:>8} {'final only':>11} {final['compile_s']:>10.2f} {final['run_s']:>9.4f} "
              f"{throughput(n, final)['particle_steps_per_s']:>10.3g}", flush=True)
        del x0s

    # --- what limits it
    print("diagnostics:")
    diag: dict = {"elementwise_ns_per_element": elementwise_costs(arm)}
    for name, v in diag["elementwise_ns_per_element"].items():
        print(f"  {name}: {v}")
    n_diag = min(10**5, max_n)
    x0s = particles(n_diag)
    ref = ma.rollout(before_arm, law, x0s[:256], with_log_density=True)
    new = ma.rollout(arm, law, x0s[:256], with_log_density=True)
    diag["max_abs_state_diff_vs_before"] = float(jnp.max(jnp.abs(ref.states - new.states)))
    diag["max_abs_log_density_diff_vs_before"] = float(
        jnp.max(jnp.abs(ref.log_density_change - new.log_density_change))
    )
    diag["paths"] = []
    paths = (("jnp trig, generic vmap-of-scan (before)", before_arm, "auto"),
             ("fast trig, generic vmap-of-scan", arm, "generic"),
             ("fast trig, structure-of-arrays (library)", arm, "auto"))
    for with_ld in (False, True):
        for label, system, path in paths:
            stats = timed(lambda: ma.rollout(system, law, x0s, with_log_density=with_ld, path=path), reps_for)
            e = {"path": label, "N": n_diag, "with_log_density": with_ld, **stats, **throughput(n_diag, stats)}
            diag["paths"].append(e)
            print(f"  {label:42s} N={n_diag} log-density={with_ld}: {e['particle_steps_per_s']:.3g} "
                  f"particle-steps/s ({e['particle_steps_per_cpu_s']:.3g} per cpu-s)")
    # the compiled kernel alone (no argument checks), at every N: Python front-end overhead.
    # The public rollout inside our own jit: its checks run once, at tracing; the call is the
    # compiled program.
    kernels = {with_ld: jax.jit(lambda law_, x_, with_ld=with_ld: ma.rollout(arm, law_, x_, with_log_density=with_ld))
               for with_ld in (False, True)}
    diag["kernel_only"] = []
    for n in sizes:
        xk = particles(n)
        for with_ld in (False, True):
            stats = timed(lambda: kernels[with_ld](law, xk), reps_for)
            e = {"N": n, "with_log_density": with_ld, **stats, **throughput(n, stats)}
            diag["kernel_only"].append(e)
            print(f"  kernel only N={n} log-density={with_ld}: {e['particle_steps_per_s']:.3g} "
                  f"particle-steps/s ({e['particle_steps_per_cpu_s']:.3g} per cpu-s)")
    diag["layouts"] = []
    lib = lambda: ma.rollout(arm, law, x0s)
    ref_states = np.asarray(lib().states)
    variants = {"library_structure_of_arrays": lib}
    for name, fn in layout_variants(arm, law, x0s).items():
        assert np.max(np.abs(np.asarray(fn(x0s)[0]) - ref_states)) < 1e-12, name
        variants[name] = lambda fn=fn: fn(x0s)
    for name, fn in variants.items():
        stats = timed(fn, reps_for)
        e = {"layout": name, "N": n_diag, **stats, **throughput(n_diag, stats)}
        diag["layouts"].append(e)
        print(f"  layout {name:34s} N={n_diag}: {e['particle_steps_per_s']:.3g} particle-steps/s "
              f"({e['particle_steps_per_cpu_s']:.3g} per cpu-s)")
    # Page faults: every call returns fresh [N, T+1, n] and [N, T, m] arrays; glibc serves
    # allocations this large with mmap, so each call touches new 4 KiB pages (a fault each,
    # ~3 µs in this VM). The same N in a child process with glibc's huge-page tunable (2 MiB
    # pages through madvise) shows what that costs; keep="final" keeps no trajectory (the
    # arithmetic alone, no result-sized writes).
    final_only = lambda: ma.rollout(arm, law, x0s, keep="final")
    assert np.array_equal(np.asarray(final_only().states[:, -1]), ref_states[:, -1])
    faults = {"N": n_diag, "this_process": fault_profile(lambda: ma.rollout(arm, law, x0s), reps_for),
              "final_state_only": fault_profile(final_only, reps_for)}
    for key in ("this_process", "final_state_only"):
        faults[key]["particle_steps_per_s"] = n_diag * INTERVALS / faults[key]["run_s"]
    env = dict(os.environ, GLIBC_TUNABLES="glibc.malloc.hugetlb=1")
    child = subprocess.run([sys.executable, __file__, "--fault-child", str(n_diag)], env=env,
                           capture_output=True, text=True, check=True)
    faults["child_glibc_malloc_hugetlb"] = json.loads(child.stdout.strip().splitlines()[-1])
    diag["page_faults"] = faults
    for key in ("this_process", "final_state_only", "child_glibc_malloc_hugetlb"):
        e = faults[key]
        print(f"  {key:28s} N={n_diag}: {e['particle_steps_per_s']:.3g} particle-steps/s, "
              f"{e['minor_faults_per_call']:.0f} page faults per call")
    record["diagnostics"] = diag
    record["loadavg_end"] = loadavg()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=2) + "\n")
    print(f"wrote {args.out} (load at end {record['loadavg_end']})")


if __name__ == "__main__":
    main()
