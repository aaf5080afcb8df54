"""η, its gradient and Gauss–Newton normal equations in the solver's variables z.

Shapes: T intervals (T+1 grid points), n states, m controls, b time-basis functions
(Φ [T+1, b]; the identity for the grid parametrisation), Z = b (m n + m).
z = (C_K · s, C_v) flattened, with K = Φ C_K [T+1, m, n], v = Φ C_v [T+1, m] and s [n] a
scale of the gain columns (L-BFGS and descent with ``rescale``; ones otherwise).

The compiled functions take the :class:`~minattention.AttentionProblem` pytree, so they are
compiled once per static configuration (system, output map, attention variant, sizes) and
reused across goals, γ, weights, seeds and particle sets.
"""

from __future__ import annotations

from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._program_store import stored_jit
from ..cost import AttentionTerms, attention_terms, evaluate, evaluate_residuals, rollout_problem
from ..errors import InputValueError, ShapeError
from ..law import AffineLaw
from ..linearization import causal_segments, normal_equations, residual_jacobian
from ..problem import AttentionProblem

__all__ = ["Objective", "spline_basis_matrix", "exact_gradient", "check_law", "gain_scale", "project_law",
           "StartChoice", "choose_start", "auto_basis_sizes", "AUTO_START_RATIO"]

#: ``spline_basis="auto"`` takes the fewest B-spline coefficients whose projection of the given
#: law has an η at most this many times the given law's own (a start never much worse than the
#: law it comes from); the last candidate, one coefficient per grid point, reproduces the law.
AUTO_START_RATIO = 1.5


def _unpack(problem: AttentionProblem, z, scale, basis):
    """z -> (K = Φ C_K [T+1, m, n], v = Φ C_v [T+1, m])."""
    m, n, nb = problem.control_dim, problem.state_dim, basis.shape[1]
    size_K = nb * m * n
    C_K = z[:size_K].reshape(nb, m, n) / scale[None, None, :]
    C_v = z[size_K:].reshape(nb, m)
    return jnp.einsum("kb,bmn->kmn", basis, C_K), basis @ C_v


def _column_scale(problem: AttentionProblem, scale, nb: int):
    m, n = problem.control_dim, problem.state_dim
    return jnp.concatenate([jnp.broadcast_to(1.0 / scale, (nb, m, n)).ravel(), jnp.ones(nb * m, scale.dtype)])


def _value(problem, z, scale, basis):
    terms = evaluate(problem, *_unpack(problem, z, scale, basis))[0]
    return terms.total, terms


@jax.jit
def _pack_jit(pinv, K, v, scale):
    """(K [T+1, m, n], v [T+1, m]) -> z, through the basis' pseudo-inverse [b, T+1]."""
    C_K = jnp.einsum("bk,kmn->bmn", pinv, K)
    return jnp.concatenate([(C_K * scale[None, None, :]).ravel(), (pinv @ v).ravel()])


# pack and unpack as one program each (eagerly they are a dozen small programs, each lowered and
# compiled or loaded on its own in every fresh process)
_unpack_jit = jax.jit(_unpack)
# η and its gradient, the normal equations, iLQR and TV-LQR are traced once per configuration on a
# machine, not once per process (minattention._program_store)
_value_jit = stored_jit(_value)
_value_and_grad_jit = stored_jit(jax.value_and_grad(_value, argnums=1, has_aux=True),
                                 name=f"{__name__}._value_and_grad")


def _residuals_and_jacobian(problem, z, scale, basis, reference):
    """Residuals r [R] and J = ∂r/∂z [R, Z]: from state sensitivities (fast), or with
    ``reference`` by plain ``jax.jacfwd`` through the rollout (the straightforward way)."""
    if reference:
        fn = lambda zz: evaluate_residuals(problem, *_unpack(problem, zz, scale, basis))
        return fn(z), jax.jacfwd(fn)(z)
    r, J = residual_jacobian(problem, *_unpack(problem, z, scale, basis), basis)
    return r, J * _column_scale(problem, scale, basis.shape[1])[None, :]


@stored_jit(static_argnames=("reference", "segments"))
def _normal_equations_jit(problem, z, scale, basis, reference=False, segments=None):
    """(‖r‖², Jᵀr, JᵀJ) of the residuals with respect to z (``reference``: J by ``jax.jacfwd``)."""
    if reference:
        r, J = _residuals_and_jacobian(problem, z, scale, basis, True)
        return jnp.sum(r**2), J.T @ r, J.T @ J
    eta, jtr, jtj = normal_equations(problem, *_unpack(problem, z, scale, basis), basis, segments)
    col = _column_scale(problem, scale, basis.shape[1])
    return eta, jtr * col, jtj * col[:, None] * col[None, :]


_jacobian_jit = jax.jit(_residuals_and_jacobian, static_argnames=("reference",))


def spline_basis_matrix(ts: Any, num_basis: int) -> np.ndarray:
    """Clamped cubic B-spline basis Φ [T+1, b] on ``ts``: K(t) = Φ C is C² in t (the paper's
    existence result is for C² laws) with ``num_basis`` = b coefficients per entry."""
    from scipy.interpolate import BSpline  # here: 0.6 s to import, for spline solves only (start-up)

    ts = np.asarray(ts, dtype=float)
    degree = 3
    if isinstance(num_basis, bool) or not isinstance(num_basis, (int, np.integer)) or num_basis < degree + 1:
        raise InputValueError(f"spline_basis must be None or an integer >= {degree + 1} (B-spline coefficients), got {num_basis!r}")
    if num_basis > ts.shape[0]:
        raise InputValueError(f"spline_basis = {num_basis} exceeds the {ts.shape[0]} grid points; use at most {ts.shape[0]}")
    inner = np.linspace(ts[0], ts[-1], num_basis - degree + 1)
    knots = np.concatenate([[ts[0]] * degree, inner, [ts[-1]] * degree])
    return BSpline.design_matrix(ts, knots, degree).toarray()


def auto_basis_sizes(num_grid_points: int) -> tuple[int, ...]:
    """The sizes ``spline_basis="auto"`` tries, in order: 16 (or T+1 if fewer), then ×1.5 each
    time, ending at T+1 coefficients per entry (a square, invertible design matrix: the
    projection is the law itself)."""
    T1 = int(num_grid_points)
    sizes = [min(16, T1)]
    while sizes[-1] < T1:
        sizes.append(min(T1, int(np.ceil(sizes[-1] * 1.5))))
    return tuple(sizes)


def project_law(law: AffineLaw, basis: np.ndarray) -> AffineLaw:
    """The least-squares projection of ``law``'s K and v on the span of ``basis`` [T+1, b]
    (the start a spline solver begins from)."""
    basis = np.asarray(basis, float)
    P = basis @ np.linalg.pinv(basis)
    return law.replace(K=np.einsum("kj,jmn->kmn", P, np.asarray(law.K)), v=P @ np.asarray(law.v))


class StartChoice(NamedTuple):
    """What a solve starts from: ``num_basis`` coefficients per entry (None: grid values),
    the η terms of the given law and of its projection (``start_terms``), and every size
    tried with the η of its projection (``tried``: ((b, η), ...))."""

    num_basis: int | None
    given_terms: dict
    start_terms: dict
    tried: tuple

    @property
    def ratio(self) -> float:
        """η of the start / η of the given law."""
        return self.start_terms["total"] / max(self.given_terms["total"], 1e-300)


def _blow_up_text(problem: AttentionProblem, law: AffineLaw) -> str:
    """How many particles leave the finite numbers under ``law``, and its largest gain."""
    states = np.asarray(rollout_problem(problem, law).states)
    bad = int(np.sum(~np.all(np.isfinite(states), axis=(1, 2))))
    return f"{bad} of {states.shape[0]} particles blow up under it (largest gain |K| {float(np.abs(np.asarray(law.K)).max()):.3g})"


def choose_start(problem: AttentionProblem, law: AffineLaw, spline_basis) -> StartChoice:
    """The parametrisation and start of a solve from ``law`` (module ``_solvers``: spline_basis).

    ``"auto"`` tries :func:`auto_basis_sizes` until the projection's η is finite and at most
    :data:`AUTO_START_RATIO` times the law's own; an integer is used as given; None is the grid.

    Raises:
        InputValueError: one line naming the stage that blows up: the given law itself (what
            to change in the initial law) or its projection on a fixed basis (use "auto").
    """

    given = attention_terms(problem, law).as_dict()
    if not np.isfinite(given["total"]):
        raise InputValueError(
            f"the initial law gives a non-finite cost (eta = {given['total']}) as given to solve, before any "
            f"projection: {_blow_up_text(problem, law)}; its gains are too high for this cloud: give the "
            "initial law a smaller P_f ([initial_law] P_f), narrow rho0 ([density] spread) or lengthen the horizon"
        )
    if spline_basis is None:
        return StartChoice(None, given, given, ())
    T1 = int(problem.ts.shape[0])
    sizes = auto_basis_sizes(T1) if spline_basis == "auto" else (int(spline_basis),)
    tried = []
    for b in sizes:
        start = attention_terms(problem, project_law(law, spline_basis_matrix(problem.ts, b))).as_dict()
        tried.append((b, start["total"]))
        if np.isfinite(start["total"]) and start["total"] <= AUTO_START_RATIO * given["total"]:
            break
    if not np.isfinite(start["total"]):
        raise InputValueError(
            f"the start (the given law projected on spline_basis = {b} B-spline coefficients per entry) gives "
            f"a non-finite cost (eta = {start['total']}) where the given law's is {given['total']:.6g}: the "
            "projection loses the law's closed-loop behaviour; use spline_basis='auto' (more coefficients "
            "until the start is within 1.5x of the law) or 'none' (the grid values)"
        )
    return StartChoice(b, given, start, tuple(tried))


class Objective:
    """η, its gradient and normal equations for one problem, in the scaled variables z
    (module docstring). Counts its evaluations. Public: a user's :class:`~minattention.Runner`
    works through it, and benchmarks time it.

    Args:
        problem: the :class:`~minattention.AttentionProblem`.
        scale: the state scale [n] of the gains' variables (default ones: unscaled).
        basis: the time basis Φ [T+1, b] (K = Φ C_K, v = Φ C_v); None: every grid value.
    """

    def __init__(self, problem: AttentionProblem, scale: np.ndarray | None = None, basis: np.ndarray | None = None) -> None:
        if scale is None:
            scale = np.ones(problem.state_dim)
        self.problem = problem
        T1 = int(problem.ts.shape[0])
        self.basis = jnp.eye(T1) if basis is None else jnp.asarray(basis, jnp.float64)
        #: coefficients per entry (None: the grid values)
        self.spline_basis = None if basis is None else int(np.shape(basis)[1])
        self._pinv = None
        self.segments = causal_segments(np.eye(T1) if basis is None else basis)
        self.num_basis = int(self.basis.shape[1])
        self.scale = jnp.asarray(scale, jnp.float64)
        self.evaluations = 0

    def pack(self, K: jax.Array, v: jax.Array) -> jax.Array:
        """Coefficients of (K, v): exact on the grid basis, least squares on a spline basis."""
        if self._pinv is None:
            self._pinv = jnp.asarray(np.linalg.pinv(np.asarray(self.basis)))
        return _pack_jit(self._pinv, K, v, self.scale)

    def unpack(self, z: jax.Array) -> tuple[jax.Array, jax.Array]:
        return _unpack_jit(self.problem, z, self.scale, self.basis)

    def value(self, z) -> tuple[float, AttentionTerms]:
        self.evaluations += 1
        total, terms = _value_jit(self.problem, z, self.scale, self.basis)
        return float(total), terms

    def value_and_grad(self, z) -> tuple[float, AttentionTerms, jax.Array]:
        self.evaluations += 1
        (total, terms), grad = _value_and_grad_jit(self.problem, z, self.scale, self.basis)
        return float(total), terms, grad

    def normal_equations(self, z, *, reference: bool = False) -> tuple[float, np.ndarray, np.ndarray]:
        """(η, Jᵀr = ½∇η [Z], JᵀJ [Z, Z]) at z (``reference``: J by plain ``jax.jacfwd``)."""
        self.evaluations += 1
        total, jtr, jtj = _normal_equations_jit(self.problem, z, self.scale, self.basis, reference, self.segments)
        return float(total), np.asarray(jtr), np.asarray(jtj)

    def residuals_and_jacobian(self, z, *, reference: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Residuals r [R] (‖r‖² = η) and their Jacobian ∂r/∂z [R, Z]."""
        r, J = _jacobian_jit(self.problem, z, self.scale, self.basis, reference)
        return np.asarray(r), np.asarray(J)


def check_law(problem: AttentionProblem, law: AffineLaw) -> None:
    """A clear error unless ``law`` is an :class:`AffineLaw` on the problem's grid and sizes."""
    if not isinstance(law, AffineLaw):
        raise TypeError(f"law must be an AffineLaw, got {type(law).__name__}")
    if law.state_dim != problem.state_dim or law.control_dim != problem.control_dim:
        raise ShapeError(
            f"law has (m, n) = ({law.control_dim}, {law.state_dim}) but the problem's system has "
            f"(m, n) = ({problem.control_dim}, {problem.state_dim})"
        )
    if law.ts.shape != problem.ts.shape or not np.allclose(np.asarray(law.ts), np.asarray(problem.ts), rtol=0, atol=1e-12):
        raise ShapeError(
            f"law's time grid ({law.ts.shape[0]} points on [{float(law.ts[0])}, {float(law.ts[-1])}]) "
            f"differs from the problem's ({problem.ts.shape[0]} points on [{float(problem.ts[0])}, "
            f"{float(problem.ts[-1])}]); build the law on problem.ts"
        )


def gain_scale(problem: AttentionProblem, law: AffineLaw) -> np.ndarray:
    """RMS of each state over the particle trajectories of ``law`` (floored), [n]."""
    states = rollout_problem(problem, law).states
    rms = np.sqrt(np.nanmean(np.asarray(states) ** 2, axis=(0, 1)))
    floor = 1e-3 * max(float(np.nanmax(rms)), 1e-12)
    return np.where(np.isfinite(rms), np.maximum(rms, floor), 1.0)


def exact_gradient(problem: AttentionProblem, law: AffineLaw) -> tuple[AttentionTerms, jax.Array, jax.Array]:
    """η's terms and its exact gradient (dη/dK [T+1, m, n], dη/dv [T+1, m]) at ``law``."""
    check_law(problem, law)
    obj = Objective(problem, np.ones(problem.state_dim))
    _, terms, grad = obj.value_and_grad(obj.pack(law.K, law.v))
    gK, gv = obj.unpack(grad)  # scale = 1: unpack is the plain reshape
    return terms, gK, gv
