"""Time and memory of one η + gradient and of one Gauss–Newton normal-equations evaluation
against the number of particles N and of time steps T, and a profile of one GN iteration.

Every point runs in a fresh subprocess (so that its memory is its own): the initial law of
Experiment 1 on ``minattention.paper.time_grid(intervals=T)`` (T intervals on the paper's
[0, 0.5] s; built once per T by the driver and passed in a file), ``AttentionProblem`` with N particles, then the jitted call of the point's kind in the
solvers' variables (``minattention.Objective``, the solvers' own: ``minattention.cost.evaluate`` and
``minattention.linearization.normal_equations``, unscaled), timed warm (first call = compile + run, then the median of repeated calls):

* ``value_and_grad``: η and its exact gradient (reverse mode through the particle rollouts);
* ``normal_equations``: (η, Jᵀr, JᵀJ), J from the state sensitivities — for the grid
  parametrisation (Z = (T+1)(mn+m) variables: every grid value of K and v) and for the
  library's default spline basis (16 cubic B-spline coefficients per entry, Z = 160).

Memory: the peak resident set (VmHWM) of the process at the end (includes compilation), and the peak of the
resident set sampled every millisecond during the warm calls minus the resident set just
before them (the working memory of one evaluation; XLA frees its buffers afterwards; the point
workers run with ``MALLOC_MMAP_THRESHOLD_=65536 MALLOC_TRIM_THRESHOLD_=0`` so that freed memory
leaves the resident set — without it glibc keeps it and the working set reads ≈ 0). The
growth exponents are least-squares slopes of log(time) and log(memory) against log N and
log T (1 = linear).

The profile (``--profile``, on by default) times the jitted pieces of one normal-equations
evaluation at N = 256, T = 40: the rollout alone, ``linearization.state_sensitivities``,
``linearization.residual_jacobian`` (sensitivities + one jvp of the residuals per column of J), JᵀJ and
Jᵀr on a J of the same size, the whole generic normal equations built from them, and the
library's ``normal_equations`` (the fused scan for the default η, J never formed); shares are of
the generic path, and ``fused_speedup`` = generic / fused; and one Gauss–Newton iteration
as the solver runs it (normal equations, the damped solve in NumPy, one trial η), and the
damped Z×Z solve alone in NumPy (as the solver does it) and jitted in XLA.

Run: ``.venv/bin/python benchmarks/scaling.py [--quick] [--no-profile]``.
Writes ``benchmarks/results/scaling.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

import _common  # X_INIT, GOAL: read where used (reading them imports minattention; rss_start comes before)
from _common import (
    RESULTS,
    fit_exponent,
    loadavg,
    machine_info,
    timed_call,
    timed_once,
    write_json,
)
MARKER = "RESULT-JSON "
PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_bytes() -> int:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * PAGE


class PeakRSS:
    """Samples the resident set every ``interval`` s in a thread while the block runs."""

    def __init__(self, interval: float = 1e-3) -> None:
        self.interval = interval

    def __enter__(self):
        self.before = rss_bytes()
        self.peak = self.before
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def _run(self):
        while not self._stop.is_set():
            self.peak = max(self.peak, rss_bytes())
            time.sleep(self.interval)

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, rss_bytes())
        return False


def maxrss_bytes() -> int:
    """Peak resident set of this process image (VmHWM). Not ``ru_maxrss``: on Linux that carries
    the parent's peak over fork + exec, so every child would report at least the driver's."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


# ---------------------------------------------------------------------------------------------
# worker: one point


def _setup(point: dict):
    import jax.numpy as jnp

    import minattention as ma

    data = np.load(point["law_file"])
    ts = data["ts"]
    law = ma.AffineLaw(jnp.asarray(ts), jnp.asarray(data["K"]), jnp.asarray(data["v"]))
    problem = ma.AttentionProblem(ma.TwoLinkArm(), law.ts, ma.paper_arm_initial_density(_common.X_INIT), _common.GOAL,
                                  num_particles=point["N"], seed=0)
    basis = None if point.get("basis") in (None, "grid") else ma.spline_basis_matrix(law.ts, int(point["basis"]))
    obj = ma.Objective(problem, basis=basis)
    return ma, problem, law, obj, obj.pack(law.K, law.v)


def worker_point(point: dict) -> dict:
    import jax

    out = {"point": point, "rss_start": rss_bytes()}
    ma, problem, law, obj, z = _setup(point)
    if point["kind"] == "value_and_grad":
        fn = lambda: jax.block_until_ready(obj.value_and_grad(z))
        reps = 5
    elif point["kind"] == "normal_equations":
        fn = lambda: obj.normal_equations(z)
        reps = 3
    else:
        raise SystemExit(f"unknown kind {point['kind']!r}")
    out["rss_setup"] = rss_bytes()
    _, out["first_s"], out["first_cpu_s"] = timed_once(fn, keep=False)  # compile + first run
    out["maxrss_after_compile"] = maxrss_bytes()
    with PeakRSS() as peak:
        t = timed_call(fn, reps=reps, min_time=0.5)
    out.update({k: t[k] for k in ("median_s", "min_s", "cpu_s", "reps")})
    out["compile_s"] = max(out["first_s"] - out["median_s"], 0.0)
    out["rss_before_run"] = peak.before
    out["run_peak_rss"] = peak.peak
    out["run_working_bytes"] = peak.peak - peak.before
    out["maxrss"] = maxrss_bytes()
    T = int(law.ts.shape[0]) - 1
    nb = T + 1 if point.get("basis") in (None, "grid") else int(point["basis"])
    Z = nb * (2 * 4 + 2)
    R = point["N"] * 4 + (T + 1) * 8 + point["N"] * T * 2  # terminal, state attention, time attention
    out.update({"T": T, "Z": Z, "R": R,
                "bytes_jacobian": R * Z * 8, "bytes_sensitivities": point["N"] * (T + 1) * 4 * Z * 8})
    return out


def worker_profile(point: dict) -> dict:
    import jax
    import jax.numpy as jnp

    from minattention.linearization import residual_jacobian, state_sensitivities

    ma, problem, law, obj, z = _setup(point)
    K, v = obj.unpack(z)
    x0s = problem.particles
    system, ts, sub = problem.system, problem.ts, problem.substeps
    basis = obj.basis
    out: dict = {"point": point}

    # the public rollout inside our own jit: the compiled rollout without its Python front end
    rollout = jax.jit(lambda K, v, x0s: ma.rollout(system, ma.AffineLaw(ts, K, v), x0s, substeps=sub).states)
    sens = jax.jit(lambda K, v, x0s: state_sensitivities(system, ts, K, v, x0s, sub, basis))
    rjac = jax.jit(lambda K, v, x0s: residual_jacobian(problem.with_particles(x0s), K, v, basis))
    r, J = rjac(K, v, x0s)
    jtj = jax.jit(lambda J: J.T @ J)
    jtr = jax.jit(lambda J, r: J.T @ r)

    def generic(K, v, x0s):
        r_, J_ = residual_jacobian(problem.with_particles(x0s), K, v, basis)
        return jnp.sum(r_**2), J_.T @ r_, J_.T @ J_

    generic = jax.jit(generic)
    pieces = {
        "rollout": lambda: jax.block_until_ready(rollout(K, v, x0s)),
        "value": lambda: obj.value(z),
        "value_and_grad": lambda: jax.block_until_ready(obj.value_and_grad(z)),
        "state_sensitivities": lambda: jax.block_until_ready(sens(K, v, x0s)),
        "residual_jacobian": lambda: jax.block_until_ready(rjac(K, v, x0s)),
        "JtJ": lambda: jax.block_until_ready(jtj(J)),
        "Jtr": lambda: jax.block_until_ready(jtr(J, r)),
        "normal_equations_generic": lambda: jax.block_until_ready(generic(K, v, x0s)),
        "normal_equations": lambda: obj.normal_equations(z),
    }
    times = {name: timed_call(fn, reps=3, min_time=0.3) for name, fn in pieces.items()}
    # one GN iteration as the Gauss–Newton solver runs it: linearise, damped solve, one trial eta
    _, g, H = obj.normal_equations(z)
    d = np.maximum(np.diag(H), 1e-12 * np.diag(H).max())

    def gn_iteration():
        _, g_, H_ = obj.normal_equations(z)
        delta = -np.linalg.solve(H_ + 1e-3 * np.diag(d), g_)
        obj.value(z + jnp.asarray(delta))

    times["damped_solve_numpy"] = timed_call(lambda: np.linalg.solve(H + 1e-3 * np.diag(d), g), reps=5)
    solve_xla = jax.jit(lambda H, d, g: jnp.linalg.solve(H + 1e-3 * jnp.diag(d), g))
    Hj, dj, gj = jnp.asarray(H), jnp.asarray(d), jnp.asarray(g)
    times["damped_solve_xla"] = timed_call(lambda: jax.block_until_ready(solve_xla(Hj, dj, gj)), reps=5)
    out["openblas_num_threads"] = os.environ.get("OPENBLAS_NUM_THREADS")
    times["gn_iteration"] = timed_call(gn_iteration, reps=3)
    R_, Z_ = (int(s) for s in J.shape)
    ne = times["normal_equations_generic"]["median_s"]  # the shares describe the generic path
    s_ = times["state_sensitivities"]["median_s"]
    rj = times["residual_jacobian"]["median_s"]
    out.update({
        "times": times, "R": R_, "Z": Z_,
        "jacobian_zero_fraction": float(jnp.mean(J == 0)),
        "jtj_gflop": 2 * R_ * Z_ * Z_ / 1e9,
        "jtj_gflops_per_s": 2 * R_ * Z_ * Z_ / 1e9 / times["JtJ"]["median_s"],
        "fused_speedup": ne / times["normal_equations"]["median_s"],
        "share_of_normal_equations": {
            "state_sensitivities": s_ / ne,
            "jvp_columns": max(rj - s_, 0.0) / ne,
            "JtJ": times["JtJ"]["median_s"] / ne,
            "rest": max(ne - rj - times["JtJ"]["median_s"] - times["Jtr"]["median_s"], 0.0) / ne,
        },
        "maxrss": maxrss_bytes(),
    })
    return out


# ---------------------------------------------------------------------------------------------
# driver


#: glibc keeps freed heap memory resident and raises its mmap threshold after large frees, so the
#: resident set would not fall between evaluations; with a fixed threshold and trimming, freed
#: buffers go back to the system and the sampled peak − baseline is the evaluation's working set.
MALLOC_ENV = {"MALLOC_MMAP_THRESHOLD_": "65536", "MALLOC_TRIM_THRESHOLD_": "0"}


def run_worker(mode: str, point: dict, timeout: float) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), f"--worker-{mode}", json.dumps(point)]
    env = dict(os.environ, **(MALLOC_ENV if mode == "point" else {}))
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        return {"point": point, "error": f"timed out after {timeout:.0f} s"}
    for line in reversed(proc.stdout.splitlines()):
        if line.startswith(MARKER):
            return json.loads(line[len(MARKER):])
    return {"point": point, "error": f"exit {proc.returncode}", "stderr_tail": proc.stderr[-2000:]}


def build_laws(Ts, folder: Path) -> dict[int, str]:
    import minattention as ma

    files = {}
    for T in Ts:
        ts = ma.paper.time_grid(intervals=T)  # T intervals on the paper's horizon
        init = ma.initial_law(ma.TwoLinkArm(), _common.X_INIT, _common.GOAL, ts)
        path = folder / f"law_T{T}.npz"
        np.savez(path, ts=np.asarray(init.law.ts), K=np.asarray(init.law.K), v=np.asarray(init.law.v))
        files[T] = str(path)
    return files


def fits(points: list[dict], var: str, kind: str, basis, fixed: dict, min_x: int = 0) -> dict:
    sel = [p for p in points if "error" not in p and p["point"]["kind"] == kind and p["point"].get("basis") == basis
           and all(p["point"][k] == v for k, v in fixed.items()) and p["point"][var] >= min_x]
    sel.sort(key=lambda p: p["point"][var])
    xs = [p["point"][var] for p in sel]
    added = [p["maxrss"] - p["rss_setup"] for p in sel]  # peak over the setup: compilation + evaluation
    slope = float(np.polyfit(xs, added, 1)[0]) if len(xs) >= 2 else None
    return {
        "x": xs,
        "time_exponent": fit_exponent(xs, [p["median_s"] for p in sel]),
        "cpu_exponent": fit_exponent(xs, [p["cpu_s"] for p in sel]),
        "working_memory_exponent": fit_exponent(xs, [max(p["run_working_bytes"], 1) for p in sel]),
        "peak_over_setup_exponent": fit_exponent(xs, added),
        "peak_over_setup_bytes_per_unit": slope,
        "maxrss_exponent": fit_exponent(xs, [p["maxrss"] for p in sel]),
        "analytic_bytes_exponent": fit_exponent(xs, [p["bytes_jacobian"] + p["bytes_sensitivities"] for p in sel])
        if kind == "normal_equations" else None,
    }


def all_fits(points: list[dict], bases) -> dict:
    exps = {}
    for kind, b in [("value_and_grad", None)] + [("normal_equations", b) for b in bases]:
        label = kind if b is None else f"{kind}/{b}"
        exps[label] = {
            "vs_N": fits(points, "N", kind, b, {"T": 40}),
            "vs_N_from_256": fits(points, "N", kind, b, {"T": 40}, min_x=256),
            "vs_T": fits(points, "T", kind, b, {"N": 256}),
        }
    return exps


def print_fits(exps: dict) -> None:
    print("growth exponents (slope of log time / log memory; memory = peak RSS over the RSS after setup):")
    f = lambda x: "  n/a" if x is None else f"{x:5.2f}"
    for label, e in exps.items():
        per = e["vs_N_from_256"]["peak_over_setup_bytes_per_unit"]
        print(f"  {label:24s} time~N^{f(e['vs_N']['time_exponent'])} (N>=256: N^{f(e['vs_N_from_256']['time_exponent'])}) "
              f"mem~N^{f(e['vs_N_from_256']['peak_over_setup_exponent'])} (N>=256, {0 if per is None else per / 1e6:.2f} MB/particle)  "
              f"time~T^{f(e['vs_T']['time_exponent'])} mem~T^{f(e['vs_T']['peak_over_setup_exponent'])}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="N = 64, 256, 1024; T = 20, 40, 80; spline basis only")
    parser.add_argument("--sizes", default=None, help="N values (default 64..4096; quick 64,256,1024)")
    parser.add_argument("--steps", default="20,40,80", help="T values (at N = 256)")
    parser.add_argument("--bases", default=None,
                        help="normal-equations parametrisations: grid and/or B-spline sizes (default grid,16; quick 16)")
    parser.add_argument("--profile-bases", default=None, help="parametrisations profiled (default grid,16; quick 16)")
    parser.add_argument("--no-profile", action="store_true")
    parser.add_argument("--timeout", type=float, default=1200.0)
    parser.add_argument("--worker-point", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--worker-profile", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--refit", type=Path, default=None, help="recompute the exponents of an existing JSON and rewrite it")
    parser.add_argument("--out", type=Path, default=RESULTS / "scaling.json")
    args = parser.parse_args()
    if args.refit:
        record = json.loads(args.refit.read_text())
        kinds = {p["point"].get("basis") for p in record["points"] if p.get("point", {}).get("kind") == "normal_equations"}
        record["exponents"] = all_fits(record["points"], [b for b in ("grid", 16, 8, 12, 24, 32) if b in kinds])
        print_fits(record["exponents"])
        write_json(args.refit, record)
        return
    if args.worker_point or args.worker_profile:
        res = worker_point(json.loads(args.worker_point)) if args.worker_point else worker_profile(json.loads(args.worker_profile))
        print(MARKER + json.dumps(res, default=float), flush=True)
        return

    record: dict = {"machine": machine_info(), "loadavg_start": loadavg(), "quick": args.quick}
    m = record["machine"]
    print(f"# scaling: {m['cpu_model']}, {m['nproc']} CPUs, jax {m['jax']} ({m['backend']}), load {record['loadavg_start']}",
          flush=True)
    sizes = [int(s) for s in args.sizes.split(",")] if args.sizes else (
        [64, 256, 1024] if args.quick else [64, 128, 256, 512, 1024, 2048, 4096])
    steps = [int(s) for s in args.steps.split(",")]
    parse_bases = lambda text: [b if b == "grid" else int(b) for b in text.split(",")]
    bases = parse_bases(args.bases or ("16" if args.quick else "grid,16"))
    profile_bases = parse_bases(args.profile_bases or ("16" if args.quick else "grid,16"))
    tmp = Path(tempfile.mkdtemp(prefix="ma-scaling-"))
    laws = build_laws(sorted(set(steps) | {40}), tmp)

    specs = []
    for N in sizes:
        specs.append({"N": N, "T": 40, "kind": "value_and_grad", "basis": None})
        for b in bases:
            specs.append({"N": N, "T": 40, "kind": "normal_equations", "basis": b})
    for T in steps:
        if T == 40 and 256 in sizes:
            continue
        specs.append({"N": 256, "T": T, "kind": "value_and_grad", "basis": None})
        for b in bases:
            if b != "grid" and b > T + 1:
                continue
            specs.append({"N": 256, "T": T, "kind": "normal_equations", "basis": b})
    head = f"{'kind':18s} {'basis':>5s} {'N':>5s} {'T':>3s} {'Z':>4s} {'compile s':>9s} {'warm s':>8s} {'cpu s':>7s} {'work MB':>8s} {'maxrss MB':>9s}"
    print(head, flush=True)
    points = []
    for spec in specs:
        spec = dict(spec, law_file=laws[spec["T"]])
        res = run_worker("point", spec, args.timeout)
        points.append(res)
        if "error" in res:
            print(f"{spec['kind']:18s} {str(spec['basis']):>5s} {spec['N']:5d} {spec['T']:3d}  error: {res['error']}", flush=True)
            continue
        print(f"{spec['kind']:18s} {str(spec['basis']):>5s} {spec['N']:5d} {spec['T']:3d} {res['Z']:4d} {res['compile_s']:9.2f} "
              f"{res['median_s']:8.4f} {res['cpu_s']:7.4f} {res['run_working_bytes'] / 1e6:8.1f} {res['maxrss'] / 1e6:9.1f}",
              flush=True)
    for p in points:
        p.get("point", {}).pop("law_file", None)
    record["points"] = points
    exps = all_fits(points, bases)
    record["exponents"] = exps
    print_fits(exps)

    if not args.no_profile:
        prof = {}
        for b in profile_bases:
            res = run_worker("profile", {"N": 256, "T": 40, "basis": b, "law_file": laws[40]}, args.timeout)
            res.get("point", {}).pop("law_file", None)
            prof[str(b)] = res
            if "error" in res:
                print(f"profile {b}: {res['error']}")
                continue
            t = res["times"]
            print(f"profile (N = 256, T = 40, basis {b}, Z = {res['Z']}, R = {res['R']}):")
            for name, v in t.items():
                print(f"  {name:22s} {v['median_s'] * 1e3:9.2f} ms  (cpu {v['cpu_s'] * 1e3:8.2f} ms, compile {v['compile_s']:6.2f} s)")
            sh = res["share_of_normal_equations"]
            print(f"  fused normal_equations {res['fused_speedup']:.1f}x faster than the generic path")
            print(f"  share of the generic normal equations: sensitivities {sh['state_sensitivities']:.0%}, jvp columns "
                  f"{sh['jvp_columns']:.0%}, JtJ {sh['JtJ']:.0%} ({res['jtj_gflop']:.2f} GFLOP at "
                  f"{res['jtj_gflops_per_s']:.1f} GFLOP/s), J zeros {res['jacobian_zero_fraction']:.0%}")
        record["profile"] = prof
    record["loadavg_end"] = loadavg()
    write_json(args.out, record)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
