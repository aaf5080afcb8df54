"""Particle-rollout throughput of the two-link arm under a constant affine law.

Measures particle-steps per second of :func:`minattention.rollout` on the paper's grid
(40 intervals on [0, 0.5] s, one RK4 step per interval) for N = 10³ … 10⁶ particles, with and
without ``with_log_density``; compile time is reported apart from run time (first call minus
the median of the timed calls, all after ``block_until_ready``). A plain Python loop (NumPy RK4
per particle and step, the same arithmetic as ``TwoLinkArm.dynamics``; its states are checked
against the library's) on 20 particles gives the speed-up ratio, measured in the same run.

A diagnostic section measures what limits the speed: the cost of one float64 ``sin`` in XLA
(a scalar libm call per element) against a vectorisable polynomial ``sin``/``cos`` and a plain
multiply-add, and the rollout speed of the same arm with polynomial trigonometry (same results
to rounding), which the library's arm does not use.

Run: ``.venv/bin/python benchmarks/rollout.py [--quick] [--max-n N]``.
Writes ``benchmarks/results/rollout.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import minattention as ma

sys.path.insert(0, str(Path(__file__).resolve().parent))
from run_all import loadavg  # noqa: E402
from run_all import machine_info as _run_all_machine_info  # noqa: E402

T_END, INTERVALS = 0.5, 40
GAIN = -np.array([[2.0, 0.0, 0.2, 0.0], [0.0, 1.0, 0.0, 0.1]])
FEEDFORWARD = np.array([0.5, -0.5])
RESULTS = Path(__file__).resolve().parent / "results" / "rollout.json"


# ---------------------------------------------------------------------------------------------
# machine


def machine_info() -> dict:
    """run_all's machine record plus the SIMD flags that matter for the trig cost."""
    flags = ""
    try:
        text = Path("/proc/cpuinfo").read_text()
        f = next(line for line in text.splitlines() if line.startswith("flags"))
        flags = " ".join(x for x in ("avx2", "avx512f", "fma") if f" {x}" in f)
    except (OSError, StopIteration):
        pass
    return {**_run_all_machine_info(), "cpu_flags": flags}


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


def timed(fn, reps_for):
    """First call (trace + compile + run; the compile part from JAX's compile events), a
    warm-up call unless the first call already took a minute, then the median of timed calls
    (wall and process CPU time, after ``block_until_ready``)."""
    before = _compile_seconds[0]
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    compile_s = _compile_seconds[0] - before
    warm = first - compile_s
    if first < 60.0:
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        warm = time.perf_counter() - t0
    walls, cpus = [], []
    for _ in range(reps_for(warm)):
        c0, t0 = time.process_time(), time.perf_counter()
        jax.block_until_ready(fn())
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return {
        "first_call_s": first,
        "compile_s": compile_s,
        "run_s": float(np.median(walls)),
        "run_s_all": [float(w) for w in walls],
        "cpu_s": float(np.median(cpus)),
        "timed_runs": len(walls),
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
    """The same sampled-data rollout (no log density) in three layouts, compiled separately:
    the library's scan-inside-vmap, vmap-inside-scan with particle-major [N, n] carry, and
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
# the plain Python baseline: NumPy RK4 per particle and step, TwoLinkArm.dynamics' arithmetic


def numpy_dynamics(p: ma.ArmParams, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    q, dq = x[:2], x[2:]
    c2 = np.cos(q[1])
    m11 = p.I1 + p.I2 + 2.0 * p.M2 * p.L1 * p.S2 * c2 + p.M2 * p.L1**2
    m12 = p.I2 + p.M2 * p.L1 * p.S2 * c2
    M = np.array([[m11, m12], [m12, p.I2 + 0.0 * c2]])
    h = p.M2 * p.L1 * p.S2
    s2, s12 = np.sin(q[1]), np.sin(q[0] + q[1])
    (b11, b12), (b21, b22) = p.viscosity
    b1 = (
        -h * (2.0 * dq[0] + dq[1]) * dq[1] * s2
        + b11 * dq[0]
        + b12 * dq[1]
        + p.gravity * ((p.M1 * p.S1 + p.M2 * p.L1) * np.sin(q[0]) + p.M2 * p.S2 * s12)
    )
    b2 = h * dq[0] ** 2 * s2 + b22 * dq[1] + b21 * dq[0] + p.gravity * p.M2 * p.S2 * s12
    rhs = u - np.array([b1, b2])
    det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    ddq = np.array([M[1, 1] * rhs[0] - M[0, 1] * rhs[1], -M[1, 0] * rhs[0] + M[0, 0] * rhs[1]]) / det
    return np.concatenate([dq, ddq])


def numpy_rollout(p: ma.ArmParams, ts: np.ndarray, K: np.ndarray, v: np.ndarray, x0s: np.ndarray) -> np.ndarray:
    out = np.empty((x0s.shape[0], ts.size, 4))
    for i, x in enumerate(x0s):  # per particle
        out[i, 0] = x
        for k in range(ts.size - 1):  # per step
            dt = ts[k + 1] - ts[k]
            u = K[k] @ x + v[k]
            k1 = numpy_dynamics(p, x, u)
            k2 = numpy_dynamics(p, x + 0.5 * dt * k1, u)
            k3 = numpy_dynamics(p, x + 0.5 * dt * k2, u)
            k4 = numpy_dynamics(p, x + dt * k3, u)
            x = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            out[i, k + 1] = x
    return out


# ---------------------------------------------------------------------------------------------
# diagnostic: the same arm with vectorisable polynomial trigonometry (fdlibm kernels)

_PIO2 = (1.57079632673412561417e00, 6.07710050630396597660e-11, 2.02226624871116645580e-21)
_S = (-1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04,
      2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10)
_C = (4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05,
      -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11)


def poly_sincos(x):
    """sin x, cos x from Cody–Waite reduction and fdlibm's kernels: plain arithmetic that XLA
    vectorises (accurate to about 1 ulp for |x| ≲ 1e5; a diagnostic, not library code)."""
    k = jnp.round(x * (2.0 / np.pi))
    r = ((x - k * _PIO2[0]) - k * _PIO2[1]) - k * _PIO2[2]
    z = r * r
    ps = _S[5]
    for c in _S[4::-1]:
        ps = ps * z + c
    s = r + r * z * ps
    pc = _C[5]
    for c in _C[4::-1]:
        pc = pc * z + c
    c = 1.0 - 0.5 * z + z * z * pc
    q = k - 4.0 * jnp.floor(0.25 * k)
    sin = jnp.where(q == 0, s, jnp.where(q == 1, c, jnp.where(q == 2, -s, -c)))
    cos = jnp.where(q == 0, c, jnp.where(q == 1, -s, jnp.where(q == 2, -c, s)))
    return sin, cos


class PolyTrigArm(ma.TwoLinkArm):
    """TwoLinkArm.dynamics with polynomial sin/cos, sin(q1+q2) by the addition formula and the
    gravity terms left out when g = 0 (the parameters are static)."""

    def __hash__(self):
        return hash(("PolyTrigArm", self.params))

    def __eq__(self, other):
        return type(other) is PolyTrigArm and other.params == self.params

    def dynamics(self, x, u, t=0.0):
        p = self.params
        q1, q2, dq1, dq2 = x[0], x[1], x[2], x[3]
        s2, c2 = poly_sincos(q2)
        h = p.M2 * p.L1 * p.S2
        (b11, b12), (b21, b22) = p.viscosity
        m11 = p.I1 + p.I2 + 2.0 * h * c2 + p.M2 * p.L1**2
        m12 = p.I2 + h * c2
        b1 = -h * (2.0 * dq1 + dq2) * dq2 * s2 + b11 * dq1 + b12 * dq2
        b2 = h * dq1**2 * s2 + b22 * dq2 + b21 * dq1
        if p.gravity != 0.0:
            s1, c1 = poly_sincos(q1)
            s12 = s1 * c2 + c1 * s2
            b1 = b1 + p.gravity * ((p.M1 * p.S1 + p.M2 * p.L1) * s1 + p.M2 * p.S2 * s12)
            b2 = b2 + p.gravity * p.M2 * p.S2 * s12
        r1, r2 = u[0] - b1, u[1] - b2
        det = m11 * p.I2 - m12 * m12
        return jnp.stack([dq1, dq2, (p.I2 * r1 - m12 * r2) / det, (-m12 * r1 + m11 * r2) / det])


def elementwise_costs(n: int = 2_000_000) -> dict:
    """CPU nanoseconds per element of a few float64 kernels (median of 5)."""
    x = jnp.asarray(np.random.default_rng(0).uniform(-3.0, 3.0, n))
    kernels = {
        "multiply_add": lambda x: x * 1.0001 + 0.5,
        "xla_sin": jnp.sin,
        "xla_cos": jnp.cos,
        "poly_sincos (both)": lambda x: poly_sincos(x)[0] + poly_sincos(x)[1],
    }
    out = {}
    for name, fn in kernels.items():
        f = jax.jit(fn)
        jax.block_until_ready(f(x))
        wall, cpu = [], []
        for _ in range(5):
            c0, t0 = time.process_time(), time.perf_counter()
            jax.block_until_ready(f(x))
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        out[name] = {"wall_ns": 1e9 * float(np.median(wall)) / n, "cpu_ns": 1e9 * float(np.median(cpu)) / n}
    s, c = jax.jit(poly_sincos)(x)
    out["poly_sincos_max_abs_error_vs_xla"] = float(max(jnp.max(jnp.abs(s - jnp.sin(x))), jnp.max(jnp.abs(c - jnp.cos(x)))))
    return out


# ---------------------------------------------------------------------------------------------


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="N up to 10^5, fewer repetitions")
    parser.add_argument("--max-n", type=int, default=None, help="largest N (default 10^6, 10^5 with --quick)")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    max_n = args.max_n or (10**5 if args.quick else 10**6)
    sizes = [n for n in (10**3, 10**4, 10**5, 10**6) if n <= max_n]
    reps_for = reps_policy(args.quick)

    arm = ma.TwoLinkArm()
    ts = np.linspace(0.0, T_END, INTERVALS + 1)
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
    py_times = []
    for _ in range(3 if not args.quick else 2):
        t0 = time.perf_counter()
        py_states = numpy_rollout(arm.params, ts, K_np, v_np, x_py)
        py_times.append(time.perf_counter() - t0)
    py_run = float(np.median(py_times))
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

    # --- the library
    print(f"{'N':>8} {'log-density':>11} {'compile s':>10} {'run s':>9} {'steps/s':>10} "
          f"{'per cpu-s':>10} {'x python':>9}")
    for n in sizes:
        x0s = particles(n)
        for with_ld in (False, True):
            stats = timed(lambda: ma.rollout(arm, law, x0s, with_log_density=with_ld), reps_for)
            rate = n * INTERVALS / stats["run_s"]
            entry = {
                "N": n,
                "with_log_density": with_ld,
                **stats,
                "particle_steps_per_s": rate,
                "particle_steps_per_cpu_s": n * INTERVALS / stats["cpu_s"],
                "ratio_vs_python_loop": rate / py_rate,
            }
            record["rollout"].append(entry)
            pcs = entry["particle_steps_per_cpu_s"]
            print(f"{n:>8} {str(with_ld):>11} {stats['compile_s']:>10.2f} {stats['run_s']:>9.4f} "
                  f"{rate:>10.3g} {pcs:>10.3g} {rate / py_rate:>9.0f}",
                  flush=True)
        del x0s

    # --- what limits it
    print("diagnostics:")
    diag: dict = {"elementwise_ns_per_element": elementwise_costs()}
    for name, v in diag["elementwise_ns_per_element"].items():
        print(f"  {name}: {v}")
    n_diag = min(10**5, max_n)
    x0s = particles(n_diag)
    poly = PolyTrigArm(arm.params)
    ref = ma.rollout(arm, law, x0s[:256], with_log_density=True)
    alt = ma.rollout(poly, law, x0s[:256], with_log_density=True)
    diag["poly_trig_arm_max_abs_state_diff"] = float(jnp.max(jnp.abs(ref.states - alt.states)))
    diag["poly_trig_arm_max_abs_log_density_diff"] = float(
        jnp.max(jnp.abs(ref.log_density_change - alt.log_density_change))
    )
    diag["poly_trig_arm"] = []
    for with_ld in (False, True):
        for label, system in (("TwoLinkArm", arm), ("PolyTrigArm", poly)):
            stats = timed(lambda: ma.rollout(system, law, x0s, with_log_density=with_ld), reps_for)
            e = {"system": label, "N": n_diag, "with_log_density": with_ld, **stats,
                 "particle_steps_per_s": n_diag * INTERVALS / stats["run_s"],
                 "particle_steps_per_cpu_s": n_diag * INTERVALS / stats["cpu_s"]}
            diag["poly_trig_arm"].append(e)
            print(f"  {label:12s} N={n_diag} log-density={with_ld}: {e['particle_steps_per_s']:.3g} particle-steps/s")
    diag["layouts"] = []
    lib = lambda: ma.rollout(arm, law, x0s)
    ref_states = np.asarray(lib().states)
    variants = {"library_scan_inside_vmap": lib}
    for name, fn in layout_variants(arm, law, x0s).items():
        assert np.max(np.abs(np.asarray(fn(x0s)[0]) - ref_states)) < 1e-12, name
        variants[name] = lambda fn=fn: fn(x0s)
    for name, fn in variants.items():
        stats = timed(fn, reps_for)
        e = {"layout": name, "N": n_diag, **stats, "particle_steps_per_s": n_diag * INTERVALS / stats["run_s"],
             "particle_steps_per_cpu_s": n_diag * INTERVALS / stats["cpu_s"]}
        diag["layouts"].append(e)
        print(f"  layout {name:34s} N={n_diag}: {e['particle_steps_per_s']:.3g} particle-steps/s "
              f"({e['particle_steps_per_cpu_s']:.3g} per cpu-s)")
    record["diagnostics"] = diag
    record["loadavg_end"] = loadavg()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=2) + "\n")
    print(f"wrote {args.out} (load at end {record['loadavg_end']})")


if __name__ == "__main__":
    main()
