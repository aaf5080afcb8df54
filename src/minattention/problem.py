"""The minimum attention problem as data: :class:`AttentionProblem`.

Shapes: N particles, T intervals, n states, m controls, p outputs (for the arm p = 4:
hand position and velocity φ(x) = (X, Y, Ẋ, Ẏ)).

The attention functional minimised by :func:`minattention.solve` is (Section IV of the paper)

    η(K, v) = γ ∫ ‖W^{1/2}(φ(x) − φ_f)‖² ρ(x, T) dx                  (terminal)
            + a_x ∫∫ w(x, t) ‖∂u/∂x‖² dx dt                          (state attention)
            + a_t ∫∫ w(x, t) ‖∂u/∂t‖² dx dt                          (time attention)
            [+ ∫∫ ρ(x, t) uᵀ R u dx dt                                 (effort, optional)]

with ``w = ρ`` (``attention_domain="density"``, the default: Brockett's probabilistic weighting,
estimated from the particles) or ``w = 1`` on the state box (``"box"``: the printed
equation, integrated in closed form from the box's moments). See :mod:`minattention.cost` and
``docs/paper-errata-and-choices.md`` ("Over what the attention is integrated") for why the default
differs from the print.

The effort term is not in the paper: it is off by default (``control_weight`` R = 0, the paper's
η) and estimated on the particles as ``Σ_k Δt_k mean_i u_{i,k}ᵀ R u_{i,k}`` over the applied
samples k = 0..T−1 (units of R times u² times s).

**Density target** (``target_density=ψ`` instead of ``goal``): the terminal term is the paper's
eq. (attn_cost) density matching ``γ ∫ (ρ(x, T) − ψ(x))² dx``, estimated from the particles with
their exact characteristic densities (:func:`minattention.terminal_cost.density_matching_terminal`;
docs/paper-errata-and-choices.md#density-target). It is not a sum of squares: solve it with
:class:`~minattention.LBFGS` (the default of :func:`~minattention.solve` for such a problem) or
:class:`~minattention.Descent`.

The problem is a JAX pytree: its arrays (grid, goal, weights, box, particles) are leaves, so a
new goal, γ, weight or particle set reuses the compiled solver; its choices (system, output map,
attention variant, substeps, grid cells) are static. A density target that is itself a pytree
(:class:`~minattention.density.GaussianDensity`, :class:`~minattention.density.SmoothedDelta`,
...) is a leaf too: a new target mean or covariance reuses the compiled solver; any other target
object is static (hashed; a new object compiles again). ``initial_density``, ``num_particles`` and
``seed`` only describe where the particles came from: compiled code never reads them (with a
density target it reads ``log ρ0`` at the particles, evaluated once at construction).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._checks import (as_float_array, check_bound_pair, check_choice, check_positive, check_seed,
                      check_shape, psd_sqrt)
from ._resources import check_run_memory
from .density import StateGrid
from .errors import InputValueError, ShapeError
from .law import check_time_grid
from .simulate import _validate
from .systems import full_state, scaled_terminal_matrix

__all__ = ["AttentionProblem", "ATTENTION_DOMAINS", "TIME_DERIVATIVES", "TIME_STENCILS"]

ATTENTION_DOMAINS = ("density", "box")
TIME_DERIVATIVES = ("total", "partial")
TIME_STENCILS = ("difference", "centred")
#: Accepted ``control_bound_method`` values: how control bounds are honoured.
CONTROL_BOUND_METHODS = ("penalty", "saturation")

# Fields that are leaves of the pytree (arrays; traced under jit), in flattening order.
_LEAVES = ("ts", "goal", "terminal_weight", "terminal_matrix", "state_lower", "state_upper",
           "attention_weight", "state_attention_weight", "time_attention_weight",
           "control_lower", "control_upper", "state_limit_lower", "state_limit_upper", "bound_weight", "bound_tolerance",
           "control_weight", "_control_weight_sqrt", "_terminal_matrix_sqrt", "_target_sq_integral", "_initial_log_density", "_particles")
# The density target ψ: a leaf (subtree) when it is a pytree, else static (see tree_flatten).
_TARGET = "target_density"
#: Draws of the Monte Carlo estimate of ∫ψ² for a target without ``sq_integral()``.
TARGET_SQ_SAMPLES = 1 << 16
# Fields that select the compiled program (hashed).
_STATIC = ("system", "output", "attention_domain", "time_derivative", "time_stencil", "substeps",
           "grid_cells", "control_bound_method", "_bounded", "_effort")
# Provenance of the particles: carried along, never compared (compiled code does not read it).
_PROVENANCE = ("initial_density", "num_particles", "seed")


class _Provenance:
    """Aux data that every instance compares equal on: two problems that differ only in where
    their particles came from share compiled code (the particles themselves are leaves)."""

    __slots__ = ("values",)

    def __init__(self, values: tuple) -> None:
        self.values = values

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _Provenance)

    def __hash__(self) -> int:
        return 0

    def _program_key(self) -> str:
        # the program store's key (minattention._program_store): equal for all, as above
        return "provenance"


class _SystemOutput:
    """The system's own output map, ``system.<name>``, compared by the system's value.

    A bound method compares (and hashes) its object by identity, so two equal arms built apart
    (every case of a sweep) would give problems with different static parts and retrace every
    compiled solver function (measured: ~5 s per sweep case); this compares ``system ==``."""

    __slots__ = ("system", "name", "__weakref__")

    def __init__(self, system, name: str) -> None:
        self.system, self.name = system, name

    def __call__(self, x):
        return getattr(self.system, self.name)(x)

    def __eq__(self, other: object) -> bool:
        return type(other) is _SystemOutput and other.name == self.name and other.system == self.system

    def __hash__(self) -> int:
        return hash((self.name, self.system))

    def __repr__(self) -> str:
        return f"{type(self.system).__name__}.{self.name}"


@jax.tree_util.register_pytree_node_class
@dataclass(frozen=True, eq=False)
class AttentionProblem:
    """A minimum attention problem (see the module docstring for η).

    Args:
        system: a system of the protocol (e.g. :class:`~minattention.TwoLinkArm`).
        ts: time grid [T+1] (s).
        initial_density: ρ0, any density with ``sample(key, num) -> [num, n]`` and
            ``log_pdf(x)`` (e.g. :class:`~minattention.density.SmoothedDelta`).
        goal: φ_f [p], the target output (Section IV's terminal term). Exactly one of ``goal``
            and ``target_density``.
        target_density: ψ, a density on the state space to steer ρ(·, T) to (keyword only):
            anything with ``log_pdf(x [..., n]) -> [...]`` and ``∫ψ²`` from ``sq_integral()``
            (else estimated once from ``TARGET_SQ_SAMPLES`` draws of ``sample(key, num)``),
            e.g. :class:`~minattention.density.GaussianDensity`. The terminal term is then
            ``γ ∫ (ρ(x, T) − ψ(x))² dx`` (1 / state volume; module docstring).
        output: φ, a pure function x [n] -> [p]; default the system's ``output`` method, else
            the full state (the goal is then a state [n]; the rule of
            :func:`~minattention.initialization.resolve_output`). With a density target it is optional
            (kept for reporting only, None when the system has none).
        terminal_weight: γ > 0 (paper: 1e6). It multiplies either terminal term as it is:
            with a density target γ·∫ψ² is the cost of missing ψ entirely.
        terminal_matrix: W [p, p] symmetric positive semi-definite (goal only); default
            ``diag(1 / s²)`` with s [p] the output's scale
            (:func:`~minattention.systems.output_scale`: the system's ``output_scale`` if it has
            one, else half the output's range over the state box), so every output component is
            weighed by its own size (a system whose ``output_scale`` is ones gets the identity).
        state_lower: lower corner of the state box X [n]; default the system's ``state_box``
            (the arm: the paper's [−5,5]² × [−300,300]²); required for a system without one.
        state_upper: upper corner of X [n] (as ``state_lower``).
        grid_cells: cells per dimension of the density grid on X (an int or [n] ints): the
            Monte Carlo density of Algorithm 2 counts particles on it (:attr:`grid`).
        attention_weight: a_x = a_t scale of both attention terms (>= 0; 0 turns attention off).
        state_attention_weight: scale of the state attention (multiplies ``attention_weight``).
        time_attention_weight: scale of the time attention (multiplies ``attention_weight``).
        attention_domain: ``"density"`` (default) or ``"box"`` (as printed).
        time_derivative: ``"total"`` (default) du/dt = K̇x + K f + v̇ along trajectories, or
            ``"partial"`` ∂u/∂t = K̇x + v̇ at fixed x.
        time_stencil: ``"difference"`` (default) integrates ‖du/dt‖² from differences between
            neighbouring grid points (exact for a law linear between grid points), ``"centred"``
            uses the paper's centred stencil, which is blind to grid-to-grid zig-zag.
        num_particles: N >= 1 Monte Carlo particles drawn from ρ0 with ``seed`` (fixed draws:
            common random numbers make η a smooth deterministic function of (K, v)).
        seed: integer seed of the particle draw, 0 <= seed < 2⁶³.
        substeps: RK4 steps per grid interval in every rollout.
        control_lower: lower bounds [m] on each control component u_k = K_k x + v_k (N·m for
            the arm) at every applied grid time k < T and over the whole cloud; a component
            without a bound is −inf; None: no bound.
        control_upper: upper bounds [m] (as ``control_lower``; +inf: none).
        state_limit_lower: lower bounds [n] on chosen state components (joint angles,
            velocities) at the grid times k >= 1, over the whole cloud (−inf: none).
        state_limit_upper: upper bounds [n] (as ``state_limit_lower``; +inf: none).
        bound_weight: w > 0 of the bound penalty ``w Σ_k Δt_k mean_i ‖violation‖²`` added to η
            (the ``bounds`` term; see :mod:`minattention.cost`). The law stays affine: a bound is
            honoured by this smooth penalty on the particles (exact gradient); how closely it
            holds on fresh particles is reported by :func:`minattention.bound_violations`.
        control_bound_method: how the control bounds are honoured: ``"penalty"`` (default) adds
            the smooth penalty above on the commanded u = K x + v (which can still exceed the
            bounds away from the particles); ``"saturation"`` models the plant as
            ``u = sat(K x + v)``: every rollout applies the clipped control (so the applied
            control never leaves the box, on any particle) and the flow's Jacobian, hence the
            density, uses the saturated Jacobian; the attention terms stay those of the law
            (K and the commanded u), and the control penalty is dropped. State limits are
            always penalised. ``"saturation"`` needs control bounds.
        bound_tolerance: a converged solve whose law breaks a bound on N held-out particles
            (fresh draws of ρ0 with seed + 1) by more than ``bound_tolerance`` times that
            bound's magnitude (max(|lower|, |upper|); the tolerance is printed in the bound's
            units) ends with :attr:`~minattention.Status.BOUNDS_NOT_MET` instead of
            ``CONVERGED``; default 0.01 (1 % of the bound). A penalty leaves a small violation by
            design, and the cloud's tails beyond the solve's own particles are what a user meets.
    """

    system: Any
    ts: Float[Array, "T+1"]
    initial_density: Any
    goal: Float[Array, "p"] | None = None
    output: Callable | None = None
    terminal_weight: float = 1e6
    terminal_matrix: Any = None
    state_lower: Any = None
    state_upper: Any = None
    grid_cells: Any = 256
    attention_weight: float = 1.0
    state_attention_weight: float = 1.0
    time_attention_weight: float = 1.0
    attention_domain: str = "density"
    time_derivative: str = "total"
    time_stencil: str = "difference"
    num_particles: int = 256
    seed: int = 0
    substeps: int = 1
    control_lower: Any = None
    control_upper: Any = None
    state_limit_lower: Any = None
    state_limit_upper: Any = None
    bound_weight: float = 1e6
    control_bound_method: str = "penalty"
    bound_tolerance: float = 0.01
    _particles: Any = field(default=None, repr=False)
    _bounded: Any = field(default=(False, False), init=False, repr=False)
    target_density: Any = field(default=None, kw_only=True)
    control_weight: Any = field(default=0.0, kw_only=True)
    _control_weight_sqrt: Any = field(default=None, init=False, repr=False)
    _effort: Any = field(default=False, init=False, repr=False)
    _terminal_matrix_sqrt: Any = field(default=None, init=False, repr=False)
    _target_sq_integral: Any = field(default=None, init=False, repr=False)
    _initial_log_density: Any = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)
        _validate(self.system)
        n = self.system.state_dim
        set_("ts", check_time_grid(self.ts))
        for attr in ("sample", "log_pdf"):
            if not hasattr(self.initial_density, attr):
                raise TypeError(
                    f"initial_density must provide sample(key, num) and log_pdf(x); "
                    f"{type(self.initial_density).__name__} lacks {attr!r}"
                )
        target = self.target_density
        if (self.goal is None) == (target is None):
            raise InputValueError(
                "pass exactly one of goal (the target output phi_f, [p]) and target_density (a density "
                f"psi with log_pdf(x) to match rho(x, T) to); got {'both' if target is not None else 'neither'}"
            )
        output = self.output
        if output is None:
            # the rule of minattention.initialization.resolve_output: the system's output, else the state
            output = _SystemOutput(self.system, "output") if getattr(self.system, "output", None) else None
            if output is None and target is None:

                output = full_state  # no output map: the goal is a state [n]
        set_("output", output)
        lower, upper = self._box()  # before the goal: the default terminal matrix reads it
        set_("state_lower", lower)
        set_("state_upper", upper)
        if target is None:
            self._check_goal(output, n)
        else:
            if self.terminal_matrix is not None:
                raise InputValueError(
                    "terminal_matrix weights the output error of a goal; with target_density it has no "
                    "meaning: leave it out (the density term is gamma * integral (rho_T - psi)^2 dx)"
                )
            set_("_terminal_matrix_sqrt", None)
            set_("terminal_weight", check_positive(self.terminal_weight, "terminal_weight (gamma)"))
            _check_target(target, n)
        cells = np.broadcast_to(np.asarray(self.grid_cells), (n,)) if np.ndim(self.grid_cells) == 0 else np.asarray(self.grid_cells)
        if cells.shape != (n,) or not all(isinstance(c, (int, np.integer)) and not isinstance(c, bool) and c >= 1 for c in cells.tolist()):
            raise InputValueError(f"grid_cells must be an integer >= 1 or [n] = [{n}] such integers, got {self.grid_cells!r}")
        set_("grid_cells", tuple(int(c) for c in cells))
        for name in ("attention_weight", "state_attention_weight", "time_attention_weight"):
            set_(name, check_positive(getattr(self, name), name, minimum=0.0))
        check_choice(self.attention_domain, "attention_domain", ATTENTION_DOMAINS)
        check_choice(self.time_derivative, "time_derivative", TIME_DERIVATIVES)
        check_choice(self.time_stencil, "time_stencil", TIME_STENCILS)
        set_("num_particles", check_positive(self.num_particles, "num_particles", integer=True))
        set_("seed", check_seed(self.seed))
        set_("substeps", check_positive(self.substeps, "substeps", integer=True))
        self._check_bounds(set_)
        weight, weight_sqrt = _check_control_weight(self.control_weight, self.control_dim)
        set_("control_weight", jnp.asarray(weight))
        set_("_control_weight_sqrt", jnp.asarray(weight_sqrt))
        set_("_effort", bool(np.any(weight != 0)))
        # refuse sizes whose solve cannot fit in memory, before drawing anything (minattention._resources)
        check_run_memory(self.num_particles, int(self.ts.shape[0]) - 1, n, self.control_dim, substeps=self.substeps,
                         keys=("num_particles", "intervals (len(ts) - 1)"))
        if self._particles is None:
            set_("_particles", self._draw_particles())
        else:
            check_shape(self._particles, "particles", (self.num_particles, n))
        if target is not None:
            set_("_target_sq_integral", _target_sq_integral(target, n, self.particles))
            set_("_initial_log_density", _initial_log_density(self.initial_density, self.particles))

    def _box(self):
        """The validated state box (lower [n], upper [n]): the given one, else the system's
        (called once, by ``__post_init__``)."""
        n = self.system.state_dim
        lower, upper = self.state_lower, self.state_upper
        if lower is None or upper is None:
            box = getattr(self.system, "state_box", None)
            if box is None:
                raise InputValueError(
                    f"{type(self.system).__name__} has no state_box: pass state_lower and state_upper "
                    f"(the state box X, [n] = [{n}] each)"
                )
            lower = box[0] if lower is None else lower
            upper = box[1] if upper is None else upper
        lower = as_float_array(lower, "state_lower", (n,))
        upper = as_float_array(upper, "state_upper", (n,))
        if np.any(np.asarray(upper) <= np.asarray(lower)):
            raise InputValueError(
                f"state box is empty or inverted: state_lower = {np.asarray(lower).tolist()}, "
                f"state_upper = {np.asarray(upper).tolist()}; need lower < upper in every dimension"
            )
        return lower, upper

    def _check_goal(self, output, n: int) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)
        out = jax.eval_shape(output, jax.ShapeDtypeStruct((n,), jnp.float64))
        if len(out.shape) != 1:
            raise ShapeError(f"output(x) must return a vector [p], got shape {out.shape}")
        p = out.shape[0]
        set_("goal", as_float_array(self.goal, "goal", (p,)))
        set_("terminal_weight", check_positive(self.terminal_weight, "terminal_weight (gamma)"))
        if self.terminal_matrix is None:  # the default fits the system: diag(1/s²), s the output's scale

            W = jnp.asarray(scaled_terminal_matrix(self.system, output, self.state_lower, self.state_upper))
        else:
            W = as_float_array(self.terminal_matrix, "terminal_matrix", (p, p))
        Wn = np.asarray(W)
        if not np.allclose(Wn, Wn.T) or np.min(np.linalg.eigvalsh(Wn)) < -1e-12:
            raise InputValueError("terminal_matrix must be symmetric positive semi-definite")
        set_("terminal_matrix", W)
        set_("_terminal_matrix_sqrt", jnp.asarray(psd_sqrt(Wn)))

    def _check_bounds(self, set_) -> None:
        """Validate the control and state bounds; absent ones become ±inf arrays."""

        m, n = self.control_dim, self.state_dim
        cl, cu = check_bound_pair(self.control_lower, self.control_upper, m, "control_lower", "control_upper", "m")
        sl, su = check_bound_pair(self.state_limit_lower, self.state_limit_upper, n, "state_limit_lower",
                                  "state_limit_upper", "n")
        set_("control_lower", cl)
        set_("control_upper", cu)
        set_("state_limit_lower", sl)
        set_("state_limit_upper", su)
        set_("bound_weight", check_positive(self.bound_weight, "bound_weight"))
        set_("bound_tolerance", check_positive(self.bound_tolerance, "bound_tolerance"))
        bounded = lambda lo, hi: bool(np.any(np.isfinite(np.asarray(lo))) or np.any(np.isfinite(np.asarray(hi))))
        set_("_bounded", (bounded(cl, cu), bounded(sl, su)))
        check_choice(self.control_bound_method, "control_bound_method", CONTROL_BOUND_METHODS)
        if self.control_bound_method == "saturation" and not self._bounded[0]:
            raise InputValueError(
                "control_bound_method='saturation' needs finite control bounds (control_lower/control_upper); "
                "give them, or use the default 'penalty'"
            )

    @property
    def has_control_bounds(self) -> bool:
        return self._bounded[0]

    @property
    def has_state_bounds(self) -> bool:
        return self._bounded[1]

    @property
    def has_bounds(self) -> bool:
        """Whether any control or state component is bounded."""
        return self._bounded[0] or self._bounded[1]

    @property
    def saturates(self) -> bool:
        """Whether the plant saturates its controls (``control_bound_method="saturation"``)."""
        return self.control_bound_method == "saturation"

    @property
    def has_control_penalty(self) -> bool:
        """Whether η carries the control-bound penalty (bounded, not saturated)."""
        return self._bounded[0] and not self.saturates

    @property
    def has_effort(self) -> bool:
        """Whether η carries the effort term (a nonzero ``control_weight``; static)."""
        return self._effort

    @property
    def control_weight_sqrt(self) -> Float[Array, "m m"]:
        """The symmetric square root R^{1/2} [m, m] of ``control_weight``."""
        return self._control_weight_sqrt

    @property
    def control_limits(self) -> tuple[jax.Array, jax.Array] | None:
        """``(lower [m], upper [m])`` of a saturated plant (for :func:`~minattention.rollout`'s
        ``control_limits``), else None."""
        return (self.control_lower, self.control_upper) if self.saturates else None

    def _draw_particles(self) -> jax.Array:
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
        return x0s

    # -- pytree
    def tree_flatten(self):
        target = self.target_density
        # a pytree target (GaussianDensity, ...) is a child: its arrays are traced, so a new mean
        # or covariance reuses the compiled code; any other target object is static (hashed).
        traced = target if _is_pytree(target) else None
        leaves = tuple(getattr(self, k) for k in _LEAVES) + (traced,)
        static = tuple(getattr(self, k) for k in _STATIC) + (None if traced is not None else target,)
        aux = (static, _Provenance(tuple(getattr(self, k) for k in _PROVENANCE)))
        return leaves, aux

    @classmethod
    def tree_unflatten(cls, aux, leaves) -> "AttentionProblem":
        obj = object.__new__(cls)  # no validation: leaves may be tracers
        for k, v in zip(_LEAVES, leaves):
            object.__setattr__(obj, k, v)
        for k, v in zip(_STATIC, aux[0]):
            object.__setattr__(obj, k, v)
        for k, v in zip(_PROVENANCE, aux[1].values):
            object.__setattr__(obj, k, v)
        traced, static = leaves[len(_LEAVES)], aux[0][len(_STATIC)]
        object.__setattr__(obj, _TARGET, traced if traced is not None else static)
        return obj

    # -- derived
    @property
    def state_dim(self) -> int:
        return int(self.system.state_dim)

    @property
    def control_dim(self) -> int:
        return int(self.system.control_dim)

    @property
    def has_target_density(self) -> bool:
        """Whether the terminal term matches a density ψ (``target_density``) rather than a goal."""
        return self.target_density is not None

    @property
    def target_sq_integral(self):
        """``∫ψ² dx`` of the density target (None without one): from ``sq_integral()``, else a
        Monte Carlo estimate from ``TARGET_SQ_SAMPLES`` draws of ψ (fixed key 0)."""
        return self._target_sq_integral

    @property
    def initial_log_density(self):
        """``log ρ0`` [N] at the particles (density targets only; None otherwise)."""
        return self._initial_log_density

    @property
    def particles(self) -> Float[Array, "N n"]:
        """The N initial states [N, n] drawn from ρ0 with ``seed`` (drawn once, at construction)."""
        return self._particles

    @property
    def terminal_matrix_sqrt(self) -> Float[Array, "p p"]:
        """The symmetric square root W^{1/2} [p, p] of ``terminal_matrix``."""
        return self._terminal_matrix_sqrt

    @property
    def state_attention_scale(self):
        """a_x = attention_weight · state_attention_weight."""
        return self.attention_weight * self.state_attention_weight

    @property
    def time_attention_scale(self):
        """a_t = attention_weight · time_attention_weight."""
        return self.attention_weight * self.time_attention_weight

    @property
    def grid(self):
        """The :class:`~minattention.density.StateGrid` on the state box with ``grid_cells``."""

        return StateGrid(np.asarray(self.state_lower), np.asarray(self.state_upper), self.grid_cells)

    def with_particles(self, x0s: Any) -> "AttentionProblem":
        """The same problem on other initial states ``x0s`` [N', n] (e.g. fresh particles to judge
        a law out of sample); shares the compiled code of this problem."""
        x0s = jnp.asarray(x0s, jnp.float64)
        check_shape(x0s, "x0s", (None, self.state_dim))
        leaves, aux = self.tree_flatten()
        values = dict(zip(_PROVENANCE, aux[1].values), num_particles=int(x0s.shape[0]))
        aux = (aux[0], _Provenance(tuple(values[k] for k in _PROVENANCE)))
        new = dict(zip(_LEAVES, leaves[: len(_LEAVES)]), _particles=x0s)
        if self.has_target_density:
            new["_initial_log_density"] = _initial_log_density(self.initial_density, x0s)
        return self.tree_unflatten(aux, tuple(new[k] for k in _LEAVES) + leaves[len(_LEAVES):])

    def replace(self, **changes: Any) -> "AttentionProblem":
        """A copy with some fields changed (re-validated; the particles are drawn again only when
        ρ0, N, the seed or the state box change)."""
        kwargs = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.init}
        kwargs.update(changes)
        if changes.get("target_density") is not None and "terminal_matrix" not in changes:
            kwargs["terminal_matrix"] = None  # a goal's output weight: no meaning for a density target
        if any(k in changes for k in ("initial_density", "num_particles", "seed", "state_lower", "state_upper", "system")):
            kwargs["_particles"] = None
        return AttentionProblem(**kwargs)


def _check_control_weight(value: Any, m: int) -> tuple[np.ndarray, np.ndarray]:
    """(R [m, m], R^{1/2} [m, m]) of ``control_weight``: a number r >= 0 (R = r·I) or a symmetric
    positive semi-definite [m, m] matrix; else one clear error naming the value."""
    accepted = (f"a number >= 0 (R = r*I) or a symmetric positive semi-definite [m, m] = [{m}, {m}] matrix")
    try:
        R = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        R = None
    ok = R is not None and np.all(np.isfinite(R)) and (R.shape == () or R.shape == (m, m))
    if ok and R.shape == ():
        ok = bool(R >= 0)
        R = float(R) * np.eye(m) if ok else R
    elif ok:
        scale = max(1.0, float(np.abs(R).max()))
        ok = bool(np.allclose(R, R.T, rtol=0, atol=1e-12 * scale) and np.min(np.linalg.eigvalsh(R)) >= -1e-12 * scale)
    if not ok:
        shown = R.tolist() if R is not None else value
        raise InputValueError(f"control_weight must be {accepted}; got {shown!r}")
    R = (R + R.T) / 2
    return R, psd_sqrt(R)


def _is_pytree(obj: Any) -> bool:
    return obj is not None and not jax.tree_util.all_leaves([obj])


def _check_target(target: Any, n: int) -> None:
    """A clear error unless ``target`` is a density ψ on the n-dimensional state space."""
    if not callable(getattr(target, "log_pdf", None)):
        raise TypeError(
            f"target_density must provide log_pdf(x [..., n]) -> [...] (e.g. GaussianDensity); "
            f"{type(target).__name__} lacks 'log_pdf'"
        )
    dim = getattr(target, "state_dim", n)
    if dim != n:
        raise ShapeError(f"target_density has n = {dim} states but the system has n = {n}")
    if not _is_pytree(target):
        try:
            hash(target)
        except TypeError:
            raise TypeError(
                f"target_density {type(target).__name__} is neither a JAX pytree nor hashable; "
                "register it as a pytree or make it hashable (it is a static argument of compiled code)"
            ) from None


def _target_sq_integral(target: Any, n: int, particles: jax.Array) -> jax.Array:
    """∫ψ² (a float64 scalar array), after checking log_pdf's shape at the particles."""
    values = jnp.asarray(target.log_pdf(particles))
    if values.shape != particles.shape[:1]:
        raise ShapeError(
            f"target_density.log_pdf(x [N, {n}]) must return [N] = [{particles.shape[0]}], got shape {tuple(values.shape)}"
        )
    try:
        sq = target.sq_integral()
    except (AttributeError, NotImplementedError):
        if not callable(getattr(target, "sample", None)):
            raise TypeError(
                f"target_density {type(target).__name__} has neither sq_integral() nor sample(key, num): "
                "∫psi² is needed for the value of the density term; provide one of them"
            ) from None
        draws = jnp.asarray(target.sample(jax.random.PRNGKey(0), TARGET_SQ_SAMPLES), jnp.float64)
        check_shape(draws, "target_density.sample(key, num)", (TARGET_SQ_SAMPLES, n))
        sq = jnp.mean(jnp.exp(target.log_pdf(draws)))  # ∫ψ² = E_ψ[ψ(X)]
    sq = jnp.asarray(sq, jnp.float64)
    if sq.shape != () or not bool(jnp.isfinite(sq)) or float(sq) <= 0:
        raise InputValueError(f"target_density's ∫psi² must be a finite number > 0, got {np.asarray(sq)!r}")
    return sq


def _initial_log_density(initial_density: Any, x0s: jax.Array) -> jax.Array:
    """log ρ0 [N] at the initial states (constant in the law: evaluated once, outside jit)."""
    values = jnp.asarray(initial_density.log_pdf(x0s), jnp.float64)
    check_shape(values, "initial_density.log_pdf(x0s)", (x0s.shape[0],))
    return values
