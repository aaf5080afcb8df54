"""``sweep --backend ray``: the cases on long-lived Ray actors (``pip install "minattention[ray]"``).

Each actor is one process that imports the library once and solves case after case with the
case function it was given (``run_case``, a top-level function Ray pickles by reference, e.g.
:func:`minattention.app.studies.goals.run_case`: the sequential path), so its compiled programs stay warm: only its first
case pays for tracing and compilation (the persistent compilation cache, when the node has
one, shortens even that). Without an ``address`` a local Ray is started here (and shut down
at the end); with one (``HOST:PORT`` of a running cluster's head, or ``"auto"``) the actors run
on that cluster, whose nodes must have this library installed (docs/ray.md).

A case that raises is recorded as an error row, like the other backends. A worker that dies
(node lost, out of memory, killed) loses only the case it held: a fresh actor takes its place
and the case is run again, up to ``max_attempts`` times. Events go to ``progress`` (a callable
receiving dicts) and one line each to stderr.
"""

from __future__ import annotations

import os
import sys
import time
from typing import Any, Callable

from ...errors import InputValueError
from .backends import _error_row

__all__ = ["run_cases_ray"]


def _ray():
    try:
        import ray  # here: ray is optional (the ray extra) and slow to import
    except ImportError as exc:
        raise InputValueError('--backend ray needs Ray, which is not installed: pip install "minattention[ray]"') from exc
    return ray


class _Worker:
    """One long-lived sweep worker (wrapped by ``ray.remote`` in :func:`run_cases_ray`)."""

    def __init__(self, run_case: Callable[..., dict], base, particles: int, max_iterations: int, method: str) -> None:
        self.run_case = run_case
        self.base = base
        self.args = (particles, max_iterations, method)
        self.done = 0

    def run(self, case: dict) -> tuple[dict, dict]:

        t0 = time.perf_counter()
        try:
            row = self.run_case(case, self.base, *self.args)
        except Exception as exc:  # recorded like the other backends; the worker lives on
            row = _error_row(case, exc)
        self.done += 1
        return row, {"pid": os.getpid(), "seconds": time.perf_counter() - t0, "worker_cases": self.done}


def run_cases_ray(cases: list[dict], base, particles: int, max_iterations: int, method: str,
                  report: Callable[[dict], None], *, run_case: Callable[..., dict], address: str | None = None,
                  workers: int | None = None,
                  progress: Callable[[dict], None] | None = None, max_attempts: int = 3) -> list[dict]:
    """Run ``cases`` on Ray actors; rows in the order of ``cases`` (module docstring).

    ``run_case(case, base, particles, max_iterations, method) -> row`` runs one case on a
    worker (picklable: a top-level function); ``base`` (the configuration) is shipped to each
    worker once, in its constructor; events to
    ``progress``: ``{"event": "done" | "worker_died" | "retry" | "gave_up", "case", "worker",
    "actor", "attempt", ...}`` (``actor`` is the Ray actor handle).
    """
    ray = _ray()
    started_here = False
    if not ray.is_initialized():
        if address is None:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
        started_here = True
    Remote = ray.remote(num_cpus=1, max_restarts=0)(_Worker)

    def say(event: dict) -> None:
        if progress is not None:
            progress(event)
        if event["event"] != "done":
            print(f"ray: case {event['case']}: {event['event'].replace('_', ' ')} (worker {event['worker']}, "
                  f"attempt {event['attempt']}){' ' + event['error'] if 'error' in event else ''}",
                  file=sys.stderr, flush=True)

    actors: dict[int, Any] = {}
    try:
        base_ref = ray.put(base)  # one copy in the object store for every (restarted) worker
        cpus = int(ray.cluster_resources().get("CPU", 1))
        n = max(1, min(workers or cpus, len(cases)))
        actors = {w: Remote.remote(run_case, base_ref, particles, max_iterations, method) for w in range(n)}
        pending = list(range(len(cases)))[::-1]
        attempts = [0] * len(cases)
        rows: list[dict | None] = [None] * len(cases)
        running: dict[Any, tuple[int, int]] = {}

        def submit(w: int) -> None:
            if pending:
                k = pending.pop()
                attempts[k] += 1
                running[actors[w].run.remote(cases[k])] = (w, k)

        for w in actors:
            submit(w)
        while running:
            (ref,), _ = ray.wait(list(running), num_returns=1)
            w, k = running.pop(ref)
            try:
                row, info = ray.get(ref)
            except ray.exceptions.RayActorError as exc:
                say({"event": "worker_died", "case": k, "worker": w, "actor": actors[w], "attempt": attempts[k],
                     "error": type(exc).__name__})
                actors[w] = Remote.remote(run_case, base_ref, particles, max_iterations, method)  # a fresh worker takes its place
                if attempts[k] < max_attempts:
                    pending.append(k)
                    say({"event": "retry", "case": k, "worker": w, "actor": actors[w], "attempt": attempts[k] + 1})
                else:
                    rows[k] = {**cases[k], "error": f"worker died {attempts[k]} times running this case"}
                    say({"event": "gave_up", "case": k, "worker": w, "actor": actors[w], "attempt": attempts[k]})
                    report(rows[k])
                submit(w)
                continue
            rows[k] = row
            report(row)
            say({"event": "done", "case": k, "worker": w, "actor": actors[w], "attempt": attempts[k], **info})
            submit(w)
        return rows
    finally:
        for actor in actors.values():
            try:
                ray.kill(actor)
            except Exception:
                pass
        if started_here:
            ray.shutdown()
