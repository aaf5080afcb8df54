"""``sweep --backend ray`` on a local 2-worker Ray: rows equal the in-process backend's, and a
worker killed after it reported a case loses only the case it was given next, which is retried
on a fresh worker. Synchronised through the backend's progress events (no sleeps)."""

from __future__ import annotations

import pytest

ray = pytest.importorskip("ray")

from minattention.experiments import experiment_config, goal_cases  # noqa: E402
from minattention.app.studies.goals import run_case  # noqa: E402
from minattention.app.studies.ray_backend import run_cases_ray  # noqa: E402

SETTINGS = dict(particles=8, max_iterations=3, method="gradient")
KEYS = ("case", "iterations", "result", "converged", "eta_initial", "eta_final", "position_error_mm")


@pytest.fixture
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield
    finally:
        ray.shutdown()


@pytest.mark.slow
def test_ray_rows_equal_in_process_and_a_dead_worker_loses_only_its_case(local_ray):
    base = experiment_config(1)
    cases = goal_cases(base, 3, 5)  # the arm's annulus pairs
    events, reported, killed = [], [], []

    def progress(event):
        events.append({k: v for k, v in event.items() if k != "actor"})
        if event["event"] == "done" and not killed:
            killed.append(event["worker"])
            ray.kill(event["actor"], no_restart=True)  # dies before it gets its next case

    rows = run_cases_ray(cases, base, SETTINGS["particles"], SETTINGS["max_iterations"], SETTINGS["method"],
                         reported.append, run_case=run_case, workers=2, progress=progress)
    assert ray.is_initialized()  # the test's Ray: left running for the fixture to shut down
    kinds = [e["event"] for e in events]
    assert kinds.count("done") == 3 and "worker_died" in kinds and "retry" in kinds and "gave_up" not in kinds
    died = next(e for e in events if e["event"] == "worker_died")
    assert died["worker"] == killed[0]
    retried = next(e for e in events if e["event"] == "retry")
    assert retried["case"] == died["case"] and retried["attempt"] == 2
    assert sorted(r["case"] for r in reported) == [0, 1, 2]
    for case, row in zip(cases, rows):
        assert "error" not in row, row.get("error")
        local = run_case(case, base, **SETTINGS)
        assert {k: row[k] for k in KEYS[:4]} == {k: local[k] for k in KEYS[:4]}
        for k in KEYS[4:]:
            assert row[k] == pytest.approx(local[k], rel=1e-9)
