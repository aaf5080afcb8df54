"""The ``minattention`` command line.

::

    minattention reproduce --experiment {1,2,all} --out DIR [run options]
    minattention solve CONFIG.toml --out DIR [run options]
    minattention plot DIR
    minattention sweep [CONFIG.toml] --goals N --out DIR [--seed S] [--particles N] [--max-iterations M]
                       [--backend auto|batch|sequential|ray] [--address HOST:PORT] [--workers W]
    minattention sweep [CONFIG.toml] --param NAME=LO:HI:N --out DIR [the --goals options but --seed]
    minattention sweep CONFIG.toml --attention-weights LO:HI:COUNT --out DIR [--particles N]
                       [--max-iterations M] [--method gradient|paper] [--warm-start law|model|none]
    minattention config --template [--experiment N | --system NAME|FILE.py:CLASS|MODULE:CLASS]
    minattention evaluate DIR [--particles N] [--seed S] [--param NAME=SCALE ...] [--torque-noise STD]
                          [--initial-spread SCALE] [--out DIR] [--no-figure]

Run options: ``--method gradient|paper``, ``--optimizer gauss_newton|lbfgs|descent``,
``--particles N``, ``--seed S``, ``--max-iterations M``, ``--tolerance EPS``,
``--checkpoint-every K`` (0 turns checkpointing off; default 10), ``--resume``, ``--overwrite``,
``--no-figures``, ``--no-gif``, ``--quiet``, ``--debug``.

Progress goes to stderr: a line per phase (initial law with its iLQR iterations, solve), one
line per solver iteration, and the figures as a bar on a terminal (plain lines in a log).

Output folders (:mod:`minattention.app.files`): a folder holding a previous run is refused
unless ``--resume`` or ``--overwrite`` (which removes every file of the old run first); a run
holds ``DIR/.minattention.lock`` while it writes; every option is checked, and the run's memory
estimated (:mod:`minattention._resources`), before anything is created.

A run writes into DIR: ``config.json`` (the resolved configuration), ``checkpoint.npz`` (while
solving), ``law.npz``, ``result.json``, the figures ``fig1``–``fig3`` and
``fig5_feedforward_feedback`` as PNG and PDF (Experiment 2: the paper's ``fig4`` in place of
``fig1``), and ``arm.gif`` (see :mod:`minattention.app.metrics`
and :mod:`minattention.app.figures.plots`). ``reproduce --experiment all`` uses DIR/experiment1 and
DIR/experiment2. ``sweep --goals`` writes ``sweep.json``, ``sweep.md`` and ``sweep.png``/``.pdf``;
``sweep CONFIG --attention-weights`` writes ``attention_sweep.json``, ``.csv``, ``.md``,
``attention_sweep_laws.npz`` and ``attention_sweep.png``/``.pdf`` (:mod:`minattention.app.studies.goals`).

Exit status: 0 success; 1 the solve did not converge (or failed; a sweep: any of its solves, named
in one line after every file is written); 2 bad input (configuration, option, output folder,
missing checkpoint, an initial law that blows up: such a run removes what it created in DIR, so
the same command can be rerun without ``--overwrite``); 130/143 interrupted by SIGINT/SIGTERM
(the checkpoint is written first; continue with ``--resume``). Errors are one line on stderr;
``--debug`` adds the traceback.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
import tempfile
import time
import traceback
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from .. import _signals
from .._checks import check_seed
from .._progress import Reporter
from .._resources import check_run_memory
from .._solve import GaussNewton, StartRecord
from .._solve._checkpoint import read_checkpoint
from ..errors import ConfigError, InputValueError, MinAttentionError, ShapeError, SolveError
from ..experiments import build_solver, experiment_config, load_config, parameter_cases, with_overrides
from ..experiments._reference import template_for
from .files import (CONFIG_FILE, FolderError, FolderLock, LOCK_FILE, SWEEP_MARKERS, check_out_argument,
                    claim_folder)
from .metrics import CHECKPOINT_FILE, LAW_FILE, RESULT_FILE, format_claims

__all__ = ["main", "build_parser", "UsageError", "RunFailed"]

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


class UsageError(Exception):
    """Bad input that is not a configuration error (output folder, missing checkpoint, ...)."""


class RunFailed(Exception):
    """A run finished but did not converge (exit status 1)."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``prog: error: message``), exit status 2."""

    def error(self, message: str):  # noqa: D401
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


# ------------------------------------------------------------------------------------- parser
def _add_run_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created if missing)")
    p.add_argument("--method", choices=("gradient", "paper"), default=None,
                   help="'gradient': minimise eta on its exact gradient with --optimizer; 'paper': the "
                        "paper's Algorithm 1 (default: the configuration's, 'gradient')")
    p.add_argument("--optimizer", choices=("gauss_newton", "lbfgs", "descent"), default=None,
                   help="with --method gradient: 'gauss_newton' (Levenberg-Marquardt on eta as a sum of "
                        "squares), 'lbfgs' or 'descent' (default: the configuration's, 'gauss_newton')")
    p.add_argument("--particles", type=int, default=None, metavar="N",
                   help="Monte Carlo particles (default: the configuration's, 256 for the paper)")
    p.add_argument("--seed", type=int, default=None, metavar="S", help="seed of the particle draw")
    p.add_argument("--checkpoint-every", type=int, default=10, metavar="K",
                   help="write DIR/checkpoint.npz every K accepted iterations, at the end and on "
                        "SIGINT/SIGTERM (0: no checkpoint; default 10)")
    p.add_argument("--resume", action="store_true",
                   help="continue from DIR/checkpoint.npz (same configuration and options)")
    p.add_argument("--max-iterations", type=int, default=None, metavar="M",
                   help="iteration cap of the solve (default: the configuration's, 500)")
    p.add_argument("--tolerance", type=float, default=None, metavar="EPS",
                   help="stop when |d eta|/eta <= EPS (default: the configuration's epsilon_tol, 5e-5)")
    p.add_argument("--no-figures", action="store_true", help="write result.json and law.npz only (no figures)")
    p.add_argument("--no-gif", action="store_true", help="draw the figures but not the animation arm.gif")
    p.add_argument("--overwrite", action="store_true",
                   help="DIR holds a previous run: remove all its files first (default: refuse)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr; one summary line on stdout")
    p.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    # Test hook: after accepted iteration K, write DIR/.paused and wait until DIR/.continue exists
    # (tests synchronise with the process through these files instead of racing its clock).
    p.add_argument("--pause-after", type=int, default=None, help=argparse.SUPPRESS)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="minattention",
        description="Minimum attention optimal control laws u = K(t)x + v(t) (Lee & Park): "
                    "reproduce the paper's experiments, solve your own, redraw figures, sweep goals or attention weights.",
        epilog="Exit status: 0 ok, 1 a solve (of a sweep: any) did not converge, 2 bad input, 130/143 interrupted.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    p = sub.add_parser("reproduce", help="run the paper's Experiment 1, 2 or both",
                       description="Run the paper's experiments (shipped configurations) end to end: "
                                   "initial law, solve, result.json, law.npz, figures.")
    p.add_argument("--experiment", choices=("1", "2", "all"), default="all",
                   help="which experiment (default: all; 'all' writes DIR/experiment1 and DIR/experiment2)")
    _add_run_options(p)
    p.set_defaults(func=_cmd_reproduce)

    p = sub.add_parser("solve", help="run an experiment described by a TOML configuration",
                       description="Run an experiment from a TOML configuration; "
                                   "'minattention config --template > my.toml' writes one to start from.")
    p.add_argument("config", metavar="CONFIG.toml", help="experiment configuration file")
    _add_run_options(p)
    p.set_defaults(func=_cmd_solve)

    p = sub.add_parser("plot", help="redraw the figures of a run folder from its saved files",
                       description="Redraw the figures and arm.gif from DIR/result.json, DIR/law.npz and "
                                   "DIR/config.json (or of every run folder directly inside DIR).")
    p.add_argument("dir", metavar="DIR", help="a run folder (or a folder of run folders)")
    p.add_argument("--no-gif", action="store_true", help="skip the animation")
    p.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    p.set_defaults(func=_cmd_plot)

    p = sub.add_parser("sweep", help="solve many random goals of a configuration, one configuration over a range "
                                     "of a physical parameter, or at many attention weights",
                       description="[CONFIG.toml] --goals N: N seeded random goals; without CONFIG Experiment 1's "
                                   "arm (goals in the reachable annulus, random initial states, alternating elbows); "
                                   "with CONFIG its x_init and goals drawn uniformly in its [study] goal_lower .. "
                                   "goal_upper box (output space), else from its system's sample_goals(rng, num) hook "
                                   "(an arm CONFIG without [study]: the annulus pairs); writes sweep.json, sweep.md and "
                                   "sweep.png/pdf. [CONFIG.toml] --param NAME=LO:HI:N: CONFIG (default Experiment 1) "
                                   "solved N times, its system's physical parameter NAME set to N values evenly spaced "
                                   "from LO to HI (absolute, the system's units), written like a goal sweep with a "
                                   "column of the values. CONFIG.toml --attention-weights LO:HI:COUNT: the attention-accuracy "
                                   "trade-off of CONFIG, both attention terms scaled by each weight s (s = 1: CONFIG "
                                   "itself, also solved from TV-LQR as 'solve' does), the weights from the largest "
                                   "down, each solve warm-started from its neighbour above; writes "
                                   "attention_sweep.json/.csv/.md, attention_sweep_laws.npz and "
                                   "attention_sweep.png/pdf. The studies are separate: give one of --goals, --param "
                                   "or --attention-weights.")
    p.add_argument("config", nargs="?", default=None, metavar="CONFIG.toml",
                   help="the configuration to sweep (required with --attention-weights; --goals and --param without "
                        "it: Experiment 1)")
    # one study of three (checked in _cmd_sweep, whose message names the goal and attention sweeps first)
    study = p.add_mutually_exclusive_group()
    study.add_argument("--goals", type=int, metavar="N", help="the goal sweep: number of cases (>= 1)")
    study.add_argument("--param", metavar="NAME=LO:HI:N",
                       help="the parameter sweep: the system's physical parameter NAME (e.g. the arm's M2, the "
                            "pendulum's mass) set to N values evenly spaced from LO to HI, both included (absolute "
                            "values, the system's units; LO <= HI, N >= 1), one case each, e.g. M2=0.8:1.2:3")
    study.add_argument("--attention-weights", metavar="SPEC",
                       help="the attention sweep: LO:HI:COUNT (COUNT log-spaced weights from LO to HI, both "
                            "included; 0 < LO < HI, COUNT >= 2) or a comma list of weights > 0, e.g. 1e-3:1e1:12")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--seed", type=int, default=None, metavar="S",
                   help="--goals: seed of the random cases (default 0; the same seed gives the same goals)")
    p.add_argument("--particles", type=int, default=None, metavar="N",
                   help="particles per solve (default: 64 for --goals and --param, the configuration's for "
                        "--attention-weights)")
    p.add_argument("--max-iterations", type=int, default=None, metavar="M",
                   help="iteration cap per solve (default: 150 for --goals and --param, the configuration's for "
                        "--attention-weights)")
    p.add_argument("--method", choices=("gradient", "paper"), default=None,
                   help="solver (default: gradient for --goals and --param, the configuration's for "
                        "--attention-weights)")
    p.add_argument("--warm-start", choices=("law", "model", "none"), default=None,
                   help="--attention-weights: start each weight from the law of its neighbour above (law, the "
                        "default), also from its Gauss-Newton model (model), or every weight from TV-LQR (none)")
    p.add_argument("--backend", choices=("auto", "batch", "sequential", "ray"), default="auto",
                   help="auto (default): batch on a GPU, sequential on a CPU; batch: all cases in one batched "
                        "solver program; sequential: one after another; ray: cases on long-lived Ray actors "
                        "(pip install \"minattention[ray]\"). --attention-weights: auto or sequential (a warm-start "
                        "chain)")
    p.add_argument("--address", metavar="HOST:PORT", default=None,
                   help="--backend ray: the Ray cluster to join (default: start a local Ray)")
    p.add_argument("--workers", type=int, default=None, metavar="W",
                   help="--backend ray: actors (default: the cluster's CPUs, at most the cases)")
    p.add_argument("--batch-size", type=int, default=None, metavar="B",
                   help="--backend batch: problems solved at once (default: all, at most 64)")
    p.add_argument("--overwrite", action="store_true",
                   help="DIR holds a previous sweep: remove its files first (default: refuse)")
    p.add_argument("--quiet", action="store_true",
                   help="--goals: one line per case only; --attention-weights: the table on stdout only")
    p.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    p.set_defaults(func=_cmd_sweep, sweep_parser=p)

    p = sub.add_parser("evaluate", help="judge a run's saved laws out of sample: fresh particles, model mismatch, "
                                        "torque noise",
                       description="Evaluate the converged and the TV-LQR law of a finished run folder (no re-solve) "
                                   "on fresh particles from rho0, optionally with scaled plant parameters, per-step "
                                   "control noise and a wider rho0; prints both laws side by side and writes "
                                   "evaluate.json and evaluate.png.")
    p.add_argument("dir", metavar="DIR", help="a finished run folder (result.json, law.npz, config.json)")
    p.add_argument("--particles", type=int, default=10000, metavar="N", help="fresh particles (default 10000)")
    p.add_argument("--seed", type=int, default=None, metavar="S",
                   help="seed of the fresh particles and the noise (default: the solve's seed + 1)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=SCALE",
                   help="scale a physical parameter of the plant, e.g. M2=1.2 for the arm (M1 M2 L1 L2 S1 S2 I1 I2 "
                        "viscosity gravity) or mass=1.2 (the library systems' fields); repeatable; the law is not re-solved")
    p.add_argument("--torque-noise", type=float, default=0.0, metavar="STD",
                   help="std of i.i.d. Gaussian noise added to each held control u_k per particle and interval "
                        "(N m for the arm; default 0)")
    p.add_argument("--initial-spread", type=float, default=1.0, metavar="SCALE",
                   help="draw the particles from rho0 widened about its mean by SCALE (covariance x SCALE^2; default 1)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="folder for evaluate.json and evaluate.png (default: the run folder; created if missing)")
    p.add_argument("--no-figure", action="store_true", help="write evaluate.json only")
    p.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    p.set_defaults(func=_cmd_evaluate)

    p = sub.add_parser("config", help="print a commented configuration file to start from",
                       description="Print a complete, commented experiment configuration (TOML) on stdout: "
                                   "every key with its value, meaning and accepted values. Save it, edit it, "
                                   "run it with 'minattention solve FILE.toml --out DIR'.")
    p.add_argument("--template", action="store_true", required=True,
                   help="print the template (the only action of this command)")
    p.add_argument("--experiment", choices=("1", "2"), default=None,
                   help="start from the paper's Experiment 1 (default) or 2 (the arm)")
    p.add_argument("--system", default=None, metavar="SYSTEM",
                   help="a template for another system: a library name (double_integrator, pendulum, cartpole, "
                        "unicycle, planar_quadrotor), FILE.py:CLASS or MODULE:CLASS (your own system); its vectors "
                        "are sized to the system, [task] x_init and goal are left for you to fill in")
    p.set_defaults(func=_cmd_config)
    return parser


# ----------------------------------------------------------------------------------- helpers
def _err(msg: str) -> None:
    print(f"minattention: error: {msg}", file=sys.stderr, flush=True)


def _info(msg: str, quiet: bool = False) -> None:
    if not quiet:
        print(msg, file=sys.stderr, flush=True)


def prepare_out_dir(path: str | os.PathLike) -> Path:
    """Create ``path`` (and parents) and check that files can be written there."""

    out = check_out_argument(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise UsageError(f"output folder {str(out)!r} exists and is not a folder") from None
    except NotADirectoryError:
        raise UsageError(f"output folder {str(out)!r} cannot be created: a part of its path is a file") from None
    except OSError as exc:
        raise UsageError(f"output folder {str(out)!r} cannot be created: {exc.strerror or exc}") from None
    if not out.is_dir():
        raise UsageError(f"output folder {str(out)!r} is not a folder")
    try:
        fd, tmp = tempfile.mkstemp(prefix=".write-test.", dir=out)
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise UsageError(f"output folder {str(out)!r} is not writable: {exc.strerror or exc}") from None
    return out


def _missing_root(path: str | os.PathLike) -> Path | None:
    """The outermost folder of ``path`` (``path`` included) that does not exist yet, i.e. what
    :func:`prepare_out_dir` will create; None when ``path`` exists."""
    path = Path(path)
    if os.path.lexists(path):
        return None
    top = path
    for parent in path.parents:
        if os.path.lexists(parent):
            break
        top = parent
    return top


def _input_errors() -> tuple[type, ...]:
    """The failures on input (exit status 2) after which a run or sweep leaves nothing in ``--out``.
    A folder error is not one of them: it may name a folder that another process is writing."""

    return (UsageError, ConfigError, InputValueError, ShapeError)


@contextmanager
def _leave_nothing_on_input_error(out: Path, started_files: Sequence[str], started=lambda: False):
    """Run the block (inside the folder's lock); if it fails on input, remove every entry of ``out``
    that it created (the lock excepted: its holder releases it), so that the same command can be
    rerun without ``--overwrite``. Not when the work had started: ``started()`` (a solver iteration
    was reported) or the block wrote one of ``started_files`` (a checkpoint, law, result or sweep
    file): such a run keeps its files, as a run that did not converge does."""


    before = set(os.listdir(out))
    try:
        yield
    except _input_errors():
        new = set(os.listdir(out)) - before - {LOCK_FILE}
        if not started() and not new & set(started_files):
            for name in new:
                path = out / name
                try:
                    shutil.rmtree(path) if path.is_dir() and not path.is_symlink() else path.unlink()
                except OSError:
                    pass
        raise


def _remove_created(out: Path, created: Path | None) -> None:
    """Remove ``out`` and its parents up to ``created`` (the folders this command created,
    :func:`_missing_root`), each only if it is empty."""
    if created is None or not (created == out or created in out.parents):
        return
    for folder in (out, *out.parents):
        try:
            folder.rmdir()
        except OSError:  # not empty (a file that is not ours, or a run that keeps its files), or gone
            return
        if folder == created:
            return


@dataclass
class RunOptions:
    out: Path
    checkpoint_every: int = 10
    resume: bool = False
    overwrite: bool = False
    quiet: bool = False
    figures: bool = True
    gif: bool = True
    pause_after: int | None = None
    #: the outermost folder of ``out`` that this command created (None: ``out`` existed); a run
    #: that fails on input removes it again (:func:`run_config`)
    created: Path | None = None


def _overrides(args) -> dict[str, Any]:
    return dict(method=args.method, optimizer=args.optimizer, particles=args.particles, seed=args.seed,
                max_iterations=args.max_iterations, tolerance=args.tolerance)


def _check_seed_option(args) -> None:
    """One rule for every seed (:func:`minattention._checks.check_seed`), named as typed."""

    if getattr(args, "seed", None) is not None:
        check_seed(args.seed, "--seed")


def _check_memory(cfg, args) -> None:
    """Refuse, before anything is built, a run whose estimated memory exceeds the machine's."""

    solver = build_solver(cfg.solver)
    T = cfg.task.intervals
    keys = ("--particles" if getattr(args, "particles", None) is not None else "[density] particles",
            "[task] intervals")
    n, m = len(cfg.task.x_init), len(cfg.initial_law.R)  # the system's sizes (validated by the config)
    check_run_memory(cfg.density.particles, T, n, m, substeps=cfg.cost.substeps,
                     num_basis=solver.resolved_basis(T + 1), reverse_mode=not isinstance(solver, GaussNewton), keys=keys)


def _run_options(args, out: Path, created: Path | None = None) -> RunOptions:

    check_out_argument(args.out)
    if args.resume and args.overwrite:
        raise UsageError("--resume and --overwrite contradict each other; give one of them")
    if args.checkpoint_every < 0:
        raise UsageError(f"--checkpoint-every must be >= 0 (0: no checkpoint), got {args.checkpoint_every}")
    if args.pause_after is not None and args.pause_after < 1:
        raise UsageError(f"--pause-after must be >= 1, got {args.pause_after}")
    return RunOptions(out=out, checkpoint_every=args.checkpoint_every, resume=args.resume, overwrite=args.overwrite,
                      quiet=args.quiet, figures=not args.no_figures, gif=not args.no_gif, pause_after=args.pause_after,
                      created=created)


def _pause(out: Path, limit_s: float = 600.0) -> None:
    """The ``--pause-after`` hook: announce the pause, then wait for the test to say go."""
    (out / ".paused").write_text(str(os.getpid()))
    deadline = time.monotonic() + limit_s
    while not (out / ".continue").exists() and time.monotonic() < deadline:
        time.sleep(0.01)


def run_config(cfg, opts: RunOptions) -> dict:
    """Run one experiment into ``opts.out`` (:func:`minattention.app.run.run_experiment`), print its
    summary; return its ``result.json`` content.

    Raises :class:`RunFailed` (after writing every file) when the solve did not converge. A run
    that fails on input before the solve iterates (a configuration error, an initial law that
    blows up) removes what it created in ``opts.out`` (the folder too when ``opts.created``) and
    re-raises; an interrupted run keeps its files.
    """
    from .run import run_experiment  # here: matplotlib and the solver's modules load only for the commands that draw or solve

    name = cfg.name
    rep = Reporter(sys.stderr, quiet=opts.quiet)
    iterated = []  # a record was reported: the solve iterates, and the run keeps its files

    def progress(record):
        if not isinstance(record, StartRecord):  # the start line comes before any iteration
            iterated.append(True)
        rep.line(f"[{name}] {record.line()}")
        if opts.pause_after is not None and record.accepted and record.iteration == opts.pause_after:
            _pause(opts.out)

    def log(line):  # between phases: a safe point for an interrupt whose exception was swallowed
        _signals.raise_if_pending()
        rep.line(line)

    try:
        with FolderLock(opts.out, command=" ".join(sys.argv[:1] + sys.argv[1:3])) as lock, _signals.emergency(lock.release):
            claim_folder(opts.out, resume=opts.resume, overwrite=opts.overwrite)
            with _leave_nothing_on_input_error(opts.out, (CHECKPOINT_FILE, LAW_FILE, RESULT_FILE), lambda: bool(iterated)):
                run = run_experiment(
                    cfg, opts.out, progress=progress, log=log, reporter=rep,
                    checkpoint_every=opts.checkpoint_every, resume=opts.resume, figures=opts.figures, gif=opts.gif,
                )
            _signals.raise_if_pending()
    except _input_errors():
        _remove_created(opts.out, opts.created)  # after the lock is released: the folder is empty
        raise
    result = run.to_json()
    out = opts.out
    if opts.quiet:
        g, report = result["claims"]["reaches_goal"], run.report
        h, sfx = report.headline, report.claims_suffix
        error = (f"nominal {report.claims_label.split(' |')[0]} {report.claims_format.format(g[f'nominal_{h.name}_error{sfx}'])}"
                 + (f" {report.error_unit}" if sfx else ""))
        print(f"{name}: {result['result']}; {result['iterations']} iterations; eta "
              f"{result['cost_history'][0]:.5e} -> {result['cost_history'][-1]:.5e}; {error} -> {out}", flush=True)
    else:
        print(format_claims(result, run.report), flush=True)
        written = set(result.get("files", [])) | {CONFIG_FILE} | ({CHECKPOINT_FILE} if (out / CHECKPOINT_FILE).exists() else set())
        print(f"  files in {out}: " + ", ".join(sorted(written)), flush=True)
    if not run.converged:
        raise RunFailed(f"{name}: the solve did not converge: {result['status']} (results written to {out})")
    return result


# ---------------------------------------------------------------------------------- commands
def _cmd_reproduce(args) -> int:

    numbers = (1, 2) if args.experiment == "all" else (int(args.experiment),)
    _check_seed_option(args)
    configs = [with_overrides(experiment_config(k), **_overrides(args)) for k in numbers]
    root = Path(args.out)
    outs = [root / f"experiment{k}" if len(numbers) > 1 else root for k in numbers]
    for cfg, out in zip(configs, outs):  # every check before anything is created
        _check_run(cfg, args, out)
    failures = []
    created = [_missing_root(out) for out in outs]
    for cfg, out, made in zip(configs, outs, created):
        prepare_out_dir(out)
        try:
            run_config(cfg, _run_options(args, out, made))
        except RunFailed as exc:
            failures.append(str(exc))
    if failures:
        raise RunFailed(" | ".join(failures))
    return EXIT_OK


def _check_run(cfg, args, out: Path) -> None:
    """Every check of one run before anything is created: options, memory, the folder's state."""

    _run_options(args, out)
    _check_memory(cfg, args)
    if args.resume:
        _check_resumable(cfg, out)
    elif out.is_dir() and not args.overwrite:
        claim_folder(out)


def _cmd_solve(args) -> int:

    _check_seed_option(args)
    cfg = with_overrides(load_config(args.config), **_overrides(args))
    out = Path(args.out)
    _check_run(cfg, args, out)
    created = _missing_root(out)
    run_config(cfg, _run_options(args, prepare_out_dir(out), created))
    return EXIT_OK


def _check_resumable(cfg, out: Path) -> None:
    """--resume: the folder must hold a checkpoint (checked again, with the configuration, by
    :func:`minattention.app.run.run_experiment`)."""

    if not (out / CHECKPOINT_FILE).is_file():
        raise UsageError(f"--resume: no checkpoint {str(out / CHECKPOINT_FILE)!r} (run without --resume first)")
    read_checkpoint(out / CHECKPOINT_FILE)  # unreadable or truncated: one line naming it, now


def _cmd_plot(args) -> int:
    from .figures.redraw import redraw_atomically  # here: matplotlib and the solver's modules load only for the commands that draw or solve
    from .run import figure_inputs  # here: matplotlib and the solver's modules load only for the commands that draw or solve

    check_out_argument(args.dir, "DIR")

    root = Path(args.dir)
    if not root.is_dir():
        raise UsageError(f"{str(root)!r} is not a folder")
    runs = [root] if (root / RESULT_FILE).exists() else sorted(
        p for p in root.iterdir() if p.is_dir() and (p / RESULT_FILE).exists())
    if not runs:
        raise UsageError(f"no {RESULT_FILE} in {str(root)!r} or in the folders directly inside it")
    for run in runs:
        if not (run / LAW_FILE).exists():
            raise UsageError(f"{str(run / LAW_FILE)!r} is missing: cannot redraw {str(run)!r}")
        try:
            paths = redraw_atomically(run, gif=not args.no_gif, inputs=lambda result, law, cfg: figure_inputs(law, cfg))
        except OSError as exc:
            raise UsageError(f"cannot redraw {str(run)!r}: {exc.strerror or exc}") from exc
        print(f"{run}: " + ", ".join(p.name for p in paths), flush=True)
    return EXIT_OK


def _sweep_folder(args, study) -> Any:
    """Claim ``--out`` for a sweep (refused if it holds one, unless ``--overwrite``), hold its lock
    while ``study(out)`` runs; return what it returned. A study that fails on input before its
    first result file removes what it created, as a run does (:func:`run_config`)."""

    out = Path(args.out)
    if out.is_dir() and not args.overwrite:
        claim_folder(out, kind="sweep")
    created = _missing_root(out)
    out = prepare_out_dir(out)
    try:
        with FolderLock(out, command="sweep") as lock, _signals.emergency(lock.release):
            claim_folder(out, overwrite=args.overwrite, kind="sweep")
            with _leave_nothing_on_input_error(out, SWEEP_MARKERS):
                result = study(out)
            _signals.raise_if_pending()
    except _input_errors():
        _remove_created(out, created)
        raise
    return result


def _cmd_attention_sweep(args) -> int:
    """``sweep CONFIG --attention-weights SPEC``: every check before anything is created."""
    from .studies.goals import parse_attention_weights, run_attention_sweep  # here: matplotlib and the solver's modules load only for the commands that draw or solve

    check_out_argument(args.out)
    weights = parse_attention_weights(args.attention_weights, "--attention-weights")
    if args.config is None:
        raise UsageError("--attention-weights needs the configuration to sweep: minattention sweep CONFIG.toml "
                         "--attention-weights LO:HI:COUNT --out DIR")
    for flag, value in (("--seed", args.seed), ("--address", args.address), ("--workers", args.workers),
                        ("--batch-size", args.batch_size)):
        if value is not None:
            raise UsageError(f"{flag} applies to --goals only (the attention sweep solves CONFIG with its own "
                             "particles and seed, one warm-started solve after the other)")
    if args.backend not in ("auto", "sequential"):
        raise UsageError(f"--backend {args.backend} applies to --goals only; --attention-weights is a warm-start "
                         "chain, one solve after the other: --backend auto or sequential")
    for flag, value in (("--particles", args.particles), ("--max-iterations", args.max_iterations)):
        if value is not None and value < 1:
            raise UsageError(f"{flag} must be >= 1, got {value}")
    cfg = with_overrides(load_config(args.config), particles=args.particles, max_iterations=args.max_iterations,
                         method=args.method)
    _check_memory(cfg, args)
    result = _sweep_folder(args, lambda out: run_attention_sweep(
        cfg, weights, out, warm_start=args.warm_start or "law", quiet=args.quiet))
    print(result.markdown, flush=True)
    from .studies.attention import not_converged_line  # here: matplotlib and the solver's modules load only for the commands that draw or solve

    failed = not_converged_line(result.summary)
    if failed:  # every file is written: exit 1 as `solve` does
        raise RunFailed(f"attention sweep: {failed} (results written to {args.out})")
    return EXIT_OK


def _cmd_sweep(args) -> int:
    from .studies.goals import run_sweep  # here: matplotlib and the solver's modules load only for the commands that draw or solve

    if args.goals is None and args.attention_weights is None and args.param is None:
        args.sweep_parser.error("one of the arguments --goals --attention-weights is required, or --param "
                                "NAME=LO:HI:N (the goal, attention or parameter sweep)")
    if args.attention_weights is not None:
        return _cmd_attention_sweep(args)
    check_out_argument(args.out)
    if args.warm_start is not None:
        raise UsageError("--warm-start applies to --attention-weights only")
    parameter = None
    if args.param is not None:
        from .studies.goals import parse_parameter_range  # here: matplotlib and the solver's modules load only for the commands that draw or solve

        parameter = parse_parameter_range(args.param, "--param")
        if args.seed is not None:
            raise UsageError("--seed applies to --goals only (a parameter sweep draws no cases: each solves CONFIG "
                             "with its own start, goal and particle seed)")
    args.seed = 0 if args.seed is None else args.seed
    args.particles = 64 if args.particles is None else args.particles
    args.max_iterations = 150 if args.max_iterations is None else args.max_iterations
    args.method = args.method or "gradient"
    check_seed(args.seed, "--seed")
    if parameter is None and args.goals < 1:
        raise UsageError(f"--goals must be >= 1, got {args.goals}")
    if args.particles < 1:
        raise UsageError(f"--particles must be >= 1, got {args.particles}")
    if args.max_iterations < 1:
        raise UsageError(f"--max-iterations must be >= 1, got {args.max_iterations}")
    for flag, value in (("--workers", args.workers), ("--batch-size", args.batch_size)):
        if value is not None and value < 1:
            raise UsageError(f"{flag} must be >= 1, got {value}")
    if args.address is not None and args.backend != "ray":
        raise UsageError(f"--address applies to --backend ray only, got --backend {args.backend}")
    config = None
    if args.config is not None:

        config = load_config(args.config)
    if parameter is not None:  # the parameter and its values are checked before --out is claimed

        try:
            parameter_cases(experiment_config(1) if config is None else config, *parameter)
        except (ConfigError, InputValueError) as exc:
            raise InputValueError(f"--param {args.param!r}: {exc}") from None
    elif config is not None:  # its goal region is checked before --out is claimed
        from .studies.goals import goal_cases  # here: matplotlib and the solver's modules load only for the commands that draw or solve

        goal_cases(config, 1, args.seed)
    n, m = (4, 2) if config is None else (len(config.task.x_init), len(config.initial_law.R))
    check_run_memory(args.particles, 40 if config is None else config.task.intervals, n, m,
                     keys=("--particles", "intervals"), reverse_mode=args.method == "paper")
    options = dict(particles=args.particles, max_iterations=args.max_iterations, method=args.method, quiet=args.quiet,
                   backend=args.backend, address=args.address, workers=args.workers, batch_size=args.batch_size,
                   config=config)
    if parameter is None:
        summary = _sweep_folder(args, lambda out: run_sweep(args.goals, out, seed=args.seed, **options))
    else:
        from .studies.goals import run_parameter_sweep  # here: matplotlib and the solver's modules load only for the commands that draw or solve

        summary = _sweep_folder(args, lambda out: run_parameter_sweep(*parameter, out, **options))
    print(summary["markdown"], flush=True)
    from .studies.goals import not_converged_line  # here: matplotlib and the solver's modules load only for the commands that draw or solve

    failed = not_converged_line(summary["summary"])
    if failed:  # every file is written: exit 1 as `solve` does
        raise RunFailed(f"{'goal' if parameter is None else 'parameter'} sweep: {failed} (results written to {args.out})")
    return EXIT_OK


def _parse_params(items: list[str]) -> dict[str, float]:
    """``--param NAME=SCALE`` values as {name: scale}; one line naming a malformed one."""

    scales: dict[str, float] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise UsageError(f"--param {item!r} must be NAME=SCALE, e.g. --param M2=1.2")
        try:
            scale = float(text)
        except ValueError:
            raise UsageError(f"--param {item!r}: SCALE must be a number, got {text!r}") from None
        if not math.isfinite(scale) or scale <= 0:
            raise UsageError(f"--param {item!r}: SCALE must be a finite number > 0, got {text.strip()}")
        if name in scales:
            raise UsageError(f"--param {name!r} is given twice; give each parameter once")
        scales[name] = scale
    return scales


def _cmd_evaluate(args) -> int:

    from .evaluate import evaluate_run, write_evaluation  # here: matplotlib and the solver's modules load only for the commands that draw or solve

    check_out_argument(args.dir, "DIR")
    if args.out is not None:
        check_out_argument(args.out)
    _check_seed_option(args)
    if args.particles < 1:
        raise UsageError(f"--particles must be >= 1, got {args.particles}")
    if not math.isfinite(args.torque_noise) or args.torque_noise < 0:
        raise UsageError(f"--torque-noise must be a finite number >= 0 (the noise std; 0: none), got {args.torque_noise}")
    if not math.isfinite(args.initial_spread) or args.initial_spread <= 0:
        raise UsageError(f"--initial-spread must be a finite number > 0 (1: rho0 as solved), got {args.initial_spread}")
    scales = _parse_params(args.param)
    run = Path(args.dir)
    if not run.is_dir():
        raise UsageError(f"{str(run)!r} is not a folder (give a run folder that solve or reproduce wrote)")
    _info(f"evaluating {run} on {args.particles} particles")
    t = time.perf_counter()
    ev = evaluate_run(run, particles=args.particles, seed=args.seed, param_scales=scales,
                      control_noise_std=args.torque_noise, initial_spread=args.initial_spread)
    out = run if args.out is None else prepare_out_dir(args.out)
    paths = write_evaluation(ev, out, figure=not args.no_figure)
    print(ev.table(), flush=True)
    print(f"  wrote {', '.join(str(p) for p in paths)} ({time.perf_counter() - t:.1f} s)", flush=True)
    return EXIT_OK


def _cmd_config(args) -> int:

    sys.stdout.write(template_for(args.system, args.experiment))
    sys.stdout.flush()
    return EXIT_OK


# -------------------------------------------------------------------------------------- main
def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``minattention`` console script; returns the exit status.

    SIGINT/SIGTERM (:mod:`minattention._signals`): exit status 130/143 with one line, whatever
    phase they land in; SIGTERM ends the process within about a second even mid-iteration.
    """

    with _signals.Guard():
        debug = "--debug" in (sys.argv[1:] if argv is None else list(argv))
        try:
            parser = build_parser()
            args = parser.parse_args(argv)
            debug = getattr(args, "debug", False)
            code = _dispatch(args, debug)
            if _signals.pending() and code not in (130, 143):  # an interrupt swallowed on its way (gc callback)
                raise _signals.Interrupted(_signals.pending()[0])
            return code
        except KeyboardInterrupt as exc:
            return _interrupted(exc, debug)


def _interrupted(exc: BaseException, debug: bool) -> int:
    code = getattr(exc, "exit_code", 130)  # a SolveInterrupted names its signal
    text = str(exc) if getattr(exc, "signal", None) else "interrupted by SIGINT"
    if getattr(exc, "checkpoint", None):
        text += ", continue with --resume"
    _err(text)
    if debug:
        traceback.print_exc()
    return code


def _dispatch(args, debug: bool) -> int:

    try:
        return int(args.func(args))
    except KeyboardInterrupt as exc:
        return _interrupted(exc, debug)
    except RunFailed as exc:
        _err(str(exc))
        return EXIT_FAILED
    except SolveError as exc:
        _err(f"solve failed: {exc}")
        if debug:
            traceback.print_exc()
        return EXIT_FAILED
    except (UsageError, FolderError, ConfigError, InputValueError, ShapeError) as exc:
        kind = ("configuration" if isinstance(exc, ConfigError) else
                "input" if isinstance(exc, MinAttentionError) and not isinstance(exc, FolderError) else "")
        _err(f"{kind + ': ' if kind else ''}{exc}")
        if debug:
            traceback.print_exc()
        return EXIT_USAGE
    except Exception as exc:  # an unexpected failure: one line unless --debug
        _err(f"{type(exc).__name__}: {exc} (run with --debug for the traceback)")
        if debug:
            traceback.print_exc()
        return EXIT_FAILED


if __name__ == "__main__":  # pragma: no cover
    from minattention_cli import exit_without_teardown, tune_gc

    tune_gc()
    exit_without_teardown(main())
