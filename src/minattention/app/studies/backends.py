"""How ``sweep`` runs its cases: ``auto`` (:func:`resolve_backend`), ``batch`` (one batched Gauss–Newton program for all cases,
:func:`~minattention.solve_batch`), ``sequential`` (one ``run_experiment`` after another, the
baseline) and ``ray`` (cases on long-lived Ray actors, :mod:`minattention.app.studies.ray_backend`).

Every backend receives what it runs from its caller (it imports no study): ``run_case(case,
base, particles, max_iterations, method) -> row`` (sequential, ray), or ``case_config`` (the
same arguments -> the case's configuration) and ``case_result(case, run, warnings) -> row``
(batch), e.g. :func:`minattention.app.studies.goals.run_case`. Every backend returns the same rows: a case's
iterations, status and law are those of its sequential solve (η to rounding), whichever
backend solved it. A case that raises is recorded with its error and the others go on.
"""

from __future__ import annotations

import time
import warnings
from typing import Any, Callable

import jax
import numpy as np

from ..._initial_law import initial_law
from ..._solve import GaussNewton, solve, solve_batch
from ...errors import InputValueError
from ...experiments import build_experiment
from ..run import RunResult, Trajectories

__all__ = ["BACKENDS", "resolve_backend", "run_cases_sequential", "run_cases_batch"]

BACKENDS = ("auto", "batch", "sequential", "ray")


def resolve_backend(backend: str) -> str:
    """``"auto"``: ``"batch"`` on an accelerator, ``"sequential"`` on a CPU. Measured on the
    2-core CPU (benchmarks/sweep_backends.py): a vmapped batch costs about as much CPU per
    problem-iteration as one problem alone (27 vs 31 ms at N = 64, B = 20), and in a batch
    the problems that converge early wait for the slowest, so the batch was slower there;
    on a GPU the stacked problems run in parallel."""
    if backend != "auto":
        return backend

    return "sequential" if jax.default_backend() == "cpu" else "batch"


def _error_row(case: dict, exc: BaseException) -> dict[str, Any]:
    return {**case, "error": f"{type(exc).__name__}: {exc}"}


def run_cases_sequential(cases: list[dict], base, particles: int, max_iterations: int, method: str,
                         report: Callable[[dict], None], *, run_case: Callable[..., dict]) -> list[dict]:
    """One case after another in this process (``run_case`` per case)."""
    rows = []
    for case in cases:
        try:
            row = run_case(case, base, particles, max_iterations, method)
        except KeyboardInterrupt:
            raise
        except Exception as exc:  # one failed case must not end the sweep: record it
            row = _error_row(case, exc)
        rows.append(row)
        report(row)
    return rows


def run_cases_batch(cases: list[dict], base, particles: int, max_iterations: int, method: str,
                    report: Callable[[dict], None], *, case_config: Callable[..., Any],
                    case_result: Callable[..., dict], batch_size: int | None = None) -> list[dict]:
    """Initial laws per case, then every Gauss–Newton solve in one :func:`solve_batch`; the
    other solvers (``--method paper``, L-BFGS, descent) run one after another."""


    rows: list[dict | None] = [None] * len(cases)
    ready = []  # (k, cfg, built, init, initial_law_s, warnings)
    for k, case in enumerate(cases):
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                cfg = case_config(case, base, particles, max_iterations, method)
                built = build_experiment(cfg)
                t0 = time.perf_counter()
                init = initial_law(**built.initial_law_kwargs)
                t_il = time.perf_counter() - t0
            ready.append((k, cfg, built, init, t_il, [str(w.message) for w in caught]))
        except KeyboardInterrupt:
            raise
        except Exception as exc:
            rows[k] = _error_row(case, exc)
            report(rows[k])

    def finish(item, sol, solve_s):
        k, cfg, built, init, t_il, caught = item
        if sol.result.name == "NONFINITE" and sol.iterations == 0 and sol.detail.startswith("the initial law"):
            return _error_row(cases[k], InputValueError(sol.detail))  # what the sequential solve raises
        t2 = time.perf_counter()
        x_init = np.asarray(cfg.task.x_init)
        final = Trajectories.of(built.problem, sol.law, x_init)
        start = Trajectories.of(built.problem, init.law, x_init)
        runtime = {"initial_law": t_il, "solve": solve_s, "rollouts": time.perf_counter() - t2}
        return case_result(cases[k], RunResult(cfg, built, init, sol, final, start, runtime), caught)

    batched = [it for it in ready if type(it[2].solve_kwargs["solver"]) is GaussNewton]
    others = [it for it in ready if type(it[2].solve_kwargs["solver"]) is not GaussNewton]
    groups: dict[tuple, list] = {}
    for it in batched:  # one batch per (tolerance, max_iterations, solver options, problem structure)
        kw = it[2].solve_kwargs
        # problems stack only with equal static parts (their system's parameters among them: a
        # parameter sweep's cases are batches of their own)
        structure = jax.tree_util.tree_structure(it[2].problem)
        groups.setdefault((kw["tolerance"], kw["max_iterations"], kw["solver"], structure), []).append(it)
    for (tol, max_it, solver, _), items in groups.items():
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                sols = solve_batch([it[2].problem for it in items], [it[3].law for it in items], solver,
                                   tolerance=tol, max_iterations=max_it, batch_size=batch_size)
        except KeyboardInterrupt:
            raise
        except Exception as exc:
            for it in items:
                rows[it[0]] = _error_row(cases[it[0]], exc)
                report(rows[it[0]])
            continue
        extra = [str(w.message) for w in caught]
        for it, sol in zip(items, sols):
            try:
                rows[it[0]] = finish((*it[:5], it[5] + extra), sol, sol.wall_time)
            except Exception as exc:
                rows[it[0]] = _error_row(cases[it[0]], exc)
            report(rows[it[0]])
    for it in others:
        try:
            t1 = time.perf_counter()
            sol = solve(it[2].problem, it[3].law, **it[2].solve_kwargs)
            rows[it[0]] = finish(it, sol, time.perf_counter() - t1)
        except KeyboardInterrupt:
            raise
        except Exception as exc:
            rows[it[0]] = _error_row(cases[it[0]], exc)
        report(rows[it[0]])
    return rows

