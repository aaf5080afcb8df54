"""Fresh-process ``reproduce --experiment 1`` with and without the persistent compilation cache.

Three processes in a row, each ``python -m minattention.app.cli reproduce --experiment 1 --out DIR``
in its own new folder: **first** with an empty cache folder (``MINATTENTION_CACHE_DIR`` set to a
new temporary folder: every program is compiled and stored), **second** with the same folder
(programs are loaded from it), and **off** with ``MINATTENTION_CACHE_DIR=off``. Reported: wall
and CPU time of each process (``resource.getrusage`` of the child), the run's own phase times
(``result.json`` → ``runtime_s``), the second/first ratio, and whether the three laws agree
(``law.npz``: K and v, largest absolute difference).

The cache folder also holds the program store (``programs/``: the solver's traced programs, so
the second process does not trace or lower them; ``minattention._program_store``). What neither
skips: tracing and lowering the programs that are not stored (the small eager ones), loading
the executables from disk, and the phases that do no compiling (the iterations themselves, the
figures), which are the same in both processes.

    .venv/bin/python benchmarks/cold_start.py [--sequences K] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from _common import RESULTS, loadavg, machine_info, timed_once


def run_once(out_dir: Path, cache: str) -> dict:
    env = dict(os.environ, MINATTENTION_CACHE_DIR=cache)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    load = loadavg()
    proc, wall, _ = timed_once(lambda: subprocess.run([sys.executable, "-m", "minattention.app.cli", "reproduce",
                                                       "--experiment", "1", "--out", str(out_dir)],
                                                      env=env, capture_output=True, text=True))
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"reproduce failed (rc {proc.returncode}): {proc.stderr[-2000:]}")
    result = json.loads((out_dir / "result.json").read_text())
    return {
        "wall_s": wall,
        "cpu_s": (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime),
        "runtime_s": result["runtime_s"],
        "iterations": result["iterations"],
        "eta_final": result["cost_history"][-1],
        "loadavg_start": load,
    }


def sequence(tmp: Path) -> dict:
    """first (empty cache), second (the same cache), off: the three processes of one sequence."""
    cache = tmp / "cache"
    runs = {}
    for name, folder in (("first", str(cache)), ("second", str(cache)), ("off", "off")):
        runs[name] = run_once(tmp / name, folder)
        r = runs[name]
        print(f"{name:>6}: wall {r['wall_s']:.1f} s, cpu {r['cpu_s']:.1f} s, phases "
              + ", ".join(f"{k} {v:.1f} s" for k, v in r["runtime_s"].items())
              + f"; {r['iterations']} iterations, eta {r['eta_final']:.6g}", flush=True)
    laws = {name: np.load(tmp / name / "law.npz") for name in runs}
    agree = {name: max(float(np.max(np.abs(laws[name][key] - laws["first"][key]))) for key in ("K", "v"))
             for name in ("second", "off")}
    entries = sum(1 for p in cache.rglob("*") if p.is_file())
    programs = sum(1 for p in cache.rglob("programs/*.program"))
    ratio = runs["second"]["wall_s"] / runs["first"]["wall_s"]
    print(f"second / first wall time: {ratio:.2f} (goal 0.35); law difference vs first {agree}; {entries} cache files "
          f"({programs} stored programs)", flush=True)
    return {"runs": runs, "second_over_first_wall": ratio, "cache_files": entries, "stored_programs": programs,
            "max_abs_law_difference_vs_first": agree}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=RESULTS / "cold_start.json")
    ap.add_argument("--sequences", type=int, default=1,
                    help="repeat the first/second/off sequence (each with a new empty cache); the "
                         "host's speed drifts between runs, so the median ratio is reported")
    args = ap.parse_args()
    sequences = []
    for k in range(args.sequences):
        with tempfile.TemporaryDirectory(prefix="ma-cold-") as tmp:
            sequences.append(sequence(Path(tmp)))
    ratios = [s["second_over_first_wall"] for s in sequences]
    median = sorted(sequences, key=lambda s: s["second_over_first_wall"])[len(sequences) // 2]
    record = {
        "what": __doc__.splitlines()[0],
        "machine": machine_info(),
        **median,  # the sequence with the median ratio (runs, ratio, cache files, law agreement)
        "ratios": ratios,
        "sequences": sequences,
        "loadavg_end": loadavg(),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=2) + "\n")
    print(f"second / first: {', '.join(f'{r:.2f}' for r in ratios)}; median {median['second_over_first_wall']:.2f}; "
          f"wrote {args.out}")


if __name__ == "__main__":
    main()
