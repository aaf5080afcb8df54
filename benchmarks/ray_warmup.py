"""Per-worker warm-up on ``sweep --backend ray``: seconds of each case on each long-lived actor
(the first case of a worker pays import, tracing and compilation; later ones run warm), and the
same cases in this process (the sequential backend) for reference. A local Ray with ``--workers``
CPUs; a fresh persistent compilation cache unless ``--keep-cache``.

    python benchmarks/ray_warmup.py [--goals 6] [--workers 2] [--particles 64]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

RESULTS = Path(__file__).parent / "results"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--goals", type=int, default=6)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--particles", type=int, default=64)
    ap.add_argument("--keep-cache", action="store_true")
    ap.add_argument("--out", default=str(RESULTS / "ray_warmup.json"))
    ap.add_argument("--quick", action="store_true", help="4 goals, 16 particles, into ray_warmup_quick.json")
    args = ap.parse_args()
    if args.quick:
        args.goals, args.particles = 4, 16
        if args.out == str(RESULTS / "ray_warmup.json"):
            args.out = str(RESULTS / "ray_warmup_quick.json")
    tmp = tempfile.mkdtemp(prefix="ray-warmup-")
    if not args.keep_cache:
        os.environ["MINATTENTION_CACHE_DIR"] = str(Path(tmp) / "cache")  # inherited by the local Ray's workers
    try:
        import ray
    except ImportError:
        Path(args.out).write_text(json.dumps({"what": __doc__.splitlines()[0], "available": False,
                                              "why": 'Ray is not installed: pip install "minattention[ray]"'}) + "\n")
        print("Ray is not installed; nothing measured")
        return

    from minattention.app.studies.ray_backend import run_cases_ray
    from minattention.experiments import experiment_config
    from minattention.app.studies.goals import draw_cases, run_case

    cases = draw_cases(args.goals, 0)
    events = []
    # perf_counter, not _common (both timings below): they time Ray's own processes, and importing _common would turn off the cache --keep-cache keeps
    t0 = time.perf_counter()
    ray.init(num_cpus=args.workers, include_dashboard=False, log_to_driver=False)
    ray_start = time.perf_counter() - t0
    try:
        t1 = time.perf_counter()
        rows = run_cases_ray(cases, experiment_config(1), args.particles, 150, "gradient", lambda r: None,
                             run_case=run_case, workers=args.workers,
                             progress=lambda e: events.append({k: v for k, v in e.items() if k != "actor"}))
        ray_wall = time.perf_counter() - t1
    finally:
        ray.shutdown()
    per_worker: dict[int, list] = {}
    for e in events:
        if e["event"] == "done":
            per_worker.setdefault(e["pid"], []).append(round(e["seconds"], 2))
    firsts = [v[0] for v in per_worker.values()]
    laters = [x for v in per_worker.values() for x in v[1:]]
    result = {
        "what": __doc__.splitlines()[0], "goals": args.goals, "workers": args.workers, "particles": args.particles,
        "loadavg": os.getloadavg(), "ray_init_s": ray_start, "ray_sweep_wall_s": ray_wall,
        "case_seconds_per_worker": {str(k): v for k, v in per_worker.items()},
        "first_case_per_worker_s": firsts, "later_cases_mean_s": sum(laters) / max(len(laters), 1),
        "iterations": [r.get("iterations") for r in rows],
    }
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
