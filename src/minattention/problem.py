"""The minimum attention problem as data: :class:`AttentionProblem`.

Shapes: N particles, T intervals, n states, m controls, p outputs (for the arm p = 4:
hand position and velocity φ(x) = (X, Y, Ẋ, Ẏ)).

The attention functional minimised by :func:`minattention.solve` is (Section IV of the paper)

    η(K, v) = γ ∫ ‖W^{1/2}(φ(x) − φ_f)‖² ρ(x, T) dx                  (terminal)
            + a_x ∫∫ w(x, t) ‖∂u/∂x‖² dx dt                          (state attention)
            + a_t ∫∫ w(x, t) ‖∂u/∂t‖² dx dt                          (time attention)

with ``w = ρ`` (``attention_domain="density"``, the default: Brockett's probabilistic weighting,
estimated from the particles) or ``w = 1`` on the state box (``"box"``: the printed
equation, integrated in closed form from the box's moments). See :mod:`minattention.cost` and
NOTES.md "Over what the attention is integrated" for why the default differs from the print.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from ._checks import as_float_array, check_choice, check_positive, check_shape
from .errors import InputValueError, ShapeError
from .law import check_time_grid
from .systems import validate_system

__all__ = ["AttentionProblem", "ATTENTION_DOMAINS", "TIME_DERIVATIVES", "TIME_STENCILS"]

ATTENTION_DOMAINS = ("density", "box")
TIME_DERIVATIVES = ("total", "partial")
TIME_STENCILS = ("difference", "centred")


@dataclass(frozen=True, eq=False)
class AttentionProblem:
    """A minimum attention problem (see the module docstring for η).

    Args:
        system: a system of the protocol (e.g. :class:`~minattention.TwoLinkArm`).
        ts: time grid [T+1] (s).
        initial_density: ρ0, any density with ``sample(key, num) -> [num, n]`` and
            ``log_pdf(x)`` (e.g. :class:`~minattention.density.SmoothedDelta`).
        goal: φ_f [p], the target output.
        output: φ, a pure function x [n] -> [p]; default ``system.end_effector``.
        terminal_weight: γ > 0 (paper: 1e6).
        terminal_matrix: W [p, p] symmetric positive semi-definite; default identity.
        state_lower, state_upper: the state box X [n] (paper: [−5,5]² × [−300,300]²).
        attention_weight: a_x = a_t scale of both attention terms (>= 0; 0 turns attention off).
        state_attention_weight, time_attention_weight: separate scales (multiply
            ``attention_weight``).
        attention_domain: ``"density"`` (default) or ``"box"`` (as printed).
        time_derivative: ``"total"`` (default) du/dt = K̇x + K f + v̇ along trajectories, or
            ``"partial"`` ∂u/∂t = K̇x + v̇ at fixed x.
        time_stencil: ``"difference"`` (default) integrates ‖du/dt‖² from differences between
            neighbouring grid points (exact for a law linear between grid points), ``"centred"``
            uses the paper's centred stencil, which is blind to grid-to-grid zig-zag (NOTES.md).
        num_particles: N >= 1 Monte Carlo particles drawn from ρ0 with ``seed`` (fixed draws:
            common random numbers make η a smooth deterministic function of (K, v)).
        seed: integer seed of the particle draw.
        substeps: RK4 steps per grid interval in every rollout.
    """

    system: Any
    ts: Any
    initial_density: Any
    goal: Any
    output: Callable | None = None
    terminal_weight: float = 1e6
    terminal_matrix: Any = None
    state_lower: Any = None
    state_upper: Any = None
    attention_weight: float = 1.0
    state_attention_weight: float = 1.0
    time_attention_weight: float = 1.0
    attention_domain: str = "density"
    time_derivative: str = "total"
    time_stencil: str = "difference"
    num_particles: int = 256
    seed: int = 0
    substeps: int = 1
    _particles: Any = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)
        validate_system(self.system)
        n = self.system.state_dim
        set_("ts", check_time_grid(self.ts))
        for attr in ("sample", "log_pdf"):
            if not hasattr(self.initial_density, attr):
                raise TypeError(
                    f"initial_density must provide sample(key, num) and log_pdf(x); "
                    f"{type(self.initial_density).__name__} lacks {attr!r}"
                )
        output = self.output
        if output is None:
            if not hasattr(self.system, "end_effector"):
                raise TypeError(
                    f"{type(self.system).__name__} has no end_effector; pass output=φ, a function "
                    "x [n] -> [p] on which the goal is set"
                )
            output = self.system.end_effector
        set_("output", output)
        out = jax.eval_shape(output, jax.ShapeDtypeStruct((n,), jnp.float64))
        if len(out.shape) != 1:
            raise ShapeError(f"output(x) must return a vector [p], got shape {out.shape}")
        p = out.shape[0]
        set_("goal", as_float_array(self.goal, "goal", (p,)))
        set_("terminal_weight", check_positive(self.terminal_weight, "terminal_weight (gamma)"))
        W = jnp.eye(p) if self.terminal_matrix is None else as_float_array(self.terminal_matrix, "terminal_matrix", (p, p))
        Wn = np.asarray(W)
        if not np.allclose(Wn, Wn.T) or np.min(np.linalg.eigvalsh(Wn)) < -1e-12:
            raise InputValueError("terminal_matrix must be symmetric positive semi-definite")
        set_("terminal_matrix", W)
        lower = jnp.array([-5.0, -5.0, -300.0, -300.0]) if self.state_lower is None and n == 4 else self.state_lower
        upper = jnp.array([5.0, 5.0, 300.0, 300.0]) if self.state_upper is None and n == 4 else self.state_upper
        if lower is None or upper is None:
            raise InputValueError(f"state_lower and state_upper (the state box, [n] = [{n}] each) are required for n = {n}")
        lower = as_float_array(lower, "state_lower", (n,))
        upper = as_float_array(upper, "state_upper", (n,))
        if np.any(np.asarray(upper) <= np.asarray(lower)):
            raise InputValueError(
                f"state box is empty or inverted: state_lower = {np.asarray(lower).tolist()}, "
                f"state_upper = {np.asarray(upper).tolist()}; need lower < upper in every dimension"
            )
        set_("state_lower", lower)
        set_("state_upper", upper)
        for name in ("attention_weight", "state_attention_weight", "time_attention_weight"):
            set_(name, check_positive(getattr(self, name), name, minimum=0.0))
        check_choice(self.attention_domain, "attention_domain", ATTENTION_DOMAINS)
        check_choice(self.time_derivative, "time_derivative", TIME_DERIVATIVES)
        check_choice(self.time_stencil, "time_stencil", TIME_STENCILS)
        set_("num_particles", check_positive(self.num_particles, "num_particles", integer=True))
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
            raise InputValueError(f"seed must be an integer, got {self.seed!r}")
        set_("substeps", check_positive(self.substeps, "substeps", integer=True))

    @property
    def state_dim(self) -> int:
        return int(self.system.state_dim)

    @property
    def control_dim(self) -> int:
        return int(self.system.control_dim)

    @property
    def particles(self) -> jax.Array:
        """The N initial states [N, n] drawn from ρ0 with ``seed`` (drawn once, then cached)."""
        if self._particles is None:
            key = jax.random.PRNGKey(int(self.seed))
            x0s = jnp.asarray(self.initial_density.sample(key, self.num_particles), jnp.float64)
            check_shape(x0s, "initial_density.sample(key, N)", (self.num_particles, self.state_dim))
            lo, hi = np.asarray(self.state_lower), np.asarray(self.state_upper)
            xs = np.asarray(x0s)
            outside = int(np.sum(np.any((xs < lo) | (xs > hi), axis=1)))
            if outside:
                raise InputValueError(
                    f"{outside} of {self.num_particles} initial particles lie outside the state box "
                    f"[{lo.tolist()}, {hi.tolist()}]; move x_init inside the box or enlarge it"
                )
            object.__setattr__(self, "_particles", x0s)
        return self._particles

    def replace(self, **changes: Any) -> "AttentionProblem":
        """A copy with some fields changed (re-validated; particles redrawn)."""
        import dataclasses

        kwargs = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.init}
        kwargs.update(changes)
        return AttentionProblem(**kwargs)
