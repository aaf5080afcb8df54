"""Why a solve stopped: :class:`Status`, and the exception an interrupted solve raises."""

from __future__ import annotations

import enum

__all__ = ["Status", "SolveInterrupted"]


class Status(enum.Enum):
    """The outcome of :func:`~minattention.solve` (``Solution.result``).

    Each member's :attr:`message` says what happened and what to do about it; ``Solution.detail``
    adds the numbers (the last relative change of η, the damping or step of a failed search).
    """

    CONVERGED = (
        "converged: the relative change of eta fell to the tolerance on a step that was not cut "
        "short by damping or step halving"
    )
    GRADIENT_ZERO = "converged: the gradient of eta is exactly zero (nothing left to improve)"
    STALLED = (
        "stalled: eta changed by less than the tolerance only because every step was cut short "
        "(Gauss-Newton damping far above its start, or a line search halving many times) while the "
        "local model still predicts a decrease: not a minimum. The law is the best found; try more "
        "spline coefficients (spline_basis='auto' or larger), another solver (LBFGS()), a start "
        "closer to the goal, or check the dynamics for non-smooth terms"
    )
    MAX_ITERATIONS = (
        "stopped at max_iterations before the stopping rule held: raise max_iterations, loosen "
        "the tolerance, or resume from the checkpoint"
    )
    LINE_SEARCH_FAILED = (
        "no trial step decreased eta: the law is at a (local) minimum to rounding, or the "
        "direction does not descend (Algorithm 1's printed update); try another solver, a smaller "
        "step_size or a larger max_halvings"
    )
    NONFINITE = (
        "every trial step gave a non-finite eta (particles blow up along the direction): lower "
        "the step_size, check the dynamics, or start from a law that keeps the cloud bounded"
    )
    BOUNDS_NOT_MET = (
        "the stopping rule held but the law still breaks the bounds on held-out particles by more "
        "than bound_tolerance (a fraction of each bound's magnitude): the bounds may not be reachable with this goal in this horizon; "
        "widen the bounds, lengthen the horizon, move the goal, raise bound_weight, or use "
        "control_bound_method='saturation'"
    )
    TARGET_MISSED = (
        "the stopping rule held but the cloud at T barely overlaps the target density psi (on "
        "held-out particles the overlap integral rho_T psi is below a tenth of the integral of "
        "psi^2): the least-squares match has almost no gradient towards psi there and the solver spread the "
        "cloud instead; start from a law that heads for psi's mean (a configuration's initial law "
        "does), lengthen the horizon, or widen psi"
    )
    INTERRUPTED = (
        "interrupted by SIGINT/SIGTERM; the checkpoint (if one was asked for) holds the last "
        "consistent state: solve again with resume= to continue"
    )

    @property
    def message(self) -> str:
        return self.value

    @property
    def converged(self) -> bool:
        """True for the members that mean the stopping rule held."""
        return self in (Status.CONVERGED, Status.GRADIENT_ZERO)


class SolveInterrupted(KeyboardInterrupt):
    """A solve stopped by a signal. ``signal`` is ``"SIGINT"`` or ``"SIGTERM"``;
    ``checkpoint`` the path of the checkpoint written before stopping (None if none was
    written: no checkpoint was asked for, or a second signal stopped it at once)."""

    def __init__(self, signal: str, checkpoint: str | None = None, second: bool = False) -> None:
        self.signal = signal
        self.checkpoint = checkpoint
        self.second = second
        self.status = Status.INTERRUPTED
        where = f"; checkpoint {checkpoint} written" if checkpoint else "; no checkpoint written"
        super().__init__(f"interrupted by {signal}{' (second signal)' if second else ''}{where}")

    @property
    def exit_code(self) -> int:
        """The shell's convention: 128 + the signal number (130 SIGINT, 143 SIGTERM)."""
        return 143 if self.signal == "SIGTERM" else 130
