"""Algorithm 1 (as printed) and an exact-gradient solver for minimum attention laws.

Problem contract: an :class:`~minattention.AttentionProblem` (system, grid, ρ0, terminal cost,
attention variant, particles) and a starting :class:`~minattention.AffineLaw` (usually
:func:`~minattention.initial_law`). Shapes: T intervals, n states, m controls, N particles.

Methods (``solve(problem, law, method=...)``):

``"gradient"`` (default)
    Exact derivatives of the discretised η (:mod:`minattention.cost`, a sum of squares) with
    respect to the law's parameters z: by default 16 clamped cubic B-spline coefficients per
    entry of K(t) [m, n] and v(t) [m] (``spline_basis``), or every grid value. Optimisers:

    - ``"gauss_newton"`` (default): Levenberg–Marquardt with the exact Gauss–Newton matrix JᵀJ
      (:func:`minattention.cost.normal_equations`: a fused scan of the state sensitivities for
      the default η; ``jacobian="autodiff"`` builds J by ``jax.jacfwd`` instead, the reference),
      optionally warm-started from a previous solve's :class:`GaussNewtonModel`;
    - ``"lbfgs"``: limited-memory BFGS on the reverse-mode gradient (the discrete adjoint of the
      Liouville equation) with a backtracking Armijo line search;
    - ``"descent"``: steepest descent with the paper's line search (ε ← ε/2 until η decreases,
      next ε ← 1.5ε).

    With ``rescale=True`` (L-BFGS, descent) the gain columns are scaled by the RMS of each state
    along the initial trajectories, so that all variables act on u in the same units (N·m).

``"paper"``
    Algorithm 1 as printed. Along the nominal trajectory from the centre of ρ0:
    λ(x(t), t) = γ‖φ(x(T)) − φ_f‖²_W carried along the flow (formula:lambda) and ∂λ/∂x from the
    flow's sensitivity (the product of the closed-loop step Jacobians ∂x_{k+1}/∂x_k), ρ(x(t), t)
    from the characteristic (default) or the Monte Carlo solver, and (eq. case2_eq3)

        Δv = −ρ Bᵀ ∂λ/∂x + v̈ + 2K̇f + K(Af + BKf + Bv̇),     ΔK = K̈ + K B K̇,

    with K̇, K̈, v̇, v̈ from the paper's stencils and A, B, f at (x(t), u(t)).

    ``paper_update="printed"``: v ← v − εΔv, K ← K − εΔK, as printed.
    ``paper_update="corrected"``: v ← v + εΔv, K ← K + εΔK. Derivation: for the along-trajectory
    rate w = du/dt = K̇x + Kf + v̇, the first variation of ½∫‖w‖² dt with respect to v at fixed
    trajectory is −ẇ + BᵀKᵀw, and ẇ = (K̈ + KBK̇)x + v̈ + 2K̇f + K(Af + BKf + Bv̇); the terminal term
    contributes +ρBᵀ∂λ/∂x. Hence −(δη/δv) ≈ ẇ − ρBᵀ∂λ/∂x = Δv + ΔK x: the printed Δv, ΔK are
    (the v- and x-coefficient parts of) a *descent* direction, and subtracting them ascends.
    Also the sign of the smoothing terms shows it: v ← v − εv̈ is the backward heat equation.
    ``line_search_exit="accepted"`` (default) accepts a trial only if η falls below the last
    accepted η; ``"printed"`` stops halving as soon as a trial is ≤ the previous trial (it can
    accept increases). Halvings are capped in both.

Both methods: a non-finite trial cost is a failed step (never accepted, never a crash), the
number of such rejections is reported; caps on halvings and iterations; stopping rule
|Δη|/η ≤ ε_tol on an accepted step (paper: ε_tol = 5e-5); a ``status`` says why it stopped.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import signal
import sys
import time
import weakref
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from ._checks import check_choice, check_positive
from ._io import atomic_write
from ._threads import single_threaded_blas
from .cost import (
    AttentionTerms,
    attention_terms,
    causal_segments,
    evaluate,
    evaluate_residuals,
    normal_equations,
    problem_parts,
    residual_jacobian,
)
from .errors import InputValueError, ShapeError, SolveError
from .law import AffineLaw, time_derivative
from .problem import AttentionProblem
from .simulate import step

__all__ = ["solve", "Solution", "GaussNewtonModel", "IterationRecord", "METHODS", "paper_direction", "exact_gradient"]

logger = logging.getLogger("minattention.solve")

METHODS = ("gradient", "paper")
OPTIMIZERS = ("gauss_newton", "lbfgs", "descent")
PAPER_UPDATES = ("printed", "corrected")
LINE_SEARCH_EXITS = ("accepted", "printed")
DENSITY_SOLVERS = ("characteristic", "monte_carlo")
JACOBIANS = ("sensitivity", "autodiff")
_CHECKPOINT_VERSION = 1


@dataclass(frozen=True)
class IterationRecord:
    """One outer iteration: the accepted (or last tried) η and its terms, step size, halvings."""

    iteration: int
    eta: float
    terminal: float
    state_attention: float
    time_attention: float
    step_size: float
    halvings: int
    accepted: bool
    nonfinite_trials: int
    evaluations: int

    def line(self) -> str:
        flag = "" if self.accepted else "  (rejected)"
        return (
            f"iter {self.iteration:4d}  eta {self.eta:.6e}  terminal {self.terminal:.4e}  "
            f"attn_x {self.state_attention:.4e}  attn_t {self.time_attention:.4e}  "
            f"eps {self.step_size:.3e}  halvings {self.halvings}{flag}"
        )


@dataclass(frozen=True)
class Solution:
    """Result of :func:`solve`.

    Attributes:
        law: the final :class:`AffineLaw` (the best accepted one).
        initial_law: the law the solve started from.
        method, optimizer: what ran.
        converged: True when the stopping rule |Δη|/η ≤ tol (or the gradient test) was met.
        status: why it stopped, in words.
        iterations: accepted outer iterations.
        eta_history: η per accepted iterate [iterations + 1] (index 0: the initial law).
        terms_history: dict of arrays, each term of η per accepted iterate.
        records: every outer iteration as an :class:`IterationRecord`.
        initial_terms, final_terms: dicts of the terms of η.
        evaluations: cost (and gradient) evaluations.
        nonfinite_trials: trial steps rejected because η was NaN/inf.
        wall_time: seconds of the solve (including compilation in this call).
        num_particles: N.
    """

    law: AffineLaw
    initial_law: AffineLaw
    method: str
    optimizer: str | None
    converged: bool
    status: str
    iterations: int
    eta_history: np.ndarray
    terms_history: dict[str, np.ndarray]
    records: tuple[IterationRecord, ...]
    initial_terms: dict[str, float]
    final_terms: dict[str, float]
    evaluations: int
    nonfinite_trials: int
    wall_time: float
    num_particles: int
    options: dict[str, Any] = field(default_factory=dict)
    start_law_terms: dict[str, float] = field(default_factory=dict)
    model: "GaussNewtonModel | None" = None

    @property
    def eta(self) -> float:
        return float(self.eta_history[-1])


class GaussNewtonModel:
    """The Gauss–Newton model at a solve's final law, for warm re-solves (``solve(..., warm_start=)``).

    Attributes:
        matrix: JᵀJ [Z, Z] of the residuals of η with respect to the solver's Z variables (spline
            or grid coefficients of K and v, Marquardt-scaled as the solver uses them) at the final
            law. Computed on first access (one linearisation, ~60 ms at N = 256 on 2 cores), so a
            solve that is never warm-started from does not pay for it; :meth:`prepare` computes it
            ahead of time (e.g. while the arm moves, before the goal changes) and also compiles the
            reverse-mode gradient a warm start uses (~2 s, once per configuration), so that the
            re-solve itself compiles nothing.
        spline_basis: the parametrisation it belongs to (b coefficients per entry, or None: grid).
        shape: (T+1, m, n) of the law.

    For a new goal the Jacobian J of the residuals does not change (the goal only shifts the
    terminal residuals), so this matrix is the exact Gauss–Newton matrix at the old law for the
    new problem; after other changes (weights, particles) it is an approximation that the line
    search guards.
    """

    def __init__(self, compute_matrix: Callable[[], Any], *, spline_basis: int | None,
                 shape: tuple[int, int, int], matrix: np.ndarray | None = None,
                 warm_up: Callable[[], Any] | None = None) -> None:
        self._compute = compute_matrix
        self._warm_up = warm_up
        self._matrix = None if matrix is None else np.asarray(matrix)
        self.spline_basis = spline_basis
        self.shape = tuple(shape)

    @property
    def matrix(self) -> np.ndarray:
        if self._matrix is None:
            with single_threaded_blas():
                self._matrix = np.asarray(self._compute())
            self._compute = None  # drop the closure (it holds the problem's arrays)
        return self._matrix

    def prepare(self) -> "GaussNewtonModel":
        """Compute :attr:`matrix` now (if not yet) and compile the warm start's gradient; returns
        ``self``."""
        self.matrix
        if self._warm_up is not None:
            self._warm_up()
            self._warm_up = None
        return self

    def __repr__(self) -> str:
        state = "computed" if self._matrix is not None else "not computed yet"
        return f"GaussNewtonModel(shape={self.shape}, spline_basis={self.spline_basis}, matrix {state})"


# --------------------------------------------------------------------------------------------
# Objective and gradient


def _unpack(shape_key, z, scale, basis):
    """z = (C_K·s, C_v) flattened -> K = Φ C_K [T+1, m, n], v = Φ C_v [T+1, m].

    Φ = ``basis`` [T+1, b] (identity: z holds the grid values); s [n] scales the gain columns.
    """
    T1, m, n, nb = shape_key
    size_K = nb * m * n
    C_K = z[:size_K].reshape(nb, m, n) / scale[None, None, :]
    C_v = z[size_K:].reshape(nb, m)
    return jnp.einsum("kb,bmn->kmn", basis, C_K), basis @ C_v


def _column_scale(shape_key, scale):
    T1, m, n, nb = shape_key
    return jnp.concatenate([jnp.broadcast_to(1.0 / scale, (nb, m, n)).ravel(), jnp.ones(nb * m, scale.dtype)])


# Compiled once per static configuration (system, output map, attention variant, sizes) and
# reused across problems and solves: a new goal, γ, seed or particle set costs no compilation.
@partial(jax.jit, static_argnames=("static_key", "shape_key"))
def _value_jit(static_key, shape_key, arrays, z, scale, basis, x0s):
    K, v = _unpack(shape_key, z, scale, basis)
    terms = evaluate(dict(static_key), arrays, K, v, x0s)[0]
    return terms.total, terms


_value_and_grad_jit = jax.jit(
    jax.value_and_grad(_value_jit.__wrapped__, argnums=3, has_aux=True), static_argnames=("static_key", "shape_key")
)


def _residuals_and_jacobian(static_key, shape_key, arrays, z, scale, basis, x0s, reference):
    """Residuals r [R] and J = ∂r/∂z [R, Z]: from state sensitivities (fast), or with
    ``reference`` by plain ``jax.jacfwd`` through the rollout (the straightforward way)."""
    static = dict(static_key)
    if reference:
        fn = lambda zz: evaluate_residuals(static, arrays, *_unpack(shape_key, zz, scale, basis), x0s)
        return fn(z), jax.jacfwd(fn)(z)
    K, v = _unpack(shape_key, z, scale, basis)
    r, J = residual_jacobian(static, arrays, K, v, x0s, basis)
    return r, J * _column_scale(shape_key, scale)[None, :]


@partial(jax.jit, static_argnames=("static_key", "shape_key", "reference", "segments"))
def _normal_equations_jit(static_key, shape_key, arrays, z, scale, basis, x0s, reference=False, segments=None):
    """(‖r‖², Jᵀr, JᵀJ) of the residuals with respect to z (``reference``: J by ``jax.jacfwd``)."""
    if reference:
        r, J = _residuals_and_jacobian(static_key, shape_key, arrays, z, scale, basis, x0s, True)
        return jnp.sum(r**2), J.T @ r, J.T @ J
    K, v = _unpack(shape_key, z, scale, basis)
    eta, jtr, jtj = normal_equations(dict(static_key), arrays, K, v, x0s, basis, segments)
    col = _column_scale(shape_key, scale)
    return eta, jtr * col, jtj * col[:, None] * col[None, :]


_jacobian_jit = jax.jit(_residuals_and_jacobian, static_argnames=("static_key", "shape_key", "reference"))


def spline_basis_matrix(ts: Any, num_basis: int) -> np.ndarray:
    """Clamped cubic B-spline basis Φ [T+1, b] on ``ts``: K(t) = Φ C is C² in t (the paper's
    existence result is for C² laws) with ``num_basis`` = b coefficients per entry."""
    from scipy.interpolate import BSpline

    ts = np.asarray(ts, dtype=float)
    degree = 3
    if isinstance(num_basis, bool) or not isinstance(num_basis, (int, np.integer)) or num_basis < degree + 1:
        raise InputValueError(f"spline_basis must be None or an integer >= {degree + 1} (B-spline coefficients); it needs an integer num_basis >= {degree + 1}, got {num_basis!r}")
    if num_basis > ts.shape[0]:
        raise InputValueError(f"spline_basis = {num_basis} must not exceed the number of grid points; num_basis = {num_basis} exceeds the {ts.shape[0]} grid points")
    inner = np.linspace(ts[0], ts[-1], num_basis - degree + 1)
    knots = np.concatenate([[ts[0]] * degree, inner, [ts[-1]] * degree])
    return BSpline.design_matrix(ts, knots, degree).toarray()


class _Objective:
    """η, its gradient and Gauss–Newton normal equations for one problem, in scaled variables.

    The variable vector z holds (K·s, v) flattened, where s [n] scales the gain columns: K = z_K / s.
    """

    def __init__(self, problem: AttentionProblem, scale: np.ndarray, basis: np.ndarray | None = None) -> None:
        static, self.arrays = problem_parts(problem)
        self.static_key = tuple(static.items())
        T1 = int(problem.ts.shape[0])
        self.basis = jnp.eye(T1) if basis is None else jnp.asarray(basis, jnp.float64)
        self._pinv = None
        self.segments = causal_segments(np.eye(T1) if basis is None else basis)
        self.shape_key = (T1, problem.control_dim, problem.state_dim, int(self.basis.shape[1]))
        self.x0s = problem.particles
        self.scale = jnp.asarray(scale, jnp.float64)
        self.evaluations = 0

    def pack(self, K: jax.Array, v: jax.Array) -> jax.Array:
        """Coefficients of (K, v): exact on the grid basis, least squares on a spline basis."""
        if self._pinv is None:
            self._pinv = jnp.asarray(np.linalg.pinv(np.asarray(self.basis)))
        pinv = self._pinv
        C_K = jnp.einsum("bk,kmn->bmn", pinv, K)
        C_v = pinv @ v
        return jnp.concatenate([(C_K * self.scale[None, None, :]).ravel(), C_v.ravel()])

    def unpack(self, z: jax.Array) -> tuple[jax.Array, jax.Array]:
        return _unpack(self.shape_key, z, self.scale, self.basis)

    def _args(self, z):
        return (self.static_key, self.shape_key, self.arrays, z, self.scale, self.basis, self.x0s)

    def value(self, z) -> tuple[float, AttentionTerms]:
        self.evaluations += 1
        total, terms = _value_jit(*self._args(z))
        return float(total), terms

    def value_and_grad(self, z) -> tuple[float, AttentionTerms, jax.Array]:
        self.evaluations += 1
        (total, terms), grad = _value_and_grad_jit(*self._args(z))
        return float(total), terms, grad

    def normal_equations(self, z, *, reference: bool = False) -> tuple[float, np.ndarray, np.ndarray]:
        """(η, Jᵀr = ½∇η [Z], JᵀJ [Z, Z]) at z (``reference``: J by plain ``jax.jacfwd``)."""
        self.evaluations += 1
        total, jtr, jtj = _normal_equations_jit(*self._args(z), reference, self.segments)
        return float(total), np.asarray(jtr), np.asarray(jtj)

    def residuals_and_jacobian(self, z, *, reference: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Residuals r [R] (‖r‖² = η) and their Jacobian ∂r/∂z [R, Z]."""
        r, J = _jacobian_jit(*self._args(z), reference)
        return np.asarray(r), np.asarray(J)


def exact_gradient(problem: AttentionProblem, law: AffineLaw) -> tuple[AttentionTerms, jax.Array, jax.Array]:
    """η's terms and its exact gradient (dη/dK [T+1, m, n], dη/dv [T+1, m]) at ``law``."""
    _check_law(problem, law)
    obj = _Objective(problem, np.ones(problem.state_dim))
    _, terms, grad = obj.value_and_grad(obj.pack(law.K, law.v))
    gK, gv = obj.unpack(grad)  # scale = 1: unpack is the plain reshape
    return terms, gK, gv


# --------------------------------------------------------------------------------------------
# The paper's update direction (Algorithm 1)


def _paper_quantities(problem: AttentionProblem, K, v, center, density_solver: str):
    """Δv [T+1, m], ΔK [T+1, m, n] of Algorithm 1 along the nominal trajectory from ``center``."""
    system = problem.system
    ts = problem.ts
    dts = jnp.diff(ts)
    sub = problem.substeps

    def flow(x, k):
        return step(system, x, K[k], v[k], ts[k], dts[k], sub)

    def body(x, k):
        x_next = flow(x, k)
        jac = jax.jacfwd(flow)(x, k)
        return x_next, (x_next, jac)

    ks = jnp.arange(ts.shape[0] - 1)
    _, (xs, jacs) = jax.lax.scan(body, center, ks)
    states = jnp.concatenate([center[None], xs])  # [T+1, n]
    goal, W, gamma = problem.goal, problem.terminal_matrix, problem.terminal_weight

    def lam_T(x):  # λ at t = T (formula:lambda, Section IV)
        e = problem.output(x) - goal
        return gamma * e @ W @ e

    p_T = jax.grad(lam_T)(states[-1])

    def back(p, jac):
        p_k = jac.T @ p
        return p_k, p_k

    _, ps = jax.lax.scan(back, p_T, jacs, reverse=True)
    costates = jnp.concatenate([ps, p_T[None]])  # ∂λ/∂x at t_k, [T+1, n]
    controls = jnp.einsum("kmn,kn->km", K, states) + v
    f = jax.vmap(system.dynamics)(states, controls, ts)
    A, B = jax.vmap(jax.jacfwd(system.dynamics, argnums=(0, 1)))(states, controls, ts)
    _, logdets = jax.lax.scan(lambda c, j: (c - jnp.linalg.slogdet(j)[1],) * 2, 0.0, jacs)
    log_change = jnp.concatenate([jnp.zeros(1), logdets])
    rho_char = jnp.exp(problem.initial_density.log_pdf(center) + log_change)
    Kd, Kdd = time_derivative(K, ts), time_derivative(time_derivative(K, ts), ts)
    vd, vdd = time_derivative(v, ts), time_derivative(time_derivative(v, ts), ts)
    return dict(states=states, costates=costates, f=f, A=A, B=B, rho=rho_char, Kd=Kd, Kdd=Kdd, vd=vd, vdd=vdd)


def _monte_carlo_rho(problem: AttentionProblem, K, v, states_nominal, cells: int = 256):
    """ρ at the nominal states from N_pass/(N·cell volume) of the problem's particles (Algorithm 2)."""
    from .cost import _rollout  # local: avoid a cycle at import

    law = AffineLaw.tree_unflatten(None, (problem.ts, K, v))
    particles = _rollout(problem.system, law, problem.particles, problem.substeps, False).states
    lower, upper = problem.state_lower, problem.state_upper
    h = (upper - lower) / cells
    idx_p = jnp.floor((particles - lower) / h).astype(jnp.int64)  # [N, T+1, n]
    idx_x = jnp.floor((states_nominal - lower) / h).astype(jnp.int64)  # [T+1, n]
    same = jnp.all(idx_p == idx_x[None], axis=-1)  # [N, T+1]
    return jnp.sum(same, axis=0) / (particles.shape[0] * jnp.prod(h))


def paper_direction(
    problem: AttentionProblem, law: AffineLaw, *, density_solver: str = "characteristic"
) -> tuple[jax.Array, jax.Array, dict[str, jax.Array]]:
    """Algorithm 1's (ΔK [T+1, m, n], Δv [T+1, m]) at ``law`` and the quantities behind them
    (nominal states, costates ∂λ/∂x, ρ along the nominal path, f, A, B, stencil derivatives)."""
    _check_law(problem, law)
    check_choice(density_solver, "density_solver", DENSITY_SOLVERS)
    return _jitted_paper_direction(problem, density_solver)(law.K, law.v)


def _paper_direction_impl(problem: AttentionProblem, K, v, center, density_solver: str):
    q = _paper_quantities(problem, K, v, center, density_solver)
    if density_solver == "monte_carlo":
        q["rho"] = _monte_carlo_rho(problem, K, v, q["states"])
    B, A, f = q["B"], q["A"], q["f"]
    closed_loop_rate = (
        jnp.einsum("kij,kj->ki", A, f)
        + jnp.einsum("kij,kjl,kl->ki", B, K, f)
        + jnp.einsum("kij,kj->ki", B, q["vd"])
    )
    dv = (
        -q["rho"][:, None] * jnp.einsum("knm,kn->km", B, q["costates"])
        + q["vdd"]
        + 2 * jnp.einsum("kmn,kn->km", q["Kd"], f)
        + jnp.einsum("kmn,kn->km", K, closed_loop_rate)
    )
    dK = q["Kdd"] + jnp.einsum("kmi,kij,kjn->kmn", K, B, q["Kd"])
    return dK, dv, q


def _density_center(problem: AttentionProblem) -> jax.Array:
    dens = problem.initial_density
    for attr in ("center", "mean"):
        val = getattr(dens, attr, None)
        if val is not None:
            return jnp.asarray(val, jnp.float64)
    return jnp.mean(problem.particles, axis=0)


# --------------------------------------------------------------------------------------------
# Helpers


def _check_law(problem: AttentionProblem, law: AffineLaw) -> None:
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


def _gain_scale(problem: AttentionProblem, law: AffineLaw) -> np.ndarray:
    """RMS of each state over the particle trajectories of ``law`` (floored), [n]."""
    from .cost import _rollout

    states = _rollout(problem.system, law, problem.particles, problem.substeps, False).states
    rms = np.sqrt(np.nanmean(np.asarray(states) ** 2, axis=(0, 1)))
    floor = 1e-3 * max(float(np.nanmax(rms)), 1e-12)
    return np.where(np.isfinite(rms), np.maximum(rms, floor), 1.0)


def _write_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """Write ``payload`` atomically (see :func:`minattention._io.atomic_write`)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {k: np.asarray(v) for k, v in payload.items() if k != "meta"}
    arrays["meta"] = np.frombuffer(json.dumps(payload["meta"]).encode(), dtype=np.uint8)
    atomic_write(path, lambda fh: np.savez(fh, **arrays))


def _read_checkpoint(path: Path) -> dict[str, Any]:
    try:
        with np.load(Path(path)) as data:
            out = {k: data[k] for k in data.files}
    except (OSError, ValueError) as exc:
        raise InputValueError(f"cannot read checkpoint {str(path)!r}: {exc}") from None
    out["meta"] = json.loads(bytes(out["meta"]).decode())
    return out


def _check_warm_start(warm_start, problem: AttentionProblem, method, optimizer, spline_basis) -> GaussNewtonModel:
    """The Gauss–Newton model of ``warm_start`` if it fits this solve, else a clear error."""
    if isinstance(warm_start, Solution):
        model = warm_start.model
        if model is None:
            raise InputValueError(
                f"warm_start is a Solution of method={warm_start.method!r}, optimizer="
                f"{warm_start.optimizer!r}, which carries no Gauss-Newton model; warm starts need a "
                "solution of method='gradient', optimizer='gauss_newton'"
            )
    elif isinstance(warm_start, GaussNewtonModel):
        model = warm_start
    else:
        raise TypeError(f"warm_start must be a Solution, a GaussNewtonModel or None, got {type(warm_start).__name__}")
    if method != "gradient" or optimizer != "gauss_newton":
        raise InputValueError(
            f"warm_start applies to method='gradient', optimizer='gauss_newton' only, got "
            f"method={method!r}, optimizer={optimizer!r}"
        )
    shape = (int(problem.ts.shape[0]), problem.control_dim, problem.state_dim)
    if tuple(model.shape) != shape or model.spline_basis != spline_basis:
        raise InputValueError(
            f"warm_start belongs to a law of shape (T+1, m, n) = {tuple(model.shape)} with spline_basis = "
            f"{model.spline_basis!r}; this solve has {shape} and spline_basis = {spline_basis!r}; "
            "warm-start only from a solve on the same grid and parametrisation"
        )
    return model


class _Interrupted(Exception):
    pass


# --------------------------------------------------------------------------------------------
# solve


def solve(
    problem: AttentionProblem,
    law: AffineLaw,
    method: str = "gradient",
    *,
    optimizer: str = "gauss_newton",
    step_size: float = 2e-3,
    tolerance: float = 5e-5,
    max_iterations: int = 500,
    max_halvings: int = 30,
    rescale: bool = True,
    spline_basis: int | str | None = "auto",
    history_size: int = 10,
    paper_update: str = "printed",
    line_search_exit: str = "accepted",
    density_solver: str = "characteristic",
    jacobian: str = "sensitivity",
    warm_start: "Solution | GaussNewtonModel | None" = None,
    progress: bool | Callable[[IterationRecord], None] = False,
    checkpoint: str | os.PathLike | None = None,
    checkpoint_every: int = 10,
    resume: str | os.PathLike | None = None,
    throw: bool = False,
) -> Solution:
    """Improve ``law`` on ``problem`` by the chosen method (see the module docstring).

    Args:
        problem: the :class:`AttentionProblem`.
        law: the starting :class:`AffineLaw` on ``problem.ts``.
        method: ``"gradient"`` (exact gradient, default) or ``"paper"`` (Algorithm 1).
        optimizer: for ``"gradient"``: ``"gauss_newton"`` (default), ``"lbfgs"`` or ``"descent"``.
        step_size: ε0, the first trial step (paper 2e-3; for L-BFGS the first step is
            normalised so that the largest change of u is ε0·10³ N·m, then 1 on later iterations).
        tolerance: ε_tol of the stopping rule |Δη|/η ≤ ε_tol.
        max_iterations: cap on outer iterations; max_halvings: cap on halvings per line search.
        rescale: scale gain columns by the state RMS (L-BFGS and descent).
        spline_basis: an integer b optimises b clamped cubic B-spline coefficients per entry of
            K(t) and v(t) (C² laws, as in the paper's existence result; fewer variables and a far
            better conditioned problem: on Experiment 1 it reaches η ≈ 600 where the grid
            parametrisation stalls near 1.2e4). ``"auto"`` (default) is b = min(16, T+1) for
            ``method="gradient"`` and the grid for ``"paper"``; ``None`` optimises every grid value
            of K and v. The start is the least-squares projection of ``law`` on the spline
            space, and ``initial_terms`` are those of the projection.
        history_size: L-BFGS memory.
        paper_update, line_search_exit, density_solver: options of ``"paper"``.
        jacobian: how Gauss–Newton gets the Jacobian of the residuals: ``"sensitivity"``
            (default: forward state sensitivities from the n×n and n×m step Jacobians) or
            ``"autodiff"`` (plain ``jax.jacfwd`` through the rollout; the same matrix to rounding,
            slower: the reference the fast path is tested against).
        warm_start: a previous :class:`Solution` (or its :attr:`Solution.model`) of a problem with
            the same grid, sizes and parametrisation, e.g. before the goal moved; pass its
            ``solution.law`` as ``law``. Gauss–Newton then takes its first step with that solve's
            Gauss–Newton matrix at its final law (exact for a moved goal: the goal does not enter J)
            and the exact gradient, instead of a first linearisation. Gauss–Newton only.
        progress: True prints one line per iteration to stderr; a callable receives each
            :class:`IterationRecord`; False (default) is silent. Lines also go to the
            ``minattention.solve`` logger at INFO.
        checkpoint: path of a checkpoint file written atomically every ``checkpoint_every``
            accepted iterations, at the end, and on SIGINT/SIGTERM.
        resume: path of a checkpoint to continue from (same problem and method); the resumed
            solve ends with the same law as an uninterrupted one.
        throw: raise :class:`SolveError` when the solve does not converge.

    Returns:
        a :class:`Solution`.
    """
    if not isinstance(problem, AttentionProblem):
        raise TypeError(f"problem must be an AttentionProblem, got {type(problem).__name__}")
    _check_law(problem, law)
    check_choice(method, "method", METHODS)
    check_choice(optimizer, "optimizer", OPTIMIZERS)
    check_choice(paper_update, "paper_update", PAPER_UPDATES)
    check_choice(line_search_exit, "line_search_exit", LINE_SEARCH_EXITS)
    check_choice(density_solver, "density_solver", DENSITY_SOLVERS)
    check_choice(jacobian, "jacobian", JACOBIANS)
    step_size = check_positive(step_size, "step_size")
    tolerance = check_positive(tolerance, "tolerance")
    max_iterations = check_positive(max_iterations, "max_iterations", integer=True, minimum=0)
    max_halvings = check_positive(max_halvings, "max_halvings", integer=True, minimum=0)
    history_size = check_positive(history_size, "history_size", integer=True)
    checkpoint_every = check_positive(checkpoint_every, "checkpoint_every", integer=True)
    if isinstance(spline_basis, str):
        if spline_basis != "auto":
            raise InputValueError(f"spline_basis must be 'auto', None or an integer, got {spline_basis!r}")
        spline_basis = min(16, int(problem.ts.shape[0])) if method == "gradient" else None
    options = dict(
        method=method, optimizer=optimizer if method == "gradient" else None, step_size=step_size,
        tolerance=tolerance, max_iterations=max_iterations, max_halvings=max_halvings,
        rescale=bool(rescale), spline_basis=spline_basis, history_size=history_size, paper_update=paper_update,
        line_search_exit=line_search_exit, density_solver=density_solver, jacobian=jacobian,
    )
    warm_model = None if warm_start is None else _check_warm_start(warm_start, problem, method, optimizer, spline_basis)
    if not (np.all(np.isfinite(np.asarray(law.K))) and np.all(np.isfinite(np.asarray(law.v)))):
        raise InputValueError("law contains NaN/inf in K or v; start from a finite law")

    emit = _make_emitter(progress)
    start = time.perf_counter()
    use_scale = rescale and method == "gradient" and optimizer != "gauss_newton"  # LM is scale-invariant
    scale = _gain_scale(problem, law) if use_scale else np.ones(problem.state_dim)
    if spline_basis is not None and method != "gradient":
        raise InputValueError("spline_basis applies to method='gradient' only; Algorithm 1 updates grid values")
    basis = None if spline_basis is None else spline_basis_matrix(problem.ts, spline_basis)
    obj = _Objective(problem, scale, basis)
    if method == "paper":
        runner = _PaperRunner
    else:
        runner = _GaussNewtonRunner if optimizer == "gauss_newton" else _GradientRunner
    state = runner(problem, law, obj, options, emit, warm_model)
    if resume is not None:
        state.load(_read_checkpoint(Path(resume)))

    def save():
        if checkpoint is not None:
            _write_checkpoint(Path(checkpoint), state.dump())

    # SIGINT/SIGTERM are deferred to the end of the iteration in progress, so the checkpoint is
    # always written from a consistent state; a second signal stops at once (the checkpoint on
    # disk, written atomically, stays as it was).
    previous = {}
    pending: list[str] = []

    def on_signal(signum, frame):
        name = signal.Signals(signum).name
        if pending:
            raise _Interrupted(f"{name} (second signal; last checkpoint kept)")
        pending.append(name)

    in_main = __import__("threading").current_thread() is __import__("threading").main_thread()
    if in_main:
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, on_signal)
    status = state.status if state.converged else None  # a converged checkpoint: nothing to do
    blas_limit = single_threaded_blas()  # see minattention._threads: 700× faster small solves
    blas_limit.__enter__()
    try:
        while status is None:
            if pending:
                save()
                raise _Interrupted(pending[0])
            if state.iteration >= max_iterations:
                status = f"reached max_iterations = {max_iterations}"
                break
            status = state.iterate()
            if state.iteration % checkpoint_every == 0 and status is None:
                save()
    except _Interrupted as exc:
        if in_main:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            previous.clear()
        raise KeyboardInterrupt(f"interrupted by {exc}") from None
    finally:
        blas_limit.__exit__(None, None, None)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    state.status = status
    save()
    solution = state.solution(status, time.perf_counter() - start, law)
    start_terms = solution.initial_terms if basis is None else attention_terms(problem, law).as_dict()
    solution = dataclasses.replace(solution, start_law_terms=dict(start_terms))
    if throw and not solution.converged:
        raise SolveError(f"solve did not converge: {solution.status}")
    return solution


def _make_emitter(progress):
    def emit(record: IterationRecord) -> None:
        logger.info(record.line())
        if callable(progress):
            progress(record)
        elif progress:
            print(record.line(), file=sys.stderr, flush=True)

    return emit


class _RunnerBase:
    """Shared state of an iterative solve: current iterate, histories, checkpoint (de)serialisation."""

    def __init__(self, problem, law, obj: _Objective, options, emit, warm_model=None) -> None:
        self.problem, self.obj, self.options, self.emit = problem, obj, options, emit
        self.warm_model = warm_model  # a GaussNewtonModel (Gauss–Newton only; checked by solve)
        self.z = obj.pack(law.K, law.v)
        self.iteration = 0
        self.eps = options["step_size"]
        self.converged = False
        self.status: str | None = None
        self.nonfinite = 0
        self.records: list[IterationRecord] = []
        eta, terms = self._initial_eval()
        if not np.isfinite(eta):
            raise InputValueError(
                f"the initial law gives a non-finite cost (eta = {eta}); particles blow up under it"
            )
        self.eta = eta
        self.terms_hist = [self._terms_dict(terms)]
        self.initial_terms = self.terms_hist[0]

    @staticmethod
    def _terms_dict(terms: AttentionTerms) -> dict[str, float]:
        return {k: float(v) for k, v in terms._asdict().items()}

    def _initial_eval(self):
        return self.obj.value(self.z)

    def _record(self, eta, terms, step_size, halvings, accepted, nonfinite):
        rec = IterationRecord(
            iteration=self.iteration, eta=eta, terminal=terms["terminal"],
            state_attention=terms["state_attention"], time_attention=terms["time_attention"],
            step_size=step_size, halvings=halvings, accepted=accepted,
            nonfinite_trials=nonfinite, evaluations=self.obj.evaluations,
        )
        self.records.append(rec)
        self.emit(rec)

    def _fail(self, step_size, halvings, nonfinite, what: str) -> str:
        """Record a line search that found no acceptable step; return the stop reason."""
        self.nonfinite += nonfinite
        self._record(self.eta, self.terms_hist[-1], step_size, halvings, False, nonfinite)
        return f"line search failed: no decrease of eta after {halvings} {what} ({nonfinite} non-finite trial(s))"

    def _accept(self, z_new, eta_new, terms_new):
        """Accept a step; return the stop reason if the stopping rule holds."""
        rel = abs(self.eta - eta_new) / max(abs(self.eta), 1e-300)
        self.z, self.eta = z_new, eta_new
        self.terms_hist.append(self._terms_dict(terms_new))
        self.iteration += 1
        if rel <= self.options["tolerance"]:
            self.converged = True
            return f"converged: |d eta|/eta = {rel:.3e} <= tolerance {self.options['tolerance']:g}"
        return None

    def dump(self) -> dict[str, Any]:
        meta = {
            "version": _CHECKPOINT_VERSION,
            "options": self.options, "iteration": self.iteration,
            "eps": self.eps, "eta": self.eta, "converged": self.converged, "nonfinite": self.nonfinite,
            "status": self.status,
            "evaluations": self.obj.evaluations, "terms_hist": self.terms_hist,
            "records": [dataclasses.asdict(r) for r in self.records],
            "initial_terms": self.initial_terms, "particles": self.problem.num_particles,
            "seed": int(self.problem.seed),
        }
        return {"meta": meta, "z": np.asarray(self.z), "scale": np.asarray(self.obj.scale)}

    def load(self, data: dict[str, Any]) -> None:
        meta = data["meta"]
        if meta.get("version") != _CHECKPOINT_VERSION:
            raise InputValueError(f"checkpoint version {meta.get('version')} is not {_CHECKPOINT_VERSION}")
        for key in ("method", "optimizer", "paper_update", "spline_basis"):
            if meta["options"].get(key) != self.options.get(key):
                raise InputValueError(
                    f"checkpoint was written with {key} = {meta['options'].get(key)!r}, "
                    f"this solve uses {self.options.get(key)!r}"
                )
        if meta["particles"] != self.problem.num_particles or meta["seed"] != int(self.problem.seed):
            raise InputValueError("checkpoint was written for another particle count or seed")
        if data["z"].shape != np.asarray(self.z).shape:
            raise ShapeError(f"checkpoint holds {data['z'].shape[0]} variables, this problem has {self.z.shape[0]}")
        self.z = jnp.asarray(data["z"])
        self.obj.scale = jnp.asarray(data["scale"])
        self.iteration, self.eps, self.eta = meta["iteration"], meta["eps"], meta["eta"]
        self.converged, self.nonfinite = meta["converged"], meta["nonfinite"]
        self.status = meta.get("status")
        self.obj.evaluations = meta["evaluations"]
        self.terms_hist, self.initial_terms = meta["terms_hist"], meta["initial_terms"]
        self.records = [IterationRecord(**r) for r in meta["records"]]

    def model(self) -> GaussNewtonModel | None:
        return None

    def solution(self, status, wall_time, initial_law) -> Solution:
        K, v = self.obj.unpack(self.z)
        keys = ("total", "terminal", "state_attention", "time_attention")
        return Solution(
            law=AffineLaw(self.problem.ts, K, v), initial_law=initial_law,
            method=self.options["method"], optimizer=self.options["optimizer"],
            converged=bool(self.converged), status=status, iterations=self.iteration,
            eta_history=np.array([t["total"] for t in self.terms_hist]),
            terms_history={k: np.array([t[k] for t in self.terms_hist]) for k in keys},
            records=tuple(self.records), initial_terms=dict(self.initial_terms),
            final_terms=dict(self.terms_hist[-1]), evaluations=self.obj.evaluations,
            nonfinite_trials=self.nonfinite, wall_time=float(wall_time),
            num_particles=self.problem.num_particles,
            options=dict(self.options),
            model=self.model(),
        )


class _GradientRunner(_RunnerBase):
    """Exact-gradient descent or L-BFGS with a NaN-safe backtracking line search."""

    def _initial_eval(self):
        eta, terms, grad = self.obj.value_and_grad(self.z)
        self.grad = grad
        self.s_hist: list[jax.Array] = []
        self.y_hist: list[jax.Array] = []
        return eta, terms

    def _direction(self) -> jax.Array:
        g = self.grad
        if self.options["optimizer"] == "descent" or not self.s_hist:
            return -g
        q = g
        alphas = []
        for s, y in zip(reversed(self.s_hist), reversed(self.y_hist)):
            rho = 1.0 / jnp.dot(y, s)
            a = rho * jnp.dot(s, q)
            q = q - a * y
            alphas.append((rho, a, s, y))
        s, y = self.s_hist[-1], self.y_hist[-1]
        r = q * (jnp.dot(s, y) / jnp.dot(y, y))
        for rho, a, s, y in reversed(alphas):
            r = r + s * (a - rho * jnp.dot(y, r))
        return -r

    def iterate(self) -> str | None:
        lbfgs = self.options["optimizer"] == "lbfgs"
        d = self._direction()
        slope = float(jnp.dot(self.grad, d))
        if not np.isfinite(slope) or slope >= 0:  # memory gave no descent: restart from -g
            self.s_hist.clear(), self.y_hist.clear()
            d = -self.grad
            slope = float(jnp.dot(self.grad, d))
        if slope == 0.0:
            self.converged = True
            return "converged: the gradient is zero"
        if lbfgs:
            # First step (no curvature yet): largest change of a variable = 1e3·ε0 (N·m units).
            alpha = 1.0 if self.s_hist else 1e3 * self.options["step_size"] / float(jnp.max(jnp.abs(d)))
        else:
            alpha = self.eps
        halvings = nonfinite = 0
        while True:
            z_new = self.z + alpha * d
            eta_new, terms_new, grad_new = self.obj.value_and_grad(z_new)
            finite = np.isfinite(eta_new) and bool(jnp.all(jnp.isfinite(grad_new)))
            if not finite:
                nonfinite += 1
            armijo = 1e-4 * alpha * slope if lbfgs else 0.0
            if finite and eta_new < self.eta + armijo:
                break
            if halvings >= self.options["max_halvings"]:
                return self._fail(alpha, halvings, nonfinite, f"halvings (step {alpha:.3e})")
            alpha *= 0.5
            halvings += 1
        self.nonfinite += nonfinite
        if lbfgs:
            s, y = z_new - self.z, grad_new - self.grad
            if float(jnp.dot(s, y)) > 1e-12 * float(jnp.linalg.norm(s) * jnp.linalg.norm(y)):
                self.s_hist.append(s), self.y_hist.append(y)
                if len(self.s_hist) > self.options["history_size"]:
                    self.s_hist.pop(0), self.y_hist.pop(0)
        else:
            self.eps = 1.5 * alpha
        self.grad = grad_new
        reason = self._accept(z_new, eta_new, terms_new)
        self._record(eta_new, self.terms_hist[-1], alpha, halvings, True, nonfinite)
        return reason

    def dump(self):
        out = super().dump()
        out["grad"] = np.asarray(self.grad)
        k = len(self.s_hist)
        size = int(np.asarray(self.z).shape[0])
        out["s_hist"] = np.stack([np.asarray(s) for s in self.s_hist]) if k else np.zeros((0, size))
        out["y_hist"] = np.stack([np.asarray(y) for y in self.y_hist]) if k else np.zeros((0, size))
        return out

    def load(self, data):
        super().load(data)
        self.grad = jnp.asarray(data["grad"])
        self.s_hist = [jnp.asarray(s) for s in data["s_hist"]]
        self.y_hist = [jnp.asarray(y) for y in data["y_hist"]]


@jax.jit
def _damped_step(gn, grad_half, damping_diag, mu):
    """Solve (JᵀJ + μ diag(D)) δ = −Jᵀr. In XLA, not NumPy: OpenBLAS's spinning threads would
    compete with XLA's for the two cores (measured: 2.4× slower solves with NumPy's solve).
    Ill-conditioning is expected where a variable has no curvature (e.g. attention off): the
    damping is there for it, and a non-finite Cholesky solve falls back to least squares."""
    matrix = gn + mu * jnp.diag(damping_diag)
    chol = jnp.linalg.cholesky(matrix)
    delta = -jax.scipy.linalg.cho_solve((chol, True), grad_half)
    fallback = lambda: -jnp.linalg.lstsq(matrix, grad_half)[0]
    return jax.lax.cond(jnp.all(jnp.isfinite(delta)), lambda: delta, fallback)


class _GaussNewtonRunner(_RunnerBase):
    """Levenberg–Marquardt on η = ‖r(z)‖² with the exact Jacobian of the residuals.

    Every term of η is a sum of squares (:func:`minattention.cost.residual_blocks`), so the
    Gauss–Newton matrix JᵀJ is a positive semi-definite model of the Hessian that captures the
    very different sensitivities of the grid values (which ruin plain gradient descent here).
    Marquardt's scaling (damping μ·diag(JᵀJ)) makes the step invariant to the units of K and v.
    A trial that does not decrease η, or is non-finite, is rejected and μ grows ×4 (a
    "halving" in the records); an accepted step shrinks μ ÷3. ``step_size`` in the records is μ.

    Warm start (a :class:`GaussNewtonModel`): the first linearisation is replaced by the model's
    JᵀJ and the exact gradient at the start (reverse mode, about 1/15 of a linearisation's cost);
    every later iteration linearises as usual, so for a moved goal the iterates are those of a
    cold start to rounding, one linearisation cheaper. A chord variant that kept JᵀJ frozen for later
    iterations was measured and dropped: on Experiment 1 JᵀJ changes by ~9 % per step and the
    frozen steps needed 3–8 damping increases each.
    """

    def _initial_eval(self):
        model = self.warm_model
        self.mu = 1e-3  # as a cold start (the final μ of the previous solve, ~1e-6, overshoots)
        if model is not None:
            self._set_matrix(jnp.asarray(model.matrix))
            eta, terms, grad = self.obj.value_and_grad(self.z)
            self.grad_half = jnp.asarray(0.5 * np.asarray(grad))  # NumPy: no eager XLA op to compile here
            self.linearized_at_z = False
            return eta, terms
        self._linearize()
        return self.obj.value(self.z)

    def _set_matrix(self, gn):
        diag = np.diag(np.asarray(gn)).copy()
        self.damping_diag = jnp.asarray(np.maximum(diag, 1e-12 * max(float(diag.max()), 1e-300)))
        self.gn = jnp.asarray(gn)

    def _normal_equations(self, z):
        return self.obj.normal_equations(z, reference=self.options["jacobian"] == "autodiff")

    def _linearize(self):
        _, grad_half, gn = self._normal_equations(self.z)
        self.grad_half = jnp.asarray(grad_half)  # ½∇η = Jᵀr
        self._set_matrix(gn)
        self.linearized_at_z = True

    def iterate(self) -> str | None:
        halvings = nonfinite = 0
        if not bool(jnp.any(self.grad_half != 0)):
            self.converged = True
            return "converged: the gradient is zero"
        while True:
            delta = _damped_step(self.gn, self.grad_half, self.damping_diag, self.mu)
            z_new = self.z + jnp.asarray(delta)
            eta_new, terms_new = self.obj.value(z_new)
            finite = bool(np.isfinite(eta_new))
            nonfinite += 0 if finite else 1
            if finite and eta_new < self.eta:
                break
            if halvings >= self.options["max_halvings"]:
                return self._fail(self.mu, halvings, nonfinite, f"increases of the damping (mu {self.mu:.3e})")
            self.mu *= 4.0
            halvings += 1
        self.nonfinite += nonfinite
        mu_used = self.mu
        self.mu = max(self.mu / 3.0, 1e-12)
        reason = self._accept(z_new, eta_new, terms_new)
        self._record(eta_new, self.terms_hist[-1], mu_used, halvings, True, nonfinite)
        self.linearized_at_z = False
        if reason is None:
            self._linearize()
        return reason

    def model(self) -> "GaussNewtonModel":
        T1, m, n, nb = self.obj.shape_key
        matrix = np.asarray(self.gn) if self.linearized_at_z else None
        return GaussNewtonModel(
            (lambda z=self.z: self._normal_equations(z)[2]),
            spline_basis=self.options["spline_basis"], shape=(T1, m, n), matrix=matrix,
            warm_up=lambda obj=self.obj, z=self.z: jax.block_until_ready(obj.value_and_grad(z)[2]),
        )

    def dump(self):
        out = super().dump()
        out["mu"] = np.asarray(self.mu)
        return out

    def load(self, data):
        super().load(data)
        self.mu = float(data["mu"])
        self._linearize()


class _PaperRunner(_RunnerBase):
    """Algorithm 1 as printed (or with the corrected sign), with the paper's line search."""

    def iterate(self) -> str | None:
        K, v = self.obj.unpack(self.z)
        dK, dv, _ = _jitted_paper_direction(self.problem, self.options["density_solver"])(K, v)
        sign = -1.0 if self.options["paper_update"] == "printed" else 1.0
        d = self.obj.pack(sign * dK, sign * dv)
        eps = self.eps
        halvings = nonfinite = 0
        previous_trial = self.eta  # eta_(-1) of the printed exit: the current iterate
        printed_exit = self.options["line_search_exit"] == "printed"
        while True:
            z_new = self.z + eps * d
            eta_new, terms_new = self.obj.value(z_new)
            finite = np.isfinite(eta_new)
            nonfinite += 0 if finite else 1
            if finite and (eta_new <= previous_trial if printed_exit else eta_new < self.eta):
                break
            if finite:
                previous_trial = eta_new
            if halvings >= self.options["max_halvings"]:
                return self._fail(eps, halvings, nonfinite, f"halvings (eps {eps:.3e})")
            eps *= 0.5
            halvings += 1
        self.nonfinite += nonfinite
        self.eps = 1.5 * eps
        reason = self._accept(z_new, eta_new, terms_new)
        self._record(eta_new, self.terms_hist[-1], eps, halvings, True, nonfinite)
        return reason


# One compiled direction function per (problem, density solver); weak keys: no leak, no id reuse.
_PAPER_CACHE: "weakref.WeakKeyDictionary[AttentionProblem, dict[str, Any]]" = weakref.WeakKeyDictionary()


def _jitted_paper_direction(problem: AttentionProblem, density_solver: str):
    per_problem = _PAPER_CACHE.setdefault(problem, {})
    fn = per_problem.get(density_solver)
    if fn is None:
        center = _density_center(problem)
        fn = jax.jit(lambda K, v: _paper_direction_impl(problem, K, v, center, density_solver))
        per_problem[density_solver] = fn
    return fn
