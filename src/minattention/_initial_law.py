"""The initial law (K0, v0) for any system of the protocol: iLQR to the goal, then TV-LQR.

Problem contract
----------------
Shapes: ``T`` intervals on ``ts`` [T+1] (s, required: there is no default horizon for a general
system); ``n`` states, ``m`` controls, ``p`` outputs. The output φ: x [n] → [p] is ``output``,
else the system's own ``output(x)`` method, else the full state (then the goal is a state).

1. *Reference motion*: :func:`~minattention.ilqr` minimises
   ``(φ(x_T) − φ_f)ᵀ W (φ(x_T) − φ_f) + Σ Δt_k u_kᵀ R u_k`` with ``W = terminal_weight``
   (default ``10⁶ diag(1/s²)``, the paper's γ on each output component's own scale s: see
   :func:`general_initial_law`) and ``R = control_weight`` (default I).
2. *Initial law*: :func:`~minattention.tvlqr` around (x*, u*) with ``R`` and
   ``P_f = J_φᵀ W J_φ`` (``"output"``, the default: the iLQR terminal cost's Hessian at x*_T,
   i.e. the same terminal cost as the attention problem's γ‖φ − φ_f‖², pulled back to the state
   through ``J_φ = ∂φ/∂x`` at x*_T) or a matrix [n, n]. Measured on the same tasks (500
   particles of a cosine smoothed delta, half-width 4 cells of the state box / 64; terminal
   error ‖x_T − φ_f‖ mean / max under the TV-LQR law; W = 10⁶ I, the default before the scaled
   one), against P_f scaled down (which ``cloud=`` now does by itself, :func:`general_initial_law`):

   =================  =================  =================  =================
   task               P_f = J_φᵀWJ_φ      × 1e-3             × 1e-6
   =================  =================  =================  =================
   double integrator  2.2e-6 / 5.6e-6    1.0e-3 / 3.4e-3    0.30 / 0.90
   pendulum           3.0e-5 / 3.5e-5    2.5e-3 / 1.2e-2    0.15 / 0.79
   cart-pole          4.8e-4 / 2.2e-3    1.7e-2 / 6.3e-2    0.80 / 2.9
   unicycle           5.1e-4 / 9.1e-3    2.0e-3 / 2.1e-2    0.19 / 0.52
   planar quadrotor   0.14 / 25          9.4e-3 / 0.19      0.13 / 1.3
   =================  =================  =================  =================

   The consistent weight is best but for the quadrotor, where this wide cloud (±0.39 rad,
   ±2.5 rad/s) meets its fast roll dynamics and a few particles diverge under the high gains; its
   example narrows the initial density instead (the attention solve then lowers the gains).

The start of iLQR (``reference``)
---------------------------------
* ``None`` / ``"hold"`` (default): the constant least-squares controls that hold x_init,
  ``u = argmin_u ‖S_0(x_init, u) − x_init‖`` (Gauss–Newton on the held-control RK4 step S_0):
  zero for a system at rest at an equilibrium of u = 0, the hover thrust for the quadrotor.
* ``"interpolate"``: the straight line in state space from x_init to a goal state x_f (x_f = φ_f
  when φ is the identity, else the state nearest x_init with φ(x_f) = φ_f, by
  Levenberg–Marquardt: :func:`goal_state`), with per-interval least-squares controls
  ``u_k = argmin_u ‖S_k(x_k, u) − x_{k+1}‖`` (:func:`least_squares_controls`).
* ``"zero"``: zero controls.
* an array: controls [T, m], or states [T+1, n] (their least-squares controls, as above).

Measured (the ``examples/systems`` tasks on ``linspace(0, 2, 41)``, W = 10⁶ I, the default
before the scaled one, R = I,
``max_iterations=300``): iLQR iterations from each start; all three reach the same reference
(cost equal to 7 digits, terminal error ≤ 3.3e-5):

==================  ====  ====  ===========
task                hold  zero  interpolate
==================  ====  ====  ===========
double integrator   1     1     1
pendulum swing-up   24    24    32
cart-pole move      4     4     4
unicycle pose       8     8     7
planar quadrotor    244   251   298
==================  ====  ====  ===========

The straight state line is no help for mechanical systems (positions move while the
interpolated velocities stay near zero, so its controls fight the line itself); holding
x_init costs nothing where zero controls already hold it and starts the quadrotor hovering
instead of in free fall (initial cost 2.0e6 against 8.1e8).

Specialisations
---------------
:func:`initial_law` is this general pipeline unless a system type has registered its own with
:func:`register_initial_law` (dispatch on the system's class, as :func:`functools.singledispatch`):
the paper's arm registers its minimum-jerk start in :mod:`minattention.paper`, so this module
knows no system by name. A specialisation is called as ``f(system, x_init, goal, ts, **options)``
and returns an :class:`InitialLawResult`; it may hand back to :func:`general_initial_law`.
"""

from __future__ import annotations

import functools
import inspect
from functools import partial
from typing import Any, Callable, Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.tree_util import Partial

from ._checks import as_float_array, check_positive, check_spd
from ._ilqr import ilqr, open_loop_rollout
from ._threads import single_threaded_blas
from .errors import InputValueError, ShapeError
from .law import check_time_grid
from .lqr import tvlqr
from .simulate import held_step, rollout
from .systems import full_state, scaled_terminal_matrix, validate_system
from .systems._protocol import NotTraceableError

__all__ = [
    "InitialLawResult",
    "initial_law",
    "register_initial_law",
    "general_initial_law",
    "resolve_output",
    "goal_state",
    "least_squares_controls",
    "output_error_cost",
]


class InitialLawResult(NamedTuple):
    """Output of :func:`initial_law`. Shapes: T intervals, n states, m controls, p outputs.

    Attributes:
        law: the initial :class:`~minattention.law.AffineLaw` (K0, v0) on ``ts``.
        states: reference x* [T+1, n]; controls: u* [T, m] (held per interval).
        ilqr: the :class:`~minattention.ILQRResult`; lqr: the :class:`~minattention.TVLQRResult`.
        goal: φ_f [p]; terminal_error: φ(x*_T) − φ_f [p]; position_error: its norm (a
            specialisation may take a part of the output, e.g. a position).
        P_f: the terminal weight [n, n] TV-LQR used; P_f_scale: the factor the cloud check put
            on it (1: none; :func:`general_initial_law` with ``cloud=``).
        initial_states, initial_controls: the start of iLQR [T+1, n], [T, m].
        goal_state: the state x_f [n] the start heads for; output: φ, the output the goal is on.
        joint_goal: the checks of a specialisation that knows joint coordinates (the paper's
            arm: :func:`minattention.paper.arm_initial_law`), with ``joint_goal_error``,
            ``velocity_error``, ``joint_excursion``, ``joint_travel`` and ``extra_turn``; None
            (``extra_turn`` False) from the general pipeline.
    """

    law: Any
    states: jax.Array
    controls: jax.Array
    ilqr: Any
    lqr: Any
    goal: np.ndarray
    joint_goal: np.ndarray | None
    terminal_error: np.ndarray
    joint_goal_error: np.ndarray | None
    position_error: float
    velocity_error: float | None
    joint_excursion: np.ndarray | None
    joint_travel: np.ndarray | None
    extra_turn: bool
    P_f: np.ndarray
    initial_states: np.ndarray
    initial_controls: np.ndarray
    goal_state: np.ndarray | None = None
    output: Any = None
    P_f_scale: float = 1.0


@functools.singledispatch
def _specialisation(system: Any) -> Callable | None:
    return None  # no specialisation registered for this class: the general pipeline


def register_initial_law(system_type: type, function: Callable[..., "InitialLawResult"]) -> None:
    """Make ``function(system, x_init, goal, ts, **options)`` the :func:`initial_law` of
    ``system_type`` and its subclasses (the module docstring's *Specialisations*)."""
    if not isinstance(system_type, type):
        raise TypeError(f"register_initial_law: system_type must be a class, got {system_type!r}")
    if not callable(function):
        raise TypeError(f"register_initial_law: function must be callable, got {type(function).__name__}")
    _specialisation.register(system_type, lambda system: function)


def initial_law(system: Any, x_init: Any, goal: Any, ts: Any = None, **options: Any) -> "InitialLawResult":
    """The initial law (K0, v0) of Algorithm 1: iLQR reference to the goal, then TV-LQR.

    The system's registered specialisation if it has one (:func:`register_initial_law`; the
    paper's arm: :func:`minattention.paper.arm_initial_law`, minimum-jerk start, the paper's R
    and the ``"position"`` reading of P_f), else :func:`general_initial_law` (the goal φ_f [p]
    on ``output`` φ, default the system's ``output`` method, else the full state; ``ts``
    required; P_f default ``"output"``).

    Args:
        system: a system of the protocol.
        x_init: the start state [n]; goal: φ_f [p], the goal on the output.
        ts: the time grid [T+1] (s).
        **options: the keywords of :func:`general_initial_law` (``output``, ``reference``,
            ``control_weight``, ``terminal_weight``, ``P_f``, ``R``, ``Q``, ``lqr_method``,
            ``substeps``, ``max_iterations``, ``tolerance``, ``control_lower``/``upper``,
            ``throw``, ``cloud``, ``state_box``) or of the specialisation.
    """
    special = _specialisation(system)
    if special is not None:
        return special(system, x_init, goal, ts, **options)
    unknown = sorted(set(options) - _GENERAL_OPTIONS)
    if unknown:
        raise InputValueError(
            f"initial_law: {unknown[0]!r} is not an option for {type(system).__name__}, which has no "
            f"specialisation; the general initial law takes {', '.join(sorted(_GENERAL_OPTIONS))}"
        )
    if options.get("P_f") is None:
        options["P_f"] = "output"
    return general_initial_law(system, x_init, goal, ts, **options)

START_CHOICES = ("hold", "interpolate", "zero")


@jax.tree_util.register_pytree_node_class
class _Static:
    """A hashable value (an output function) carried as static aux data through jit."""

    __slots__ = ("value",)

    def __init__(self, value):
        self.value = value

    def tree_flatten(self):
        return (), self.value

    @classmethod
    def tree_unflatten(cls, value, children):
        return cls(value)


def resolve_output(system: Any, output: Callable | None = None) -> tuple[Callable, int]:
    """φ and p: ``output``, else ``system.output``, else :func:`~minattention.systems.full_state`.

    Raises :class:`ShapeError` unless φ maps x [n] to a vector [p], and
    :class:`~minattention.systems.NotTraceableError` when JAX cannot trace it.
    """
    if output is None:
        output = getattr(system, "output", None) or full_state
    if not callable(output):
        raise TypeError(f"output must be a function x [n] -> [p], got {type(output).__name__}")
    n = system.state_dim
    try:
        out = jax.eval_shape(output, jax.ShapeDtypeStruct((n,), jnp.float64))
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError) as exc:
        raise NotTraceableError(
            f"output is not traceable by JAX ({type(exc).__name__}); write it with jax.numpy"
        ) from None
    if len(getattr(out, "shape", ())) != 1:
        raise ShapeError(f"output(x) must return a vector [p] for x [{n}], got shape {getattr(out, 'shape', None)}")
    return output, int(out.shape[0])


def _is_identity(output: Callable, n: int, p: int, x: np.ndarray) -> bool:
    if output is full_state:
        return True
    if p != n:
        return False
    probe = x + np.linspace(0.31, 0.77, n)
    return bool(np.allclose(np.asarray(output(jnp.asarray(probe))), probe, rtol=0, atol=1e-12)
                and np.allclose(np.asarray(jax.jacfwd(output)(jnp.asarray(probe))), np.eye(n), rtol=0, atol=1e-12))


def goal_state(output: Callable, goal: Any, x_init: Any, *, iterations: int = 100, regularization: float = 1e-6) -> np.ndarray:
    """A state x_f [n] with φ(x_f) ≈ φ_f, the nearest to x_init: Levenberg–Marquardt on
    ``‖φ(x) − φ_f‖² + regularization ‖x − x_init‖²`` from x_init (φ_f itself when φ = identity)."""
    x_init = np.asarray(x_init, float)
    goal = np.asarray(goal, float)
    n = x_init.shape[0]
    if _is_identity(output, n, goal.shape[0], x_init):
        return goal.copy()
    fn = jax.jit(lambda x: (output(x), jax.jacfwd(output)(x)))
    x, lam = x_init.copy(), 1e-3
    for _ in range(iterations):
        y, J = (np.asarray(a) for a in fn(jnp.asarray(x)))
        r = np.concatenate([y - goal, np.sqrt(regularization) * (x - x_init)])
        Jr = np.concatenate([J, np.sqrt(regularization) * np.eye(n)])
        H = Jr.T @ Jr
        dx = -np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), Jr.T @ r)
        y_new = np.asarray(fn(jnp.asarray(x + dx))[0])
        r_new = np.concatenate([y_new - goal, np.sqrt(regularization) * (x + dx - x_init)])
        if r_new @ r_new < r @ r:
            x, lam = x + dx, max(lam / 10, 1e-12)
        else:
            lam *= 10
        if np.linalg.norm(dx) <= 1e-12 * (1 + np.linalg.norm(x)):
            break
    return x


@partial(jax.jit, static_argnames=("substeps", "iterations"))
def _ls_controls(box, ts, X, substeps, iterations):
    system = box.value
    m = system.control_dim

    def one(x, x_next, t, dt):
        stepped = lambda u: held_step(system, x, u, t, dt, substeps)

        def gn(u, _):
            r = stepped(u) - x_next
            J = jax.jacfwd(stepped)(u)
            H = J.T @ J
            lam = 1e-10 * (jnp.trace(H) / m + 1e-30)
            return u - jnp.linalg.solve(H + lam * jnp.eye(m), J.T @ r), None

        u, _ = jax.lax.scan(gn, jnp.zeros(m, X.dtype), None, length=iterations)
        return u

    return jax.vmap(one)(X[:-1], X[1:], ts[:-1], jnp.diff(ts))


def least_squares_controls(system: Any, ts: Any, states: Any, *, substeps: int = 1, iterations: int = 5) -> np.ndarray:
    """Held controls [T, m] whose RK4 step best maps ``states[k]`` to ``states[k+1]`` [T+1, n]
    (Gauss–Newton, ``iterations`` steps from u = 0 per interval; exact for a control-affine
    system whose step can reach the next state)."""
    ts = check_time_grid(ts)
    X = as_float_array(states, "states", (ts.shape[0], system.state_dim))
    return np.asarray(_ls_controls(_Static(system), ts, X, substeps, iterations))


def output_error_cost(output_box: _Static, goal: jax.Array, weight: jax.Array, x: jax.Array) -> jax.Array:
    """(φ(x) − φ_f)ᵀ W (φ(x) − φ_f): iLQR's terminal cost; bind with ``Partial`` (goal, W traced)."""
    e = output_box.value(x) - goal
    return e @ weight @ e


def _start(system, ts, x_init, x_goal, reference, substeps):
    """(initial states [T+1, n], initial controls [T, m]) of iLQR from ``reference``."""
    T1, n, m = ts.shape[0], system.state_dim, system.control_dim
    if reference is None or (isinstance(reference, str) and reference == "hold"):
        X = np.tile(x_init, (2, 1))
        u = least_squares_controls(system, ts[:2], X, substeps=substeps)
        return None, np.tile(u, (T1 - 1, 1))
    if isinstance(reference, str) and reference == "interpolate":
        frac = np.linspace(0.0, 1.0, T1)[:, None]
        X = x_init + (x_goal - x_init) * frac
        return X, least_squares_controls(system, ts, X, substeps=substeps)
    if isinstance(reference, str):
        if reference == "zero":
            return None, np.zeros((T1 - 1, m))
        raise InputValueError(f"reference must be one of {START_CHOICES}, controls [T, m] or states [T+1, n]; got {reference!r}")
    ref = np.asarray(as_float_array(reference, "reference"))
    if ref.shape == (T1 - 1, m):
        return None, ref
    if ref.shape == (T1, n):
        return ref, least_squares_controls(system, ts, ref, substeps=substeps)
    raise ShapeError(
        f"reference must be controls [T, m] = ({T1 - 1}, {m}) or states [T+1, n] = ({T1}, {n}), "
        f"got shape {ref.shape}"
    )


def general_initial_law(
    system: Any,
    x_init: Any,
    goal: Any,
    ts: Any = None,
    *,
    output: Callable | None = None,
    reference: Any = None,
    control_weight: Any = None,
    terminal_weight: Any = None,
    P_f: Any = "output",
    R: Any = None,
    Q: Any = None,
    control_cost_weight: Any = None,
    lqr_method: Literal["discrete", "continuous"] = "discrete",
    substeps: int = 1,
    max_iterations: int | None = None,
    tolerance: float = 1e-10,
    control_lower: Any = None,
    control_upper: Any = None,
    throw: bool = False,
    cloud: Any = None,
    state_box: Any = None,
    score: Callable[[Any], float] | None = None,
):
    """iLQR reference to φ_f, then TV-LQR, for any system (module docstring); returns an
    :class:`InitialLawResult` with the specialisation-only fields ``joint_goal``,
    ``joint_goal_error``, ``joint_excursion``, ``joint_travel`` and ``velocity_error`` None.

    ``control_lower``/``control_upper`` [m] (units of u; ±inf: none) make iLQR box-constrained
    (:func:`~minattention.ilqr`): the reference controls, hence the law's controls on its
    nominal path, respect the box.

    Defaults that fit the system (docs/systems.md#defaults):

    * ``terminal_weight`` None: ``10⁶ · diag(1/s²)`` with s [p] the output's scale over the state
      box (``state_box`` = (lower [n], upper [n]), else the system's ``state_box``;
      :func:`~minattention.systems.output_scale`), the identity times 10⁶ without a box.
    * ``max_iterations`` None: ``max(200, 25 T)`` iLQR iterations, a cap for its own convergence
      test (``result.ilqr.converged`` says whether it held).
    * ``cloud`` (initial states [N, n], e.g. ``problem.particles``) with ``P_f="output"``: the
      TV-LQR law is rolled out from the cloud, and while a particle leaves the finite numbers or
      the state box, P_f is divided by 10 (at most 10⁻⁶ of J_φᵀWJ_φ): high terminal gains are
      exact for the nominal path and can throw a wide cloud of a non-linear system away.
      ``P_f_scale`` of the result is the factor kept.
    * ``score`` (a function of a law → a float, e.g. η of the problem the law starts) with
      ``P_f="output"``: of the TV-LQR laws with P_f × 1, 0.1, …, 10⁻¹⁰ the one of the smallest
      finite score is kept (in place of the cloud check). A density target needs it: the full
      weight contracts the cloud to far below ψ's spread, and ∫(ρ_T − ψ)² of such a start is
      ~10⁸ times the best factor's (the double integrator to a Gaussian of σ = 0.1).
    """
    validate_system(system)
    n, m = system.state_dim, system.control_dim
    if ts is None:
        raise InputValueError(
            f"initial_law needs ts (the time grid [T+1], s) for {type(system).__name__}: a general "
            "system has no default horizon"
        )
    ts = check_time_grid(ts)
    phi, p = resolve_output(system, output)
    x_init = np.asarray(as_float_array(x_init, "x_init", (n,)))
    goal = np.asarray(as_float_array(goal, "goal", (p,)))
    box = state_box if state_box is not None else getattr(system, "state_box", None)
    if box is not None:
        box = (np.asarray(as_float_array(box[0], "state_box lower", (n,))),
               np.asarray(as_float_array(box[1], "state_box upper", (n,))))
    if terminal_weight is None:

        W = DEFAULT_TERMINAL_WEIGHT * (np.eye(p) if box is None else scaled_terminal_matrix(system, phi, *box))
    else:
        W = terminal_weight
    W = jnp.asarray(check_spd(as_float_array(W, "terminal_weight", (p, p)), "terminal_weight", semi=True))
    Rw = np.eye(m) if control_weight is None else control_weight
    Rw = check_spd(as_float_array(Rw, "control_weight", (m, m)), "control_weight")
    R_lqr = jnp.asarray(Rw if R is None else check_spd(as_float_array(R, "R", (m, m)), "R"))
    R_ilqr = Rw if control_cost_weight is None else control_cost_weight
    substeps = check_positive(substeps, "substeps", integer=True)
    if max_iterations is None:
        max_iterations = default_ilqr_iterations(int(ts.shape[0]) - 1)

    x_goal = goal_state(phi, goal, x_init)
    X_start, u_init = _start(system, ts, x_init, x_goal, reference, substeps)
    out_box = _Static(phi)
    terminal = Partial(output_error_cost, out_box, jnp.asarray(goal), W)
    with single_threaded_blas():
        ref = ilqr(system, ts, x_init, terminal_cost=terminal, control_cost_weight=R_ilqr,
                   controls_init=u_init, max_iterations=max_iterations, tolerance=tolerance,
                   substeps=substeps, control_lower=control_lower, control_upper=control_upper,
                   throw=throw)
        X, U = ref.states, ref.controls
        if isinstance(P_f, str):
            if P_f != "output":
                raise InputValueError(f"P_f must be an [n, n] = [{n}, {n}] matrix or 'output' for "
                                      f"{type(system).__name__}, got {P_f!r}")
            J = np.asarray(jax.jacfwd(phi)(X[-1]))
            P_mat = J.T @ np.asarray(W) @ J
            P_mat = 0.5 * (P_mat + P_mat.T)
        else:
            P_mat = check_spd(as_float_array(P_f, "P_f", (n, n)), "P_f", semi=True)
        lqr = tvlqr(system, ts, X, U, P_f=P_mat, R=R_lqr, Q=Q, method=lqr_method, substeps=substeps)
        P_f_scale = 1.0
        if score is not None and isinstance(P_f, str):
            lqr, P_f_scale = _best_scored_lqr(system, ts, X, U, P_mat, R_lqr, Q, lqr_method, substeps, score, lqr)
            P_mat = P_f_scale * P_mat
        elif cloud is not None and isinstance(P_f, str):
            lqr, P_f_scale = _cloud_safe_lqr(system, ts, X, U, P_mat, R_lqr, Q, lqr_method, substeps, cloud, box, lqr)
            P_mat = P_f_scale * P_mat

    err = np.asarray(phi(X[-1])) - goal
    if X_start is None:

        X_start = np.asarray(open_loop_rollout(system, ts, x_init, u_init, substeps=substeps))
    return InitialLawResult(
        law=lqr.law, states=X, controls=U, ilqr=ref, lqr=lqr, goal=goal, joint_goal=None,
        terminal_error=err, joint_goal_error=None, position_error=float(np.linalg.norm(err)),
        velocity_error=None, joint_excursion=None, joint_travel=None, extra_turn=False,
        P_f=np.asarray(P_mat), initial_states=np.asarray(X_start), initial_controls=np.asarray(u_init),
        goal_state=np.asarray(x_goal), output=phi, P_f_scale=P_f_scale,
    )


_GENERAL_OPTIONS = frozenset(inspect.signature(general_initial_law).parameters) - {"system", "x_init", "goal", "ts"}

#: The iLQR terminal weight's factor when none is given (the paper's γ).
DEFAULT_TERMINAL_WEIGHT = 1e6
#: The smallest factor the cloud check may put on P_f = J_φᵀWJ_φ.
MIN_P_F_SCALE = 1e-6


def default_ilqr_iterations(num_intervals: int) -> int:
    """The default cap on iLQR iterations for T intervals: ``max(200, 25 T)``."""
    return max(200, 25 * int(num_intervals))


def _cloud_escapes(system, law, cloud, box, substeps) -> int:
    """How many particles of ``cloud`` [N, n] leave the finite numbers (or the box) under ``law``."""

    states = np.asarray(rollout(system, law, cloud, substeps=substeps).states)
    bad = ~np.all(np.isfinite(states), axis=(1, 2))
    if box is not None:
        with np.errstate(invalid="ignore"):
            bad |= np.any((states < box[0]) | (states > box[1]), axis=(1, 2))
    return int(np.sum(bad))


#: The factors on P_f = J_φᵀWJ_φ a ``score`` chooses from (1, 0.1, ..., 1e-10).
SCORE_P_F_SCALES = tuple(10.0 ** -k for k in range(11))


def _best_scored_lqr(system, ts, X, U, P_mat, R, Q, method, substeps, score, lqr):
    """(TV-LQR result, factor on P_f) of the smallest finite ``score(law)`` over
    :data:`SCORE_P_F_SCALES` (the full weight when no score is finite)."""
    best = (np.inf, 1.0, lqr)
    for scale in SCORE_P_F_SCALES:
        trial = lqr if scale == 1.0 else tvlqr(system, ts, X, U, P_f=scale * P_mat, R=R, Q=Q, method=method, substeps=substeps)
        value = float(score(trial.law))
        if np.isfinite(value) and value < best[0]:
            best = (value, scale, trial)
    return best[2], best[1]


def _cloud_safe_lqr(system, ts, X, U, P_mat, R, Q, method, substeps, cloud, box, lqr):
    """(TV-LQR result, factor on P_f): the largest of 1, 0.1, ... ≥ MIN_P_F_SCALE whose law
    keeps every particle of ``cloud`` finite and inside ``box``; if none does, the one that
    loses the fewest (the solve then says that the start blows up)."""
    cloud = np.asarray(as_float_array(cloud, "cloud"))
    best = (_cloud_escapes(system, lqr.law, cloud, box, substeps), 1.0, lqr)
    scale = 1.0
    while best[0] > 0 and scale / 10 >= MIN_P_F_SCALE * (1 - 1e-9):
        scale /= 10
        trial = tvlqr(system, ts, X, U, P_f=scale * P_mat, R=R, Q=Q, method=method, substeps=substeps)
        lost = _cloud_escapes(system, trial.law, cloud, box, substeps)
        if lost < best[0]:
            best = (lost, scale, trial)
    return best[2], best[1]
