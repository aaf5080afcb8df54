"""How a configuration's results are measured and shown: one :class:`Report`, chosen once where
the configuration is built (:func:`report_of`, ``BuiltExperiment.report``) and passed down, so
that the application layer asks the report, never which system it is.

Two reports exist: :data:`OUTPUT_REPORT` for any system (the terminal output error
‖φ(x_T) − φ_f‖ in the output's own units, the general figures) and :data:`ARM_REPORT` for the
paper's arm (the hand's position and velocity errors apart, in mm, the paper's figures with arm
poses and ``arm.gif``, goal studies in the reachable annulus).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ErrorPart", "Report", "OUTPUT_REPORT", "ARM_REPORT", "OUTPUT_THRESHOLD", "POSITION_THRESHOLD_MM", "report_of",
           "report_of_dict"]


@dataclass(frozen=True)
class ErrorPart:
    """A part ``output[start:stop]`` of the terminal output error, reported on its own.

    Attributes:
        name: the part's name in result keys (``"position"``, ``"velocity"``, ``"output"``).
        start, stop: its output components (``stop`` None: to the end).
        result_key: the ``result.json`` key of its terminal errors (``terminal_error_position_m``).
        reference_key: the key of the iLQR reference's error under ``initial_law``.
        reference_attribute: the :class:`~minattention.InitialLawResult` field holding that error.
        unit: the part's unit in output units ("m", "m/s"; "" for a general output).
    """

    name: str
    start: int
    stop: int | None
    result_key: str
    reference_key: str
    reference_attribute: str = "position_error"
    unit: str = ""


@dataclass(frozen=True)
class Report:
    """What differs between reports of a run (module docstring).

    Attributes:
        name: ``"output"`` or ``"arm"``.
        parts: the :class:`ErrorPart` s of the terminal error; the first is the headline error.
        error_label: what the headline error is called (e.g. "hand position error").
        error_unit: its unit in tables ("mm", "output units"); error_scale: output units → it.
        error_format: the format of one error in tables.
        threshold: the headline error below which a particle reaches the goal (error units).
        control_unit: the controls' unit in tables.
        joint_checks: the initial law's joint-space checks are reported (``joint_excursion_rad``,
            ``extra_turn``; the goal state under ``goal_key``) instead of ``P_f_scale``.
        goal_key: the ``result.json`` key of the goal state the initial law headed for (the
            arm's ``joint_goal``, the inverse kinematics of its elbow; else ``goal_state``);
            ``law.npz`` holds it under this key too, besides ``goal_state``.
        plot_info: ``result.json`` → ``system`` holds the variable names and the cloud figure's
            coordinates (the general figures read them).
        figure_set: the figure set the run draws: ``"general"`` (any system) or ``"poses"`` (the
            paper's fig1–fig5 and an animation, drawing the system's ``link_positions`` hook).
        animation: the animation's file name, or None.
        body_name: what the poses are of (the arm); state_axes, paths_title: the axes and title
            of the ``"poses"`` set's panel of the first two states' paths.
        equal_aspect: the evaluation figure draws its two output coordinates to scale.
        nominal_vector: the headline error's entry also holds the error vector φ(x_T) − φ_f.
        reference_label: what the iLQR reference's error is called in the progress line.
        start_key: a ``[task]`` key whose value the progress line names with the start (the
            arm's ``elbow``), or None.
        claims_suffix: the suffix of the ``claims.reaches_goal`` keys ("_mm"; "" for output units).
        claims_label: the headline error in the claims line; claims_format: its number format.
        control_suffix: the controls' unit after numbers in the claims lines (" N m"; "").
        path_name: what the evaluation figure's paths are of when ``equal_aspect`` (the first two
            output components: the arm's "hand"); output_labels: their axis labels.
    """

    name: str
    parts: tuple[ErrorPart, ...]
    error_label: str
    error_unit: str
    error_scale: float
    error_format: str
    threshold: float
    control_unit: str
    joint_checks: bool
    plot_info: bool
    figure_set: str
    animation: str | None
    equal_aspect: bool
    nominal_vector: bool
    reference_label: str
    start_key: str | None
    claims_suffix: str
    claims_label: str
    claims_format: str
    control_suffix: str
    path_name: str = ""
    output_labels: tuple[str, str] = ("φ1", "φ2")
    body_name: str = ""
    goal_key: str = "goal_state"
    state_axes: tuple[str, str] = ("$x_1$", "$x_2$")
    paths_title: str = "(a) paths in the first two states"

    @property
    def headline(self) -> ErrorPart:
        return self.parts[0]

    def start_note(self, cfg) -> str:
        """What the progress line adds to the goal (the arm: " (down elbow)")."""
        return "" if self.start_key is None else f" ({getattr(cfg.task, self.start_key)} {self.start_key})"

    def figure_labels(self, cfg) -> dict:
        """What the ``"poses"`` figure set writes and names (app.figures.plots): ``body``,
        ``point`` (the drawn end point), ``goal_note``, ``first`` (the first figure's name: the
        paper's Figure 4 is Experiment 2's fig1), ``animation``; empty for the general set."""
        if self.figure_set != "poses":
            return {}
        return {"body": self.body_name, "point": self.path_name, "goal_note": self.start_note(cfg).strip(),
                "first": "fig4" if cfg.name == "experiment2" else "fig1", "animation": self.animation,
                "state_axes": list(self.state_axes), "paths_title": self.paths_title}

    def reference_error_text(self, error: float) -> str:
        """The iLQR reference's headline error (output units) as the progress line prints it."""
        if self.error_scale == 1.0:
            return f"{self.reference_label} {error:.3g}"
        return f"{self.reference_label} {self.error_format.format(self.error_scale * error)} {self.error_unit}"



#: The threshold behind a general system's ``claims.reaches_goal.within_threshold``: ‖φ(x_T) − φ_f‖
#: in the output's own units (e.g. 1 cm / 0.01 rad for a full state in SI units).
OUTPUT_THRESHOLD = 1e-2
#: The arm's threshold (mm of hand position).
POSITION_THRESHOLD_MM = 5.0

OUTPUT_REPORT = Report(
    name="output",
    parts=(ErrorPart("output", 0, None, "terminal_error_output", "reference_output_error"),),
    error_label="terminal output error ‖φ(x_T) − φ_f‖", error_unit="output units", error_scale=1.0,
    error_format="{:.4g}", threshold=OUTPUT_THRESHOLD, control_unit="control units", joint_checks=False,
    plot_info=True, figure_set="general", animation=None, equal_aspect=False, nominal_vector=True,
    reference_label="output error", start_key=None, claims_suffix="",
    claims_label="output error |phi(x_T) - phi_f| =", claims_format="{:.3g}", control_suffix="",
)
ARM_REPORT = Report(
    name="arm",
    parts=(ErrorPart("position", 0, 2, "terminal_error_position_m", "reference_position_error_m", unit="m"),
           ErrorPart("velocity", 2, None, "terminal_error_velocity_mps", "reference_velocity_error_mps",
                     "velocity_error", unit="m/s")),
    error_label="hand position error at T", error_unit="mm", error_scale=1e3, error_format="{:.3f}",
    threshold=POSITION_THRESHOLD_MM, control_unit="N·m", joint_checks=True, plot_info=False,
    figure_set="poses", animation="arm.gif", equal_aspect=True, nominal_vector=False,
    reference_label="hand error", start_key="elbow", claims_suffix="_mm", claims_label="hand error",
    claims_format="{:.3f}", control_suffix=" N m", path_name="hand", output_labels=("X (m)", "Y (m)"),
    body_name="arm", goal_key="joint_goal", state_axes=("$q_1$ (rad)", "$q_2$ (rad)"), paths_title="(a) joint paths",
)


def report_of(cfg) -> Report:
    """The :class:`Report` of an :class:`~minattention.experiments.ExperimentConfig`: the arm's
    for the arm, else the general one."""
    return ARM_REPORT if cfg.system.is_arm else OUTPUT_REPORT


def report_of_dict(cfg: dict) -> Report:
    """The :class:`Report` of a saved ``config.json`` dict (no system table: the arm)."""
    return OUTPUT_REPORT if "system" in cfg else ARM_REPORT
