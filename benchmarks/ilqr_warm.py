"""Warm ``ilqr`` and ``tvlqr`` on Experiment 1 from the minimum-jerk start: this checkout with
the remembered system validation against the same code re-validating on every call (the
behaviour before), alternating rounds in one process; and google/trajax's ``ilqr`` on the same
problem when it can be imported: put a google/trajax source checkout on ``PYTHONPATH`` (the
folder holding ``trajax/``, e.g. ``git clone https://github.com/google/trajax``); it is not on
PyPI under that name: PyPI's ``trajax`` is another project, an MPPI planner. Without it the
JSON says ``"trajax": {"available": false, ...}``.

The problem, Experiment 1 with :mod:`minattention.paper`'s constants: the paper's arm (g = 0),
its time grid (40 intervals of 12.5 ms), x0 = ``EXPERIMENT1_X_INIT`` (rest at q = 0), the hand
goal ``EXPERIMENT1_GOAL``; cost Σ Δt uᵀRu + (φ(x_T) − φ_f)ᵀ γ I (φ(x_T) − φ_f) with the paper's
R and γ = ``TERMINAL_WEIGHT``, one RK4 step per interval, start U0 = the inverse dynamics of the
minimum-jerk joint path to the goal (what ``initial_law`` starts from).

    PYTHONPATH=/path/to/trajax-src .venv/bin/python benchmarks/ilqr_warm.py [--rounds 15] [--quick] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

from _common import RESULTS, timed_call  # first: it turns minattention's persistent compilation cache off
import jax
import jax.numpy as jnp
import numpy as np
from jax.tree_util import Partial

import minattention as ma
from minattention import _ilqr, lqr, paper
from minattention.initialization import ilqr
from minattention.paper import hand_error_cost, inverse_dynamics_controls
from minattention.simulate import held_step
from minattention.systems import validate_system


def median_ms(fn, rounds):
    """Median and every one of ``rounds`` timed calls of ``fn`` (ms; all counted: no call apart)."""
    t = timed_call(lambda: jax.block_until_ready(jax.tree_util.tree_leaves(fn())), reps=rounds, warmup=False, samples=True)
    return 1e3 * t["median_s"], [round(1e3 * x, 3) for x in t["walls_s"]]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--out", default=str(RESULTS / "ilqr_warm.json"))
    ap.add_argument("--quick", action="store_true", help="6 rounds")
    args = ap.parse_args()
    if args.quick:
        args.rounds = 6

    arm = ma.TwoLinkArm()
    ts = paper.time_grid()
    x0, goal = np.asarray(paper.EXPERIMENT1_X_INIT), np.asarray(paper.EXPERIMENT1_GOAL)
    W = paper.TERMINAL_WEIGHT * np.eye(4)
    x_goal = np.asarray(arm.inverse_kinematics(goal, elbow="down"))
    U0 = inverse_dynamics_controls(arm, ts, x0, x_goal)
    term = Partial(hand_error_cost, arm, jnp.asarray(goal), jnp.asarray(W))
    run = lambda: ilqr(arm, ts, x0, terminal_cost=term, control_cost_weight=paper.R, controls_init=U0)
    ref = run()
    build = lambda: _ilqr._build_problem(arm, ts, x0, term, paper.R, None)
    lq = lambda: lqr.tvlqr(arm, ts, ref.states, ref.controls, P_f=paper.P_F_POSITION, R=paper.R)
    lq()

    cached = lambda fn: fn
    def uncached(fn):  # the behaviour before: validate_system on every call
        def call():
            saved = (_ilqr._validate, lqr._validate)
            _ilqr._validate = lqr._validate = validate_system
            try:
                return fn()
            finally:
                _ilqr._validate, lqr._validate = saved
        return call

    rows = {}
    for name, fn in (("ilqr", run), ("build_problem", build), ("tvlqr", lq)):
        for label, wrap in (("before_validate_every_call", uncached), ("after_cached_validation", cached)):
            rows.setdefault(name, {})[label] = []
    for _ in range(3):  # alternate: load on the shared machine hits both alike
        for name, fn in (("ilqr", run), ("build_problem", build), ("tvlqr", lq)):
            for label, wrap in (("before_validate_every_call", uncached), ("after_cached_validation", cached)):
                ms, _ = median_ms(wrap(fn), max(1, args.rounds // 3))
                rows[name][label].append(ms)
    summary = {name: {label: float(np.median(v)) for label, v in d.items()} for name, d in rows.items()}

    result = {
        "what": __doc__.splitlines()[0],
        "machine": {"nproc": os.cpu_count(), "platform": platform.platform(), "jax": jax.__version__,
                    "devices": [str(d) for d in jax.devices()], "loadavg": os.getloadavg(),
                    "time": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())},
        "minattention": {"iterations": int(ref.iterations), "cost": float(ref.cost), "status": ref.status,
                         "warm_ms": summary, "rounds_ms": rows},
    }
    try:
        from trajax import optimizers as tx
    except ImportError as exc:
        result["trajax"] = {"available": False,
                            "why": f"{exc}; put a google/trajax source checkout (the folder holding trajax/) on PYTHONPATH"}
    else:
        T = ts.shape[0] - 1
        dts = jnp.asarray(np.diff(ts))
        tsj, R = jnp.asarray(ts), jnp.asarray(paper.R)

        def cost(x, u, t):
            return jnp.where(t == T, term(x), dts[jnp.minimum(t, T - 1)] * (u @ R @ u))

        def dynamics(x, u, t):
            return held_step(arm, x, u, tsj[t], dts[t], 1)

        results = {}
        for label, opts in (("defaults", {}), ("tight", dict(grad_norm_threshold=1e-9, maxiter=100))):
            # trajax's ilqr closure-converts its functions on every call, so it is used (as in its own
            # benchmarks) inside jit: one compiled program for the whole solve
            solve = jax.jit(lambda x, U, opts=opts: tx.ilqr(cost, dynamics, x, U, **opts))
            call = lambda: solve(jnp.asarray(x0), jnp.asarray(U0))
            X, U, obj, grad, *_rest, it = call()
            ms, all_ms = median_ms(call, args.rounds)
            err = np.asarray(arm.end_effector(X[-1])) - goal
            results[label] = {"options": opts, "warm_ms": ms, "rounds_ms": all_ms, "iterations": int(it),
                              "cost": float(obj), "hand_error_mm": 1e3 * float(np.linalg.norm(err[:2]))}
        err = np.asarray(arm.end_effector(ref.states[-1])) - goal
        result["minattention"]["hand_error_mm"] = 1e3 * float(np.linalg.norm(err[:2]))
        source = str(Path(tx.__file__).resolve().parents[1])  # the checkout on PYTHONPATH
        result["trajax"] = {"available": True, "source": source, **results}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: v for k, v in result.items() if k != "machine"}, indent=1)[:3000])


if __name__ == "__main__":
    main()
