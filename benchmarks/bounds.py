"""Control bounds at 60 % of the unconstrained law's peak torque: penalty and saturated plant.

For Experiment 1 (and the pendulum swing-up of ``examples/systems/pendulum.toml``) this script

1. solves the unbounded problem (``run_experiment``, the baseline of the timing ratio);
2. takes the peak |u_i| of that converged law over its own cloud (256 particles, every applied
   grid time) and bounds each component at 60 % of it: |u_i| <= 0.6 peak_i;
3. solves the bounded problem with ``[limits] method = "penalty"`` (the default: a smooth
   penalty on the particles) and ``"saturation"`` (the plant applies sat(K x + v)) after each
   first stage, ``presolve = "penalty"`` (the default) and ``"unbounded"``, each through
   ``run_experiment`` from its own bounded initial law (box-constrained iLQR, then TV-LQR);
4. judges every law on 10 000 fresh particles (seed 12345): terminal errors and the bound
   violations of the applied controls;
5. draws u(t) of the three laws in one figure: nominal path and the cloud's range.

Timings are wall seconds of warm solves in one process (each configuration runs once untimed to
compile, then timed), so the ratio bounded / unbounded is meaningful; a saturated run's time
includes its unbounded first stage. Absolute numbers depend on the machine's load.

    .venv/bin/python benchmarks/bounds.py [--quick] [--out FILE] [--figures DIR]   # --quick: the arm only
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import _common  # noqa: F401  (before minattention: compilation cache off)
import jax
import jax.numpy as jnp
import numpy as np

import minattention as ma
from minattention.experiments import LimitsConfig, experiment_config, load_config
from minattention.app.run import run_experiment

FRACTION = 0.6
FRESH = 10_000
FRESH_SEED = 12345


def applied_controls(problem, law, x0s):
    """Applied controls [N, T, m] (saturated for a saturated plant) and states of ``x0s``."""
    res = ma.rollout(problem.system, law, x0s, substeps=problem.substeps, control_limits=problem.control_limits)
    return np.asarray(res.controls), np.asarray(res.states)


def judge(run, fresh):
    """Terminal errors of the nominal start and of the fresh cloud, bound violations on it."""
    problem, law = run.built.problem, run.solution.law
    controls, states = applied_controls(problem, law, fresh)
    goal = np.asarray(run.config.task.goal)
    e_cloud = np.asarray(jax.vmap(problem.output)(jnp.asarray(states[:, -1]))) - goal
    e_nom = np.asarray(problem.output(jnp.asarray(run.final.nominal_states[-1]))) - goal
    head = run.report.headline  # the arm's hand position (mm), else the whole output
    part, scale = slice(head.start, head.stop), run.report.error_scale
    cloud = scale * np.linalg.norm(e_cloud[:, part], axis=1)
    out = {
        "status": run.solution.result.name, "iterations": int(run.solution.iterations),
        "eta": float(run.solution.eta_history[-1]), "terms": {k: float(v) for k, v in run.solution.final_terms.items()},
        "nominal_error": float(scale * np.linalg.norm(e_nom[part])), "fresh_error_mean": float(cloud.mean()),
        "fresh_error_p95": float(np.percentile(cloud, 95)), "fresh_error_max": float(cloud.max()),
        "error_unit": f"{run.report.error_unit} ({head.name})" if head.stop is not None else run.report.error_unit,
        "solve_s": float(run.runtime_s["solve"] + run.runtime_s.get("presolve", 0.0)),
        "initial_law_s": float(run.runtime_s["initial_law"]),
        "initial_law_nominal_peak": np.abs(np.asarray(run.initial.controls)).max(axis=0).tolist(),
    }
    if problem.has_control_bounds:
        fresh_report = ma.bound_violations(problem, law, fresh)
        own = ma.bound_violations(problem, law)
        out.update({
            "fresh_violation_max": np.asarray(fresh_report["control_max"]).tolist(),
            "fresh_violation_fraction": fresh_report["control_fraction"],
            "fresh_saturated_fraction": fresh_report["saturated_fraction"],
            "own_violation_max": np.asarray(own["control_max"]).tolist(),
        })
        if run.presolve is not None:
            out["presolve_iterations"] = int(run.presolve.iterations)
    return out, controls


def study(cfg, name: str, figure_path, unit: str):
    density = run_experiment(cfg).built.density  # (compiles everything once: not timed below)
    fresh = jnp.asarray(density.sample(jax.random.PRNGKey(FRESH_SEED), FRESH), jnp.float64)
    free, free_wall, _ = _common.timed_once(lambda: run_experiment(cfg))
    u_free, _ = applied_controls(free.built.problem, free.solution.law, free.built.problem.particles)
    peak = np.abs(u_free).max(axis=(0, 1))
    bound = FRACTION * peak
    results = {"system": name, "peak": peak.tolist(), "bound": bound.tolist(), "fraction": FRACTION,
               "fresh_particles": FRESH, "fresh_seed": FRESH_SEED}
    row, controls = judge(free, fresh)
    row["wall_s"] = free_wall
    # how far the unbounded law would break the bounds (judged as a penalty problem with them)
    bounded_view = free.built.problem.replace(control_lower=-bound, control_upper=bound)
    row["fresh_violation_if_bounded"] = np.asarray(ma.bound_violations(bounded_view, free.solution.law, fresh)["control_max"]).tolist()
    results["unbounded"] = row
    curves = {"unbounded": (free, controls)}
    for method, presolve in (("penalty", "penalty"), ("saturation", "penalty"), ("saturation", "unbounded")):
        key = method if method == "penalty" else f"saturation_after_{presolve}"
        c = dataclasses.replace(cfg, limits=LimitsConfig(control_lower=tuple(-bound), control_upper=tuple(bound), method=method,
                                                         presolve=presolve))
        run_experiment(c)  # compiles the bounded programs (another static configuration): not timed
        run, wall, _ = _common.timed_once(lambda: run_experiment(c))
        row, controls = judge(run, fresh)
        row["wall_s"] = wall
        row["solve_ratio_to_unbounded"] = row["solve_s"] / results["unbounded"]["solve_s"]
        results[key] = row
        curves[key] = (run, controls)
        print(f"[{name}] {key}: {row['status']} {row['iterations']} it, eta {row['eta']:.5g}, nominal "
              f"{row['nominal_error']:.3g}, fresh mean {row['fresh_error_mean']:.3g} max {row['fresh_error_max']:.3g}, "
              f"violation {row['fresh_violation_max']}, solve {row['solve_s']:.1f} s "
              f"({row['solve_ratio_to_unbounded']:.2f}x)", flush=True)
    draw(curves, bound, name, figure_path, unit)
    return results


def draw(curves, bound, name, path, unit):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    any_run = curves["unbounded"][0]
    ts = np.asarray(any_run.solution.law.ts)[:-1]
    m = bound.shape[0]
    fig, axes = plt.subplots(1, m, figsize=(max(6.2 * m, 11.0), 5.0), squeeze=False)
    styles = {"unbounded": ("0.35", "unbounded (converged)"), "penalty": ("tab:blue", "|u| ≤ 60 % peak, penalty"),
              "saturation_after_penalty": ("tab:red", "|u| ≤ 60 % peak, saturated plant (after a penalty stage)")}
    for i, ax in enumerate(axes[0]):
        for key, (run, controls) in curves.items():
            if key not in styles:
                continue
            color, label = styles[key]
            lo, hi = controls[:, :, i].min(axis=0), controls[:, :, i].max(axis=0)
            ax.fill_between(ts, lo, hi, step="post", color=color, alpha=0.15, lw=0)
            ax.step(ts, run.final.nominal_controls[:, i], where="post", color=color, lw=1.8, label=label)
        for sign in (-1, 1):
            ax.axhline(sign * bound[i], color="k", ls="--", lw=1)
        ax.set_xlabel("t (s)")
        ax.set_ylabel(f"applied u{i + 1} ({unit})")
        ax.set_title(f"u{i + 1}: bound ±{bound[i]:.3g} {unit} (dashed)")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.suptitle(f"{name}: applied u(t) without and with the bounds |u_i| ≤ 0.6 max|u_i| of the unbounded law\n"
                 f"lines: the nominal path; bands: min–max over {FRESH} fresh particles", fontsize=10)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the arm only")
    ap.add_argument("--out", type=Path, default=_common.RESULTS / "bounds.json")
    ap.add_argument("--figures", type=Path, default=_common.ROOT / "docs" / "figures", help="folder of the figures")
    args = ap.parse_args()
    out = {"machine": _common.machine_info()}
    figures = args.figures
    figures.mkdir(parents=True, exist_ok=True)
    out["experiment1"] = study(experiment_config(1), "Experiment 1 (arm)", figures / "bounds_experiment1.png", "N·m")
    if not args.quick:
        cfg = load_config(_common.ROOT / "examples" / "systems" / "pendulum.toml")
        out["pendulum"] = study(cfg, "pendulum swing-up", figures / "bounds_pendulum.png", "N·m")
    _common.write_json(args.out, out)


if __name__ == "__main__":
    main()
