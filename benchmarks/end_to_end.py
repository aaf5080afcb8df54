"""Experiment 1 end to end: initial law (iLQR + TV-LQR) and ``solve`` to the paper's ε_tol.

For each configuration (optimizer, number of particles N, optionally a spline basis) a fresh
subprocess runs, in order:

1. **cold**: ``import minattention`` and one ``minattention.app.run.run_experiment`` of Experiment 1
   (the shipped ``experiment1.toml`` with the configuration's optimizer, N and
   parametrisation): the problem (particle draw), ``initial_law``, ``solve`` and the rollouts
   of both laws — everything compiles in this first call. ``total_s`` = initial law + problem
   + solve (the rollouts are reported apart as ``rollouts_s``; ``problem_s`` is the rest of
   the run's wall time: building the problem and drawing its particles);
2. **warm**: the same again in the same process (new objects, same shapes: no compilation);
3. **re-solve**: the goal moved by 1 cm (X += 0.01 m), a new problem, ``solve`` started from the
   previous solution's law, twice each, alternating: ``ma.solve(new_problem, sol.law)`` (cold
   start, the baseline) and, for Gauss–Newton, ``ma.solve(new_problem, sol.law, warm_start=sol)``
   (the previous solve's Gauss–Newton model, prepared before the goal moves and timed apart as
   ``model_prepare_s``). The goal figure is the last warm-start run.

Compile time ≈ cold − warm (per stage). Reported per run: wall and CPU time (all threads), the
solver's iterations and evaluations, η initial/final and its terms, converged flag and status,
and the terminal hand error of the nominal path (the centre of ρ0 rolled out under the law) in
mm. Only runs that converged count for the convergence timings (``counts`` flags).

Goals of issue 7 (reported as achieved vs goal, not asserted): Experiment 1 ≤ 10 s warm and
≤ 30 s cold (initial law + solve), warm re-solve ≤ 100 ms.

Run: ``.venv/bin/python benchmarks/end_to_end.py [--quick] [--particles 64,256,1024]
[--configs gauss_newton,lbfgs,gauss_newton+grid,lbfgs+grid,gauss_newton+spline12]``
(no suffix: the library's default parametrisation of K, v; ``+grid``: every grid value).
Writes ``benchmarks/results/end_to_end.json``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import subprocess
import sys
from pathlib import Path

import _common
from _common import RESULTS, describe_solution, loadavg, machine_info, timed_once, write_json

SHIFT = [0.01, 0.0, 0.0, 0.0]  # the re-solve's goal: 1 cm along X
GOALS = {"experiment1_warm_s": 10.0, "experiment1_cold_s": 30.0, "resolve_warm_s": 0.1}
CONVERGED_KEY = {"experiment1_warm_s": "experiment1_warm_converged", "experiment1_cold_s": "experiment1_cold_converged",
                 "resolve_warm_s": "resolve_converged"}
MARKER = "RESULT-JSON "


def experiment1_start_and_goal() -> tuple[list, list]:
    """Experiment 1's x_init and goal (``_common.X_INIT``, ``_common.GOAL``: minattention.paper's) as
    lists. Reading them imports minattention: the worker does so only after timing its imports."""
    return _common.X_INIT.tolist(), _common.GOAL.tolist()


def parse_config(text: str) -> dict:
    """``gauss_newton``, ``lbfgs`` or ``descent`` with the library's default parametrisation, or
    with a suffix: ``+grid`` (every grid value of K and v, ``spline_basis=None``) or ``+splineB``
    (B cubic B-spline coefficients per entry, ``spline_basis=B``); and optionally ``@blas1``: the
    worker runs with OPENBLAS_NUM_THREADS=1 (NumPy's LAPACK single-threaded; the solver's damped
    Z×Z solve runs in NumPy)."""
    text_cfg, _, env = text.partition("@")
    name, _, extra = text_cfg.partition("+")
    cfg = {"name": text, "optimizer": name, "spline_basis": "default", "env": {}}
    if env == "blas1":
        cfg["env"] = {"OPENBLAS_NUM_THREADS": "1"}
    elif env:
        raise SystemExit(f"unknown configuration environment {env!r} (use @blas1)")
    if extra == "grid":
        cfg["spline_basis"] = None
    elif extra.startswith("spline"):
        cfg["spline_basis"] = int(extra[len("spline"):])
    elif extra:
        raise SystemExit(f"unknown configuration suffix {extra!r} (use +grid or +spline12)")
    return cfg


# ---------------------------------------------------------------------------------------------
# worker (one fresh process per configuration)


def experiment_config(cfg: dict):
    """Experiment 1 (the shipped ``experiment1.toml``) with this configuration's optimizer,
    number of particles and parametrisation."""
    from minattention.experiments import config_from_dict, config_to_dict, experiment_config, with_overrides

    x_init, goal = experiment1_start_and_goal()
    config = with_overrides(experiment_config(1), source="end_to_end", optimizer=cfg["optimizer"],
                            particles=cfg["particles"], x_init=x_init, goal=goal)
    if cfg["spline_basis"] != "default":
        data = config_to_dict(config)
        data["solver"]["spline_basis"] = "none" if cfg["spline_basis"] is None else cfg["spline_basis"]
        config = config_from_dict(data, config.source)
    return config


def _imports() -> None:
    """What a fresh process imports before its first run (timed by the worker)."""
    for name in ("jax", "jax.numpy", "numpy", "minattention", "minattention.app.run"):
        importlib.import_module(name)


def worker(cfg: dict) -> dict:
    out: dict = {"config": cfg, "loadavg_start": loadavg()}
    _, out["import_s"], out["import_cpu_s"] = timed_once(_imports)
    import jax.numpy as jnp  # imported above: binding the names costs nothing
    import numpy as np

    import minattention as ma
    from minattention.app.run import run_experiment

    arm = ma.TwoLinkArm()
    x_init, goal = (np.array(a) for a in experiment1_start_and_goal())
    N = cfg["particles"]
    config = experiment_config(cfg)

    def nominal_error_mm(law, goal_):
        end = ma.rollout(arm, law, jnp.asarray(x_init)).states[0, -1]
        err = np.asarray(arm.end_effector(end)) - goal_
        return 1e3 * float(np.linalg.norm(err[:2])), 1e3 * float(np.linalg.norm(err[2:]))

    def describe(sol, goal_):
        pos, vel = nominal_error_mm(sol.law, goal_)
        pos0, _ = nominal_error_mm(sol.initial_law, goal_)
        basis = sol.spline_basis  # the size the solve used ("auto" resolved)
        return {
            **describe_solution(sol),
            "spline_basis": basis,
            "variables": int((basis or sol.law.ts.shape[0]) * (sol.law.K[0].size + sol.law.v[0].size)),
            "eta_initial": float(sol.eta_history[0]),
            "eta_final": float(sol.eta), "initial_terms": sol.initial_terms, "final_terms": sol.final_terms,
            "solver_wall_s": float(sol.wall_time), "nonfinite_trials": int(sol.nonfinite_trials),
            "nominal_hand_error_mm": pos, "nominal_hand_velocity_error_mmps": vel,
            "initial_nominal_hand_error_mm": pos0,
        }

    def experiment1():
        """One whole run of Experiment 1 (``run_experiment``: problem, initial law, solve, the
        rollouts of both laws); ``problem_s`` is what is left of its wall time once the initial
        law, the solve and the rollouts are taken out (building the problem and its particles)."""
        run, wall, cpu = timed_once(lambda: run_experiment(config, figures=False, gif=False))
        rt = run.runtime_s
        rec = {"initial_law_s": rt["initial_law"], "solve_s": rt["solve"], "rollouts_s": rt["rollouts"],
               "run_experiment_s": wall, "run_experiment_cpu_s": cpu}
        rec["problem_s"] = max(wall - rt["initial_law"] - rt["solve"] - rt["rollouts"], 0.0)
        rec["initial_law_hand_error_mm"] = 1e3 * float(run.initial.position_error)
        rec["total_s"] = rec["initial_law_s"] + rec["problem_s"] + rec["solve_s"]
        rec["total_cpu_s"] = cpu
        sol = run.solution
        rec.update(describe(sol, goal))
        rec["nominal_hand_error_mm_run"] = 1e3 * run.terminal_errors("final")["position"]
        rec["per_iteration_s"] = rec["solve_s"] / max(sol.iterations, 1)
        return rec, run

    cold, _ = experiment1()
    cold["total_with_import_s"] = cold["total_s"] + out["import_s"]
    out["cold"] = cold
    print(f"[{cfg['name']} N={N}] cold: {cold['total_with_import_s']:.1f} s "
          f"(import {out['import_s']:.1f}, init {cold['initial_law_s']:.1f}, solve {cold['solve_s']:.1f}), "
          f"{cold['iterations']} it, converged {cold['converged']}", file=sys.stderr, flush=True)
    warm, run = experiment1()
    out["warm"] = warm
    print(f"[{cfg['name']} N={N}] warm: {warm['total_s']:.1f} s (init {warm['initial_law_s']:.2f}, "
          f"solve {warm['solve_s']:.1f}), eta {warm['eta_final']:.6g}", file=sys.stderr, flush=True)
    out["compile_estimate_s"] = {
        "initial_law": cold["initial_law_s"] - warm["initial_law_s"],
        "problem": cold["problem_s"] - warm["problem_s"],
        "solve": cold["solve_s"] - warm["solve_s"],
    }

    # re-solve: goal moved by 1 cm, start from the solution's law; the cold-start re-solve
    # (baseline) and the warm-start one (the previous solve's Gauss–Newton model), alternated
    goal2 = goal + np.array(SHIFT)
    problem, sol = run.built.problem, run.solution
    solve_kwargs = run.built.solve_kwargs  # solver, tolerance, max_iterations of the config
    warm_kw = {}
    if isinstance(sol.solver, ma.GaussNewton) and sol.model is not None:
        _, out["model_prepare_s"], _ = timed_once(sol.model.prepare)  # before the goal moves
        warm_kw = {"warm_start": sol}
    resolves = []
    for _ in range(2):
        for kind, extra in (("cold_start", {}), ("warm_start", warm_kw)):
            if kind == "warm_start" and not warm_kw:
                continue

            p2, t_p, c_p = timed_once(lambda: problem.replace(goal=goal2))  # same particles (drawn once)
            sol2, t_s, c_s = timed_once(lambda: ma.solve(p2, sol.law, **solve_kwargs, **extra))
            rec = {"kind": kind, "problem_s": t_p, "problem_cpu_s": c_p, "solve_s": t_s, "solve_cpu_s": c_s,
                   "total_s": t_p + t_s}
            rec.update(describe(sol2, goal2))
            resolves.append(rec)
    out["resolve"] = {"goal": goal2.tolist(), "shift_m": SHIFT, "runs": resolves}
    last = resolves[-1]
    print(f"[{cfg['name']} N={N}] re-solve ({last['kind']}): {last['solve_s'] * 1e3:.0f} ms, "
          f"{last['iterations']} it, converged {last['converged']}", file=sys.stderr, flush=True)
    out["loadavg_end"] = loadavg()
    try:
        hwm = next(l for l in Path("/proc/self/status").read_text().splitlines() if l.startswith("VmHWM:"))
        out["peak_rss_mb"] = int(hwm.split()[1]) / 1024
    except (OSError, StopIteration):
        pass
    return out


# ---------------------------------------------------------------------------------------------
# driver


def run_config(cfg: dict, timeout: float) -> dict:
    env = dict(os.environ)
    env.setdefault("PYTHONUNBUFFERED", "1")
    env.update(cfg.get("env", {}))
    try:
        proc, wall, _ = timed_once(lambda: subprocess.run(
            [sys.executable, str(Path(__file__).resolve()), "--worker", json.dumps(cfg)],
            capture_output=True, text=True, timeout=timeout, env=env,
        ))
    except subprocess.TimeoutExpired as exc:
        return {"config": cfg, "error": f"timed out after {timeout:.0f} s", "stderr_tail": (exc.stderr or "")[-2000:] if isinstance(exc.stderr, str) else ""}
    sys.stderr.write(proc.stderr[-4000:])
    for line in reversed(proc.stdout.splitlines()):
        if line.startswith(MARKER):
            res = json.loads(line[len(MARKER):])
            res["process_wall_s"] = wall
            return res
    return {"config": cfg, "error": f"worker exited {proc.returncode} without a result", "stderr_tail": proc.stderr[-2000:]}


def goals_report(results: list[dict]) -> dict:
    """Achieved vs goal for the default configuration (gauss_newton, N = 256) and the best run."""
    rows = {}
    for res in results:
        if "error" in res:
            continue
        cfg = res["config"]
        key = f"{cfg['name']}/N={cfg['particles']}"
        cold, warm, rs = res["cold"], res["warm"], res["resolve"]["runs"][-1]
        rows[key] = {
            "experiment1_cold_s": cold["total_with_import_s"], "experiment1_cold_converged": cold["converged"],
            "experiment1_warm_s": warm["total_s"], "experiment1_warm_converged": warm["converged"],
            "resolve_warm_s": rs["solve_s"], "resolve_converged": rs["converged"], "resolve_kind": rs.get("kind"),
            "resolve_cold_start_s": [r for r in res["resolve"]["runs"] if r.get("kind", "cold_start") == "cold_start"][-1]["solve_s"],
        }
        for g, limit in GOALS.items():
            conv = rows[key][CONVERGED_KEY[g]]
            rows[key][g[:-2] + "_met"] = bool(conv and rows[key][g] <= limit)
    return {"limits_s": GOALS, "by_config": rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="N = 256 only")
    parser.add_argument("--particles", default=None, help="comma-separated N (default 256 quick, 64,256,1024 full)")
    parser.add_argument("--configs", default=None,
                        help="comma-separated: gauss_newton, lbfgs, descent, each optionally +grid or +splineB "
                             "and @blas1 (default gauss_newton,lbfgs; full mode adds gauss_newton@blas1, "
                             "gauss_newton+grid, gauss_newton+grid@blas1, lbfgs+grid)")
    parser.add_argument("--skip-large-grid", action="store_true", default=None,
                        help="no +grid configuration above N = 256 (default unless --particles is given: they take many minutes)")
    parser.add_argument("--timeout", type=float, default=3600.0, help="per configuration (s)")
    parser.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, default=RESULTS / "end_to_end.json")
    args = parser.parse_args()

    if args.worker is not None:
        res = worker(json.loads(args.worker))
        print(MARKER + json.dumps(res, default=float), flush=True)
        return

    from minattention import paper

    x_init, goal = experiment1_start_and_goal()
    record: dict = {"machine": machine_info(), "loadavg_start": loadavg(), "quick": args.quick,
                    "experiment": {"x_init": x_init, "goal": goal, "tolerance": paper.EPSILON_TOL, "seed": 0}}
    m = record["machine"]
    print(f"# end_to_end: {m['cpu_model']}, {m['nproc']} CPUs, jax {m['jax']} ({m['backend']}), "
          f"load {record['loadavg_start']}", file=sys.stderr, flush=True)
    if args.configs:
        names = args.configs.split(",")
    elif args.quick:
        names = ["gauss_newton", "lbfgs"]
    else:
        names = ["gauss_newton", "lbfgs", "gauss_newton@blas1", "gauss_newton+grid", "gauss_newton+grid@blas1", "lbfgs+grid"]
    sizes = [int(s) for s in args.particles.split(",")] if args.particles else ([256] if args.quick else [64, 256, 1024])
    skip_large = (not args.quick) if args.skip_large_grid is None else args.skip_large_grid
    results = []
    for N in sizes:
        for name in names:
            cfg = parse_config(name)
            if skip_large and N > 256 and cfg["spline_basis"] is None and not args.particles:
                continue
            cfg["particles"] = N
            res = run_config(cfg, args.timeout)
            results.append(res)
            if "error" in res:
                print(f"{name} N={N}: {res['error']}", flush=True)
    record["runs"] = results
    record["goals"] = goals_report(results)
    record["loadavg_end"] = loadavg()
    write_json(args.out, record)

    head = (f"{'config':24s} {'N':>5s} {'cold s':>8s} {'(comp)':>7s} {'warm s':>8s} {'init s':>7s} {'it':>4s} "
            f"{'evals':>5s} {'s/it':>6s} {'eta0':>10s} {'eta':>10s} {'err mm':>7s} {'conv':>5s} {'resolve ms':>10s} {'it':>3s}")
    print(head)
    for res in results:
        if "error" in res:
            continue
        c, w, rs = res["cold"], res["warm"], res["resolve"]["runs"][-1]
        print(f"{res['config']['name']:24s} {res['config']['particles']:5d} {c['total_with_import_s']:8.1f} "
              f"{res['compile_estimate_s']['solve'] + res['compile_estimate_s']['initial_law']:7.1f} {w['total_s']:8.2f} "
              f"{w['initial_law_s']:7.2f} {w['iterations']:4d} {w['evaluations']:5d} {w['per_iteration_s']:6.3f} "
              f"{w['eta_initial']:10.4g} {w['eta_final']:10.4g} {w['nominal_hand_error_mm']:7.2f} {str(w['converged']):>5s} "
              f"{rs['solve_s'] * 1e3:10.0f} {rs['iterations']:3d}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
