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
``docs/paper-errata-and-choices.md`` ("Over what the attention is integrated") for why the default
differs from the print.

The problem is a JAX pytree: its arrays (grid, goal, weights, box, particles) are leaves, so a
new goal, γ, weight or particle set reuses the compiled solver; its choices (system, output map,
attention variant, substeps, grid cells) are static. ``initial_density``, ``num_particles`` and
``seed`` only describe where the particles came from: compiled code never reads them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._checks import as_float_array, check_choice, check_positive, check_seed, check_shape
from ._resources import check_run_memory
from .errors import InputValueError, ShapeError
from .law import check_time_grid
from .systems import validate_system

__all__ = ["AttentionProblem", "ATTENTION_DOMAINS", "TIME_DERIVATIVES", "TIME_STENCILS"]

ATTENTION_DOMAINS = ("density", "box")
TIME_DERIVATIVES = ("total", "partial")
TIME_STENCILS = ("difference", "centred")

# Fields that are leaves of the pytree (arrays; traced under jit), in flattening order.
_LEAVES = ("ts", "goal", "terminal_weight", "terminal_matrix", "state_lower", "state_upper",
           "attention_weight", "state_attention_weight", "time_attention_weight",
           "_terminal_matrix_sqrt", "_particles")
# Fields that select the compiled program (hashed).
_STATIC = ("system", "output", "attention_domain", "time_derivative", "time_stencil", "substeps",
           "grid_cells")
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


@jax.tree_util.register_pytree_node_class
@dataclass(frozen=True, eq=False)
class AttentionProblem:
    """A minimum attention problem (see the module docstring for η).

    Args:
        system: a system of the protocol (e.g. :class:`~minattention.TwoLinkArm`).
        ts: time grid [T+1] (s).
        initial_density: ρ0, any density with ``sample(key, num) -> [num, n]`` and
            ``log_pdf(x)`` (e.g. :class:`~minattention.density.SmoothedDelta`).
        goal: φ_f [p], the target output.
        output: φ, a pure function x [n] -> [p]; default the system's ``output`` method, else
            its ``end_effector`` (the arm's hand state).
        terminal_weight: γ > 0 (paper: 1e6).
        terminal_matrix: W [p, p] symmetric positive semi-definite; default identity.
        state_lower, state_upper: the state box X [n]; default the system's ``state_box``
            (the arm: the paper's [−5,5]² × [−300,300]²); required for a system without one.
        grid_cells: cells per dimension of the density grid on X (an int or [n] ints): the
            Monte Carlo density of Algorithm 2 counts particles on it (:attr:`grid`).
        attention_weight: a_x = a_t scale of both attention terms (>= 0; 0 turns attention off).
        state_attention_weight, time_attention_weight: separate scales (multiply
            ``attention_weight``).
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
    """

    system: Any
    ts: Float[Array, "T+1"]
    initial_density: Any
    goal: Float[Array, "p"]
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
    _particles: Any = field(default=None, repr=False)
    _terminal_matrix_sqrt: Any = field(default=None, init=False, repr=False)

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
            output = getattr(self.system, "output", None) or getattr(self.system, "end_effector", None)
            if output is None:
                raise TypeError(
                    f"{type(self.system).__name__} has no output(x) method; pass output=φ, a function "
                    "x [n] -> [p] on which the goal is set"
                )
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
        eigval, eigvec = np.linalg.eigh(Wn)
        set_("_terminal_matrix_sqrt", jnp.asarray((eigvec * np.sqrt(np.clip(eigval, 0.0, None))) @ eigvec.T))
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
        set_("state_lower", lower)
        set_("state_upper", upper)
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
        # refuse sizes whose solve cannot fit in memory, before drawing anything (minattention._resources)
        check_run_memory(self.num_particles, int(self.ts.shape[0]) - 1, n, self.control_dim, substeps=self.substeps,
                         keys=("num_particles", "intervals (len(ts) - 1)"))
        if self._particles is None:
            set_("_particles", self._draw_particles())
        else:
            check_shape(self._particles, "particles", (self.num_particles, n))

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
        leaves = tuple(getattr(self, k) for k in _LEAVES)
        aux = (tuple(getattr(self, k) for k in _STATIC), _Provenance(tuple(getattr(self, k) for k in _PROVENANCE)))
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
        return obj

    # -- derived
    @property
    def state_dim(self) -> int:
        return int(self.system.state_dim)

    @property
    def control_dim(self) -> int:
        return int(self.system.control_dim)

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
        from .density import StateGrid

        return StateGrid(np.asarray(self.state_lower), np.asarray(self.state_upper), self.grid_cells)

    def with_particles(self, x0s: Any) -> "AttentionProblem":
        """The same problem on other initial states ``x0s`` [N', n] (e.g. fresh particles to judge
        a law out of sample); shares the compiled code of this problem."""
        x0s = jnp.asarray(x0s, jnp.float64)
        check_shape(x0s, "x0s", (None, self.state_dim))
        leaves, aux = self.tree_flatten()
        values = dict(zip(_PROVENANCE, aux[1].values), num_particles=int(x0s.shape[0]))
        aux = (aux[0], _Provenance(tuple(values[k] for k in _PROVENANCE)))
        return self.tree_unflatten(aux, leaves[:-1] + (x0s,))

    def replace(self, **changes: Any) -> "AttentionProblem":
        """A copy with some fields changed (re-validated; the particles are drawn again only when
        ρ0, N, the seed or the state box change)."""
        kwargs = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.init}
        kwargs.update(changes)
        if any(k in changes for k in ("initial_density", "num_particles", "seed", "state_lower", "state_upper", "system")):
            kwargs["_particles"] = None
        return AttentionProblem(**kwargs)
