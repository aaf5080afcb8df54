"""What a study of a configuration solves and how it names its rows: the cases of a goal sweep
(:func:`goal_cases`) or a parameter sweep (:func:`parameter_cases`), and the
:class:`GoalStudy` of a configuration (:func:`goal_study`), chosen once here so that the
application's study code (:mod:`minattention.app.studies.goals`) asks it, never which system it is.

A case is a dict ``{"case": i, <overrides>..., "parameters": {name: value}}``: every key but
``case`` and ``parameters`` is an override of :func:`~minattention.experiments.with_overrides`
(``x_init``, ``goal``, the arm's ``elbow``), and ``parameters`` (a parameter sweep) sets physical
parameters of the system (:func:`with_parameter_values`).

**Goals of any configuration** (:func:`goal_cases`): the configuration's own ``x_init``, and the
goal φ_f drawn with ``numpy.random.default_rng(seed)`` uniformly in its ``[study]`` region
(``goal_lower`` .. ``goal_upper``, output space), else from its system's optional
``sample_goals(rng, num) -> [num, p]`` hook.

**The arm without [study]**: the paper arm's reachable annulus (:func:`draw_cases`). Case ``i``
uses the ``"down"`` elbow for even ``i`` and ``"up"`` for odd ``i``:

* start hand position at distance r ~ U(0.15, 0.58) m from the shoulder (inside the reachable
  annulus 0.03 < r < 0.63 m of the default arm, away from its edges) and angle ~ U(−π, π); the
  initial state ``x_init = (q1, q2, 0, 0)`` is its inverse kinematics
  (:meth:`~minattention.TwoLinkArm.inverse_kinematics`) on the case's elbow;
* goal ``φ_f = (X, Y, 0, 0)`` drawn the same way, redrawn until it is at least 0.1 m from the
  start hand position.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import jax.numpy as jnp
import numpy as np

from .._initial_law import resolve_output
from ..errors import InputValueError
from ..systems import ArmParams, TwoLinkArm
from ..systems._base import with_parameters
from ._build import system_of
from ._config import config_from_dict, config_to_dict
from ._report import ARM_REPORT, Report, report_of

__all__ = ["GoalStudy", "CaseColumn", "StudyError", "goal_study", "goal_cases", "draw_cases", "parameter_cases",
           "with_parameter_values", "R_RANGE", "MIN_HAND_TRAVEL"]

#: The arm's start and goal hand distances from the shoulder (m), inside its reachable annulus.
R_RANGE = (0.15, 0.58)
#: The least distance (m) between a case's start hand position and its goal.
MIN_HAND_TRAVEL = 0.1


@dataclass(frozen=True)
class CaseColumn:
    """A column of the sweep table between ``case`` and the goal: its header, markdown alignment
    and the cell of a case."""

    header: str
    align: str
    cell: Callable[[dict], str]


@dataclass(frozen=True)
class StudyError:
    """One terminal error a study reports per case.

    Attributes:
        part: the :class:`~minattention.experiments.ErrorPart` name (``run.terminal_errors`` key).
        key: the row key (``initial_law_<key>`` for the initial law's; the headline error also
            ``particle_mean_<key>``).
        scale: output units → the row's units (the report's ``error_scale`` for the headline).
        header: the table column's header. format: one value's format in the table.
    """

    part: str
    key: str
    scale: float
    header: str
    format: str


@dataclass(frozen=True)
class GoalStudy:
    """How a configuration's goal and parameter sweeps draw their cases and show their rows.

    Attributes:
        config: the :class:`~minattention.experiments.ExperimentConfig`.
        report: its :class:`~minattention.experiments.Report` (units, scale, threshold, format).
        errors: the :class:`StudyError` s of a row; the first is the headline (summary, figure).
        error_name: the headline error in sentences ("hand error", "output error").
        particle_header: the table header of the particles' mean headline error.
        threshold_key: the summary key of the report's threshold.
        title: what the goals of :func:`goal_cases` are, without a ``[study]`` region.
        columns: table columns between ``case`` and the goal.
        goal_header: the goal's column header; goal_shown: the goal components shown (None: all).
        group: the case key that splits the cases (the summary's ``by_<group>``), or None;
            group_values: its values.
        plane: the axis labels of the figure's output plane (None: φ's coordinates).
        start_label: what the figure's circles are.
        workspace: draws the reachable region on a matplotlib ``Axes`` (or None).
    """

    config: Any
    report: Report
    errors: tuple[StudyError, ...]
    error_name: str
    particle_header: str
    threshold_key: str
    title: str
    columns: tuple[CaseColumn, ...] = ()
    goal_header: str = "goal φ_f"
    goal_shown: int | None = None
    group: str | None = None
    group_values: tuple[str, ...] = ()
    plane: tuple[str, str] | None = None
    start_label: str = "start"
    workspace: Callable[[Any], None] | None = None

    @property
    def headline(self) -> StudyError:
        return self.errors[0]

    def cases(self, num: int, seed: int) -> list[dict[str, Any]]:
        """:func:`goal_cases` of the study's configuration."""
        return goal_cases(self.config, num, seed)

    def region(self) -> dict[str, Any] | None:
        """The summary's ``goal_region``: ``{"lower", "upper"}`` of ``[study]``, ``{"sampler"}``
        (the system's hook), or None (the arm's annulus: not recorded)."""
        study = self.config.study
        if study.goal_lower is not None:
            return {"lower": list(study.goal_lower), "upper": list(study.goal_upper)}
        if self.config.system.is_arm:
            return None

        return {"sampler": f"{type(system_of(self.config)).__name__}.sample_goals"}

    def start_output(self, case: Mapping[str, Any]) -> np.ndarray:
        """φ(x_init) [p] of a case: the output its start is at (its parameters applied)."""


        system = system_of(self.config)
        if case.get("parameters"):
            system = with_parameters(system, case["parameters"])
        phi = resolve_output(system)[0]
        return np.asarray(phi(jnp.asarray(case["x_init"], dtype=float)), dtype=float)


def _arm_study(cfg) -> GoalStudy:
    a = cfg.arm
    r = ARM_REPORT

    def annulus(ax) -> None:
        th = np.linspace(0, 2 * np.pi, 200)
        for radius in (abs(a.L1 - a.L2), a.L1 + a.L2):
            ax.plot(radius * np.cos(th), radius * np.sin(th), "-", color="0.6", lw=0.8)

    return GoalStudy(
        config=cfg, report=r,
        errors=(StudyError("position", "position_error_mm", r.error_scale, "hand error mm", r.error_format),
                StudyError("velocity", "velocity_error_mps", 1.0, "velocity error m/s", "{:.4f}")),
        error_name="hand error", particle_header="particle mean error mm", threshold_key="threshold_mm",
        title="random reachable goals",
        columns=(CaseColumn("elbow", ":---:", lambda c: str(c["elbow"])),
                 CaseColumn("x_init (q1, q2) rad", ":---:", lambda c: f"({c['x_init'][0]:+.2f}, {c['x_init'][1]:+.2f})")),
        goal_header="goal (X, Y) m", goal_shown=2, group="elbow", group_values=("down", "up"),
        plane=("X (m)", "Y (m)"), start_label="start hand", workspace=annulus,
    )


def goal_study(cfg) -> GoalStudy:
    """The :class:`GoalStudy` of a configuration: the arm's (hand position and velocity errors in
    mm and m/s, elbows, the annulus) or any other system's (the output error in its units)."""
    report = report_of(cfg)
    if report is ARM_REPORT:
        return _arm_study(cfg)
    head = report.headline
    return GoalStudy(
        config=cfg, report=report,
        errors=(StudyError(head.name, f"{head.name}_error", report.error_scale, f"{head.name} error",
                           report.error_format),),
        error_name=f"{head.name} error", particle_header=f"particle mean {head.name} error", threshold_key="threshold",
        title="random goals",
    )


def draw_cases(num: int, seed: int, L1: float = 0.30, L2: float = 0.33) -> list[dict[str, Any]]:
    """``num`` seeded random cases ``{"case", "x_init", "goal", "elbow"}`` of the arm with link
    lengths ``L1``, ``L2`` in its reachable annulus (module docstring)."""

    arm = TwoLinkArm(ArmParams(L1=L1, L2=L2))
    rng = np.random.default_rng(seed)

    def hand() -> np.ndarray:
        r, a = rng.uniform(*R_RANGE), rng.uniform(-np.pi, np.pi)
        return np.array([r * np.cos(a), r * np.sin(a)])

    cases = []
    for i in range(num):
        elbow = "down" if i % 2 == 0 else "up"
        start = hand()
        q = arm.inverse_kinematics(np.array([start[0], start[1], 0.0, 0.0]), elbow)
        while True:
            goal = hand()
            if np.linalg.norm(goal - start) >= MIN_HAND_TRAVEL:
                break
        cases.append({
            "case": i,
            "x_init": [float(q[0]), float(q[1]), 0.0, 0.0],  # at rest
            "goal": [float(goal[0]), float(goal[1]), 0.0, 0.0],
            "elbow": elbow,
        })
    return cases


def _fixed_overrides(cfg) -> dict[str, Any]:
    """The overrides every case of ``cfg`` carries besides its start and goal (the arm: its elbow)."""
    return {"elbow": cfg.task.elbow} if cfg.system.is_arm else {}


def goal_cases(cfg, num: int, seed: int) -> list[dict[str, Any]]:
    """``num`` seeded cases ``{"case", "x_init", "goal", ...}`` of the configuration ``cfg``: its
    own ``x_init``, the goal drawn with ``numpy.random.default_rng(seed)`` uniformly in its
    ``[study]`` region, else from its system's ``sample_goals(rng, num) -> [num, p]`` hook. The
    arm without ``[study]``: the start/goal pairs of its reachable annulus (:func:`draw_cases`,
    the case's elbow too); with ``[study]``: the configuration's elbow.

    Raises:
        InputValueError: no region (one line naming both ways to give one), or a hook whose
            goals are not [num, p] finite numbers.
    """

    study = cfg.study
    if study.goal_lower is None and cfg.system.is_arm:
        return draw_cases(num, seed, cfg.arm.L1, cfg.arm.L2)
    p = len(cfg.task.goal)
    rng = np.random.default_rng(seed)
    if study.goal_lower is not None:
        goals = rng.uniform(np.asarray(study.goal_lower), np.asarray(study.goal_upper), size=(num, p))
    else:
        system = system_of(cfg)
        hook = getattr(system, "sample_goals", None)
        if hook is None:
            raise InputValueError(
                f"{cfg.source}: sweep --goals needs a goal region: add a [study] table with goal_lower and goal_upper "
                f"([{p}] bounds in output space) or give {type(system).__name__} a sample_goals(rng, num) -> [num, {p}] method")
        goals = np.asarray(hook(rng, num), dtype=float)
        if goals.shape != (num, p) or not np.all(np.isfinite(goals)):
            raise InputValueError(f"{type(system).__name__}.sample_goals(rng, {num}) returned an array of shape "
                                  f"{goals.shape}; expected [{num}, {p}] finite numbers")
    x_init = [float(v) for v in cfg.task.x_init]
    extra = _fixed_overrides(cfg)
    return [{"case": i, "x_init": list(x_init), "goal": [float(v) for v in g], **extra} for i, g in enumerate(goals)]


def with_parameter_values(cfg, values: Mapping[str, Any]):
    """A copy of the configuration ``cfg`` whose system has the physical parameters ``values``
    (``{name: value}``, absolute, the system's units) set: the arm's in ``[arm]``, any other
    system's in ``[system.params]``. Names and values are checked by
    :func:`~minattention.systems._base.with_parameters` (the system's constructor included).

    Raises:
        InputValueError: an unknown name (the message lists the accepted ones), a bad value, or
            a parameter the configuration cannot set (one not a keyword of the system's class).
    """

    values = dict(values)
    if not values:
        return cfg
    system = system_of(cfg)
    new = with_parameters(system, values)
    data = config_to_dict(cfg)
    if cfg.system.is_arm:
        table, owner = data["arm"], new.params
    else:
        keywords = {f.name for f in dataclasses.fields(system) if f.init}
        for name in values:
            if name not in keywords:
                raise InputValueError(
                    f"{type(system).__name__}: parameter {name!r} is not a keyword of its class, so a configuration "
                    f"cannot set it ([system.params] takes: {', '.join(sorted(keywords))})")
        table, owner = data["system"]["params"], new
    for name in values:
        value = getattr(owner, name)
        table[name] = _listed(value)
    out = config_from_dict(data, cfg.source)
    return dataclasses.replace(out, name=cfg.name, description=cfg.description)


def _listed(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_listed(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def parameter_cases(cfg, name: str, values: Sequence[float]) -> list[dict[str, Any]]:
    """One case per value: the configuration's start and goal (the arm: its elbow too) with the
    system's parameter ``name`` set to the value (``{"case", "x_init", "goal", ...,
    "parameters": {name: value}}``). Every value is checked first (:func:`with_parameter_values`)."""
    for v in values:
        with_parameter_values(cfg, {name: float(v)})
    base = {"x_init": [float(v) for v in cfg.task.x_init], "goal": [float(v) for v in cfg.task.goal],
            **_fixed_overrides(cfg)}
    return [{"case": i, **{k: list(v) if isinstance(v, list) else v for k, v in base.items()},
             "parameters": {name: float(v)}} for i, v in enumerate(values)]
