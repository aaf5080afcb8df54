"""Run every benchmark of ``benchmarks/`` and collect the results (``make bench``).

Each benchmark runs as its own subprocess (fresh process: its compile times are cold), with
``--quick`` where it takes that flag. Their JSON outputs (``benchmarks/results/<name>.json``) are
collected into ``benchmarks/results/summary.json``, and the headline figures into a markdown
table ``benchmarks/results/summary.md`` (machine, times, ratios) for the README. Benchmarks that
write no JSON have their printed output kept in the summary instead (``stdout_tail``).

Run: ``.venv/bin/python benchmarks/run_all.py [--quick] [--only end_to_end,scaling] [--skip ...]``
(``--quick`` keeps the whole run to a few minutes on an idle 2-core machine; the full run takes
much longer). ``--collect`` rebuilds the summary from the JSON files already there, running
nothing.

The helpers the benchmarks share (machine description, load average, timing, JSON output,
the NumPy reference arm) are in ``benchmarks/_common.py``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from _common import HERE, RESULTS, ROOT, loadavg, machine_info, timed_once, write_json


# ---------------------------------------------------------------------------------------------
# driver

#: name -> (JSON it writes, or None; extra arguments for --quick where it has no --quick flag)
KNOWN = {
    "end_to_end": ("end_to_end.json", []),
    "baseline_numpy": ("baseline_numpy.json", []),
    "scaling": ("scaling.json", []),
    "rollout": ("rollout.json", []),
    "density": (None, ["--sizes", "1000,10000,100000"]),
    "initial_law": (None, ["--particles", "500"]),
    "variants": ("variants.json", []),
    "particles": ("particles.json", []),
}


#: scripts that are not benchmarks of this checkout alone: name -> why run_all leaves them out
MANUAL = {"before_after": "compares two commits: needs --before REV (run it by hand)"}


def discover() -> list[str]:
    """Benchmarks: the known ones first (in order), then any other ``benchmarks/*.py`` (not
    ``run_all``, not ``_*`` helper modules, not the :data:`MANUAL` scripts)."""
    names = [n for n in KNOWN if (HERE / f"{n}.py").exists()]
    names += sorted(p.stem for p in HERE.glob("*.py")
                    if p.stem not in KNOWN and p.stem not in MANUAL and p.stem != "run_all" and not p.stem.startswith("_"))
    return names


def accepts(script: Path, flag: str) -> bool:
    """Whether the script's argument parser mentions ``flag`` (read from its source)."""
    try:
        return f'"{flag}"' in script.read_text() or f"'{flag}'" in script.read_text()
    except OSError:
        return False


def run_one(name: str, quick: bool, timeout: float) -> dict:
    script = HERE / f"{name}.py"
    json_name, quick_extra = KNOWN.get(name, (f"{name}.json", []))
    cmd = [sys.executable, str(script)]
    if quick:
        if accepts(script, "--quick"):
            cmd.append("--quick")
        elif quick_extra and accepts(script, quick_extra[0]):
            cmd += quick_extra  # a smaller problem through the script's own arguments
    info = {"name": name, "command": " ".join([".venv/bin/python", f"benchmarks/{name}.py"] + cmd[2:]),
            "loadavg_start": loadavg()}
    print(f"== {info['command']}", flush=True)
    start_wall = time.time()

    def run():  # the process, or its timeout: wall_s is its wall time either way
        try:
            return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired as exc:
            return exc

    proc, info["wall_s"], _ = timed_once(run)
    if isinstance(proc, subprocess.TimeoutExpired):
        info["returncode"] = None
        info["error"] = f"timed out after {timeout:.0f} s"
        stdout = proc.stdout.decode() if isinstance(proc.stdout, bytes) else (proc.stdout or "")
        stderr = proc.stderr.decode() if isinstance(proc.stderr, bytes) else (proc.stderr or "")
    else:
        info["returncode"] = proc.returncode
        stdout, stderr = proc.stdout, proc.stderr
    info["loadavg_end"] = loadavg()
    sys.stdout.write(stdout[-6000:])
    if info.get("returncode") not in (0, None):
        sys.stdout.write(stderr[-3000:])
        info["error"] = f"exit code {info['returncode']}"
    info["stdout_tail"] = stdout[-8000:]
    info["stderr_tail"] = stderr[-3000:] if info.get("error") else ""
    path = RESULTS / json_name if json_name else None
    if path is not None and path.exists():
        info["json"] = str(path.relative_to(ROOT))
        info["json_fresh"] = path.stat().st_mtime >= start_wall - 1
        try:
            info["result"] = json.loads(path.read_text())
        except ValueError as exc:
            info["json_error"] = str(exc)
    print(f"== {name}: {info['wall_s']:.0f} s{', ' + info['error'] if info.get('error') else ''}", flush=True)
    return info


# ---------------------------------------------------------------------------------------------
# summary


def _f(x, fmt=".3g", none="–"):
    if x is None:
        return none
    try:
        return format(x, fmt)
    except (TypeError, ValueError):
        return str(x)


def summary_markdown(summary: dict) -> str:
    m = summary.get("machine", {})
    runs = {r["name"]: r for r in summary.get("benchmarks", [])}
    lines = [
        "### Benchmark summary" + (" (quick)" if summary.get("quick") else ""),
        "",
        f"Machine: {m.get('nproc')} CPUs ({m.get('cpu_model')}), {m.get('memory_gb')} GB; Python {m.get('python')}, "
        f"NumPy {m.get('numpy')}, JAX {m.get('jax')} ({m.get('backend')}, float64); commit {m.get('git_commit')}; "
        f"load average at start {m.get('loadavg')} (shared machine: compare ratios measured in the same run, "
        "not absolute times). Times are wall-clock unless marked CPU.",
        "",
    ]
    e2e = runs.get("end_to_end", {}).get("result")
    if e2e:
        lines += [
            "**Experiment 1 end to end** (initial law + solve to ε_tol = 5e-5; cold = fresh process incl. import "
            "and compilation; warm = second run in the process; re-solve = goal moved 1 cm, started from the solution; "
            "Z = optimised variables; hand error = terminal hand position error of the nominal path; the re-solve "
            "column is the last re-solve run: warm-started from the previous Gauss–Newton model where the optimizer has one):",
            "",
            "| run (load at start) | configuration | N | Z | cold s | warm s (init + solve) | iterations | evaluations | s / iteration | η initial → final | hand error mm | converged | re-solve ms (iterations) |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        sources = [("end_to_end.json", e2e)] + sorted(summary.get("extra_end_to_end", {}).items())
        for label, res in sources:
            load = res.get("loadavg_start")
            tag = f"{label} ({load[0]:.1f})" if load else label
            for r in res.get("runs", []):
                if "error" in r:
                    lines.append(f"| {tag} | {r['config']['name']} | {r['config']['particles']} | | {r['error']} | | | | | | | | |")
                    continue
                c, w, rs = r["cold"], r["warm"], r["resolve"]["runs"][-1]
                lines.append(
                    f"| {tag} | {r['config']['name']} | {r['config']['particles']} | {w.get('variables')} | {c['total_with_import_s']:.1f} | "
                    f"{w['total_s']:.1f} ({w['initial_law_s']:.2f} + {w['solve_s']:.1f}) | {w['iterations']} | {w['evaluations']} | "
                    f"{w['per_iteration_s']:.3f} | {w['eta_initial']:.4g} → {w['eta_final']:.4g} | {w['nominal_hand_error_mm']:.2f} | "
                    f"{'yes' if w['converged'] else 'NO'} | {rs['solve_s'] * 1e3:.0f} ({rs['iterations']}{'' if rs['converged'] else ', not converged'}) |"
                )
        goals = e2e.get("goals", {})
        lim = goals.get("limits_s", {})
        lines += ["", f"Goals (issue 7): warm ≤ {lim.get('experiment1_warm_s')} s, cold ≤ {lim.get('experiment1_cold_s')} s, "
                      f"warm re-solve ≤ {_f(lim.get('resolve_warm_s', 0) * 1e3, '.0f')} ms (met only if the run converged):", ""]
        best = {}
        for r in e2e.get("runs", []):
            if "error" not in r and r["warm"]["converged"]:
                n = r["config"]["particles"]
                best[n] = min(best.get(n, float("inf")), r["warm"]["eta_final"])
        eta_of = {f"{r['config']['name']}/N={r['config']['particles']}": (r["warm"]["eta_final"], r["config"]["particles"])
                  for r in e2e.get("runs", []) if "error" not in r}
        for key, g in goals.get("by_config", {}).items():
            mark = lambda b: "met" if b else "not met"
            eta, n = eta_of.get(key, (None, None))
            quality = f"; η = {eta / best[n]:.3g} × the lowest η at this N" if eta is not None and n in best else ""
            lines.append(f"- {key}: warm {g['experiment1_warm_s']:.1f} s ({mark(g['experiment1_warm_met'])}), "
                         f"cold {g['experiment1_cold_s']:.1f} s ({mark(g['experiment1_cold_met'])}), "
                         f"re-solve {g['resolve_warm_s'] * 1e3:.0f} ms{' (' + g['resolve_kind'] + ')' if g.get('resolve_kind') else ''} "
                         f"({mark(g['resolve_warm_met'])}; cold-start re-solve {g.get('resolve_cold_start_s', float('nan')) * 1e3:.0f} ms){quality}")
        lines += ["", "\"Converged\" is the paper's rule |Δη|/η ≤ ε_tol, which also fires when an optimiser stalls: "
                      "compare the final η (a time goal met at 100× the lowest η is not a solution of the same quality)."]
        lines.append("")
    base = runs.get("baseline_numpy", {}).get("result")
    if base:
        b, lib, ra = base["baseline"], base["library"], base["ratios"]
        n = base["problem"]["particles"]
        lines += [
            f"**Versus the straightforward implementation** (NumPy, loops per particle and step, finite differences; "
            f"N = {n}, Z = {base['problem']['variables']}; η agrees to {base['eta']['rel_diff']:.1e} relative"
            + ("; finite-difference columns timed: " + str(b["fd_columns_timed"]) + ", extrapolated to Z" if b.get("extrapolated") else "")
            + "):",
            "",
            "| quantity | NumPy loops | minattention (jit) | ratio |",
            "|---|---|---|---|",
            f"| η | {b['eta_s'] * 1e3:.1f} ms | {lib['value']['median_s'] * 1e3:.3f} ms | {ra['eta']:.0f}× |",
            f"| η + gradient | {b['eta_and_gradient_s']:.2f} s | {lib['value_and_grad']['median_s'] * 1e3:.2f} ms | {ra['eta_and_gradient']:.0f}× |",
            f"| Gauss–Newton normal equations | {b['normal_equations_s']:.2f} s | {lib['normal_equations']['median_s'] * 1e3:.1f} ms | {ra['normal_equations']:.0f}× |",
        ]
        n256 = base.get("n256")
        if n256:
            gn = n256["gauss_newton_solve_projected"]
            lines.append(f"| η at N = 256 | {n256['eta_numpy_s']:.2f} s | {n256['library']['value']['median_s'] * 1e3:.2f} ms | {n256['ratio_eta']:.0f}× |")
            lines.append(f"| Gauss–Newton solve, N = 256, grid (Z = 410), {gn['iterations']} iterations (projected from the above) | {gn['numpy_s'] / 3600:.1f} h | {gn['library_s']:.0f} s | {gn['ratio']:.0f}× |")
        met = lambda x: "met" if x >= 100 else "not met"
        lines += ["", f"Goal ≥ 100×: η + gradient {ra['eta_and_gradient']:.0f}× ({met(ra['eta_and_gradient'])}), "
                      f"normal equations {ra['normal_equations']:.0f}× ({met(ra['normal_equations'])}), "
                      f"η alone {ra['eta']:.0f}× ({met(ra['eta'])}; at N = {n} the library's η is a ~0.3 ms call, "
                      "mostly dispatch)" + (f", η at N = 256 {n256['ratio_eta']:.0f}× ({met(n256['ratio_eta'])})" if n256 else "") + ".", ""]
    sc = runs.get("scaling", {}).get("result")
    if sc:
        lines += ["**Scaling** (warm, one fresh process per point; growth exponent = slope of log time (or memory) against "
                  "log N or log T, 1 = linear; memory = peak RSS of the process over its RSS after setup, i.e. compilation + "
                  "evaluation):", "",
                  "| evaluation | time ~ N^a | (N ≥ 256) | memory ~ N^b (N ≥ 256) | MB per particle | time ~ T^c | memory ~ T^d |",
                  "|---|---|---|---|---|---|---|"]
        for label, e in sc.get("exponents", {}).items():
            per = e["vs_N_from_256"].get("peak_over_setup_bytes_per_unit")
            lines.append(f"| {label} | {_f(e['vs_N']['time_exponent'], '.2f')} | {_f(e['vs_N_from_256']['time_exponent'], '.2f')} | "
                         f"{_f(e['vs_N_from_256'].get('peak_over_setup_exponent'), '.2f')} | {_f(None if per is None else per / 1e6, '.2f')} | "
                         f"{_f(e['vs_T']['time_exponent'], '.2f')} | {_f(e['vs_T'].get('peak_over_setup_exponent'), '.2f')} |")
        pts = [p for p in sc.get("points", []) if "error" not in p]
        if pts:
            lines += ["", "| evaluation | N | T | Z | warm ms | CPU ms | compile s | peak − setup MB | peak RSS MB | J + sensitivities MB |",
                      "|---|---|---|---|---|---|---|---|---|---|"]
            for p in pts:
                q = p["point"]
                label = q["kind"] if q["kind"] == "value_and_grad" else f"{q['kind']}/{q['basis']}"
                an = f"{(p['bytes_jacobian'] + p['bytes_sensitivities']) / 1e6:.0f}" if q["kind"] == "normal_equations" else "–"
                lines.append(f"| {label} | {q['N']} | {p['T']} | {p['Z']} | {p['median_s'] * 1e3:.1f} | {p['cpu_s'] * 1e3:.1f} | "
                             f"{p['compile_s']:.1f} | {(p['maxrss'] - p['rss_setup']) / 1e6:.0f} | {p['maxrss'] / 1e6:.0f} | {an} |")
        for b, pr in sc.get("profile", {}).items():
            if "error" in pr:
                continue
            t, sh = pr["times"], pr["share_of_normal_equations"]
            ms = lambda k: f"{t[k]['median_s'] * 1e3:.0f} ms"
            fused = (f"fused normal equations (the library's path for the default η) {ms('normal_equations')}, "
                     f"{pr['fused_speedup']:.1f}× faster than the generic path; " if "fused_speedup" in pr else "")
            generic = "normal_equations_generic" if "normal_equations_generic" in t else "normal_equations"
            lines += ["", f"Profile of one Gauss–Newton iteration (N = 256, T = 40, basis {b}, Z = {pr['Z']}, R = {pr['R']}): "
                          + fused +
                          f"generic normal equations {ms(generic)} = state sensitivities {ms('state_sensitivities')} "
                          f"({sh['state_sensitivities']:.0%}) + jvp columns ({sh['jvp_columns']:.0%}) + JᵀJ {ms('JtJ')} "
                          f"({sh['JtJ']:.0%}, {pr['jtj_gflop']:.2f} GFLOP at {pr['jtj_gflops_per_s']:.1f} GFLOP/s; J is "
                          f"{pr['jacobian_zero_fraction']:.0%} zeros); damped Z×Z solve in NumPy {ms('damped_solve_numpy')} vs "
                          f"{t['damped_solve_xla']['median_s'] * 1e3:.1f} ms in XLA; trial η {ms('value')}; whole iteration {ms('gn_iteration')}; "
                          f"η + gradient {ms('value_and_grad')}."]
        lines.append("")
    ro = runs.get("rollout", {}).get("result")
    if ro:
        try:
            best = max((e for e in ro["rollout"] if not e["with_log_density"]), key=lambda e: e["N"])
            lines += [f"**Rollout** (other benchmark): N = {best['N']}: {best['particle_steps_per_s']:.3g} particle-steps/s, "
                      f"{best['ratio_vs_python_loop']:.0f}× the Python loop ({ro['python_loop']['particle_steps_per_s']:.3g}/s).", ""]
        except (KeyError, ValueError, TypeError):
            pass
    lines += ["| benchmark | command | wall s | status |", "|---|---|---|---|"]
    for r in summary.get("benchmarks", []):
        status = r.get("error") or ("ok" + ("" if r.get("json") is None else (", JSON " + ("fresh" if r.get("json_fresh") else "STALE"))))
        lines.append(f"| {r['name']} | `{r['command']}` | {r['wall_s']:.0f} | {status} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="every benchmark in its quick form")
    parser.add_argument("--only", default=None, help="comma-separated benchmark names")
    parser.add_argument("--skip", default="", help="comma-separated benchmark names to leave out")
    parser.add_argument("--collect", action="store_true", help="run nothing; summarise the JSON files already there")
    parser.add_argument("--timeout", type=float, default=None, help="per benchmark (s); default 1800 quick, 14400 full")
    args = parser.parse_args()
    timeout = args.timeout or (1800.0 if args.quick else 14400.0)
    names = args.only.split(",") if args.only else discover()
    names = [n for n in names if n not in set(filter(None, args.skip.split(",")))]
    summary: dict = {"machine": machine_info(), "quick": args.quick, "benchmarks": []}
    print(f"# run_all: {summary['machine']['cpu_model']}, {summary['machine']['nproc']} CPUs, "
          f"jax {summary['machine']['jax']} ({summary['machine']['backend']}), load {summary['machine']['loadavg']}", flush=True)

    def run_all() -> None:
        for name in names:
            if args.collect:
                json_name = KNOWN.get(name, (f"{name}.json", []))[0]
                info = {"name": name, "command": "(collected)", "wall_s": 0.0}
                if json_name and (RESULTS / json_name).exists():
                    info["json"] = f"benchmarks/results/{json_name}"
                    info["json_fresh"] = True
                    info["result"] = json.loads((RESULTS / json_name).read_text())
                summary["benchmarks"].append(info)
                continue
            summary["benchmarks"].append(run_one(name, args.quick, timeout))

    _, summary["wall_s"], _ = timed_once(run_all)
    if args.collect:  # describe the machine the results were measured on, not the one collecting them
        for info in summary["benchmarks"]:
            mach = (info.get("result") or {}).get("machine")
            if isinstance(mach, dict) and mach.get("cpu_model"):
                summary["machine"] = dict(mach, loadavg=info["result"].get("loadavg_start", mach.get("loadavg")))
                summary["machine_from"] = info["name"]
                break
    extra = {}
    for path in sorted(RESULTS.glob("end_to_end_*.json")):  # further end_to_end runs (e.g. an A/B on an idle machine)
        try:
            extra[path.name] = json.loads(path.read_text())
        except ValueError:
            pass
    if extra and ("end_to_end" in names):
        summary["extra_end_to_end"] = extra
    summary["loadavg_end"] = loadavg()
    write_json(RESULTS / "summary.json", summary)
    md = summary_markdown(summary)
    (RESULTS / "summary.md").write_text(md)
    print(md)
    print(f"wrote {RESULTS / 'summary.json'} and {RESULTS / 'summary.md'} ({summary['wall_s']:.0f} s)")
    if any(r.get("error") for r in summary["benchmarks"]):
        sys.exit(1)


if __name__ == "__main__":
    main()
