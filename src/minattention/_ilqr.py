"""Iterative LQR (iLQR) on the rollout's time grid: the reference motion (x*, u*).

Problem contract
----------------
Shapes: ``T`` intervals on a grid ``ts`` [T+1] (s); ``n`` states, ``m`` controls.

    minimise over U = (u_0, …, u_{T−1})
        J(U) = Φ(x_T) + Σ_{k<T} Δt_k (u_kᵀ R u_k + ℓ(x_k, t_k))
    subject to x_0 = x0,  x_{k+1} = S_k(x_k, u_k),

where Φ is ``terminal_cost`` (a function of the final state, e.g. a weighted end-effector error
for the arm), R is ``control_cost_weight`` [m, m] and ℓ the optional ``running_state_cost``
(a rate, integrated with the left-point rule like the controls).

``S_k`` is *the same discretisation as the rollout*: :func:`minattention.simulate.step` with zero
gain, i.e. ``u_k`` held over ``[t_k, t_{k+1})`` and ``substeps`` classical RK4 steps
(docs/paper-errata-and-choices.md#sampled-data-hold). Hence a closed-loop :func:`~minattention.simulate.rollout` of a
law with ``K_k x*_k + v_k = u*_k`` reproduces the iLQR trajectory to rounding.

Controls have shape **[T, m]**, states [T+1, n]: a sampled-data control is one held value per
interval, and no interval starts at ``t_T``. (An :class:`~minattention.law.AffineLaw` still has
``K_T, v_T`` at the last grid point; :mod:`minattention.lqr` defines them.)

Algorithm (Li & Todorov 2004; Tassa, Erez & Todorov 2012)
---------------------------------------------------------
Each iteration linearises ``S_k`` by forward-mode autodiff (``A_k = ∂S/∂x``, ``B_k = ∂S/∂u``)
and takes gradients/Hessians of the costs by autodiff, runs a Riccati-like backward pass
(``lax.scan``) with Levenberg–Marquardt regularisation ``Q_uu + μ I`` (a failed Cholesky raises μ),
then a backtracking line search ``α = 1, ½, ¼, …`` on the feedback policy
``u_k = ū_k + α k_k + K_k (x_k − x̄_k)``. A trial is accepted when its cost is finite (NaN/inf
trials are rejected, not propagated) and it achieves at least ``armijo`` times the predicted
decrease. Stopping: the adjoint gradient ``∂J/∂U`` is small, the predicted or the achieved
relative decrease is below ``tolerance``, μ exceeds ``mu_max``, or ``max_iterations``.

The whole solve is one compiled ``lax.while_loop``: it is traced once per system, grid size,
cost *functions* and ``max_iterations``/``substeps``; arrays (``ts``, ``x0``, R, the arguments of a
``jax.tree_util.Partial`` cost) change without recompiling. Pass the same function objects (not a
fresh ``lambda`` per call) to reuse the compiled solver.
"""

from __future__ import annotations

from functools import partial
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import cho_solve
from jax.tree_util import Partial

from ._checks import (as_float_array, check_bound_pair, check_positive, check_spd, pytree_shape_key,
                      remembered_check)
from ._program_store import stored_jit
from .errors import InputValueError, ShapeError, SolveError
from .law import check_time_grid
from .simulate import _validate, step
from .systems import System

__all__ = [
    "ILQRResult",
    "ilqr",
    "trajectory_cost",
    "cost_gradient",
    "open_loop_rollout",
]

# Status codes of the compiled loop -> messages (the loop cannot carry strings).
_RUNNING, _GRAD, _RELCOST, _EXPECTED, _MAXITER, _MUMAX, _BADINIT = range(7)
_STATUS = {
    _RUNNING: "running",
    _GRAD: "converged: (projected) gradient norm below grad_tolerance",
    _RELCOST: "converged: relative cost decrease below tolerance",
    _EXPECTED: "converged: predicted relative decrease below tolerance",
    _MAXITER: "not converged: max_iterations reached",
    _MUMAX: "not converged: regularisation mu exceeded mu_max (no acceptable step; "
    "the problem may be badly scaled or the trajectory diverges)",
    _BADINIT: "not converged: cost of the initial controls is not finite (NaN/inf); "
    "start from other controls_init",
}
_CONVERGED = (_GRAD, _RELCOST, _EXPECTED)


class ILQRResult(NamedTuple):
    """Output of :func:`ilqr`.

    Attributes:
        states: x* [T+1, n], the trajectory of ``controls`` under the rollout discretisation.
        controls: u* [T, m], one held control per interval ``[t_k, t_{k+1})``.
        cost: J(u*) (float).
        cost_history: [iterations + 1] cost after each iteration (entry 0: initial controls).
        grad_norm_history: [iterations + 1] ``max |∂J/∂U|`` at the start of each iteration
            (the last entry: at the returned controls).
        regularization_history: [iterations + 1] μ after each iteration (entry 0: ``mu_init``).
        step_size_history: [iterations + 1] accepted α (0 where the step was rejected; entry 0 is 0).
        converged: whether a convergence criterion (not a limit) stopped the solve.
        iterations: number of backward/forward passes.
        status: a sentence saying why the solve stopped.
    """

    states: jax.Array
    controls: jax.Array
    cost: float
    cost_history: np.ndarray
    grad_norm_history: np.ndarray
    regularization_history: np.ndarray
    step_size_history: np.ndarray
    converged: bool
    iterations: int
    status: str


@jax.tree_util.register_pytree_node_class
class _SystemBox:
    """A system as a jit argument: a registered pytree (``LinearSystem``, ``TwoLinkArm``) passes
    its leaves as traced arrays, so new matrices do not recompile; any other object is static
    aux data (it must be hashable, as for :func:`~minattention.simulate.rollout`)."""

    __slots__ = ("system",)

    def __init__(self, system: Any) -> None:
        self.system = system

    def tree_flatten(self):
        leaves, treedef = jax.tree_util.tree_flatten(self.system)
        if treedef.num_nodes == 1 and len(leaves) == 1 and leaves[0] is self.system:
            return (), (True, self.system)  # not a pytree: static
        return leaves, (False, treedef)

    @classmethod
    def tree_unflatten(cls, aux, children):
        static, data = aux
        return cls(data if static else jax.tree_util.tree_unflatten(data, children))


class _Problem(NamedTuple):
    """Everything the compiled solver traces over (a pytree)."""

    box: _SystemBox  # the system
    ts: jax.Array  # [T+1]
    x0: jax.Array  # [n]
    R: jax.Array  # [m, m]
    terminal_cost: Partial  # x [n] -> scalar
    running_cost: Partial | None  # (x [n], t) -> scalar rate
    control_lower: jax.Array | None = None  # [m] (−inf: none); None: unbounded (a static choice)
    control_upper: jax.Array | None = None  # [m] (+inf: none)


class _Options(NamedTuple):
    """Float settings, traced (changing them does not recompile)."""

    tolerance: jax.Array
    grad_tolerance: jax.Array
    mu_init: jax.Array
    mu_min: jax.Array
    mu_max: jax.Array
    mu_factor: jax.Array
    armijo: jax.Array


class _Linearization(NamedTuple):
    A: jax.Array  # [T, n, n]  ∂S_k/∂x
    B: jax.Array  # [T, n, m]  ∂S_k/∂u
    lx: jax.Array  # [T, n]
    lu: jax.Array  # [T, m]
    lxx: jax.Array  # [T, n, n]
    lux: jax.Array  # [T, m, n]
    luu: jax.Array  # [T, m, m]
    px: jax.Array  # [n]     ∇Φ(x_T)
    pxx: jax.Array  # [n, n]  ∇²Φ(x_T)


# ----------------------------------------------------------------------------- model pieces
def _dynamics(problem: _Problem, substeps: int, x, u, t, dt):
    """S_k(x, u): exactly simulate.step with zero gain (u held, RK4)."""
    zero_gain = jnp.zeros((u.shape[0], x.shape[0]), x.dtype)
    return step(problem.box.system, x, zero_gain, u, t, dt, substeps)


def _stage_cost(problem: _Problem, x, u, t, dt):
    """Δt (uᵀ R u + ℓ(x, t)) of one interval."""
    rate = u @ problem.R @ u
    if problem.running_cost is not None:
        rate = rate + problem.running_cost(x, t)
    return dt * rate


def _rollout(problem: _Problem, substeps: int, U):
    """Open-loop states [T+1, n] of controls U [T, m]."""
    ts = problem.ts

    def body(x, inp):
        u, t, dt = inp
        x_next = _dynamics(problem, substeps, x, u, t, dt)
        return x_next, x_next

    _, xs = jax.lax.scan(body, problem.x0, (U, ts[:-1], jnp.diff(ts)))
    return jnp.concatenate([problem.x0[None], xs], axis=0)


def _cost(problem: _Problem, X, U):
    """J for states X [T+1, n] and controls U [T, m]."""
    ts = problem.ts
    stage = jax.vmap(partial(_stage_cost, problem))(X[:-1], U, ts[:-1], jnp.diff(ts))
    return jnp.sum(stage) + problem.terminal_cost(X[-1])


def _linearize(problem: _Problem, substeps: int, X, U) -> _Linearization:
    """Step Jacobians and cost derivatives along (X, U), all by autodiff."""
    ts = problem.ts
    args = (X[:-1], U, ts[:-1], jnp.diff(ts))
    dyn = partial(_dynamics, problem, substeps)
    A, B = jax.vmap(jax.jacfwd(dyn, argnums=(0, 1)))(*args)
    stage = partial(_stage_cost, problem)
    lx, lu = jax.vmap(jax.grad(stage, argnums=(0, 1)))(*args)
    (lxx, _), (lux, luu) = jax.vmap(jax.hessian(stage, argnums=(0, 1)))(*args)
    px = jax.grad(problem.terminal_cost)(X[-1])
    pxx = jax.hessian(problem.terminal_cost)(X[-1])
    return _Linearization(A, B, lx, lu, lxx, lux, luu, px, pxx)


def _adjoint_gradient(lin: _Linearization):
    """∂J/∂u_k [T, m] by the discrete adjoint λ_k = ℓ_x + A_kᵀ λ_{k+1}, λ_T = ∇Φ."""

    def body(lam, inp):
        A, B, lx, lu = inp
        return lx + A.T @ lam, lu + B.T @ lam

    _, g = jax.lax.scan(body, lin.px, (lin.A, lin.B, lin.lx, lin.lu), reverse=True)
    return g


def _clip_controls(problem: _Problem, u):
    """``u`` clipped to the control box (unchanged for an unbounded problem)."""
    if problem.control_lower is None:
        return u
    return jnp.clip(u, problem.control_lower, problem.control_upper)


def _projected_gradient(problem: _Problem, U, g):
    """∂J/∂U [T, m] with the components zeroed that push a control at its bound outwards (the
    first-order optimality measure of the box-constrained problem; ``g`` itself when unbounded)."""
    if problem.control_lower is None:
        return g
    blocked = ((U <= problem.control_lower) & (g > 0)) | ((U >= problem.control_upper) & (g < 0))
    return jnp.where(blocked, 0.0, g)


def _box_qp(H, g, lower, upper, iterations: int = 8):
    """argmin ½ δᵀHδ + gᵀδ subject to lower ≤ δ ≤ upper ([m]; H SPD [m, m]) by projected Newton
    (Bertsekas 1982; the box-DDP step of Tassa, Mansard & Todorov 2014), and the free set.

    Each iteration fixes the clamped set (at a bound with the gradient pushing out), takes the
    Newton step on the free components and backtracks (α = 1, ½, ¼, ⅛) on the QP value. The
    small fixed number of iterations suits the m ≤ a few controls of this library; the
    result is feasible whatever happens. Returns (δ [m], free [m] bool, ok)."""
    m = g.shape[0]
    eye = jnp.eye(m, dtype=g.dtype)
    value = lambda d: 0.5 * d @ H @ d + g @ d

    def free_hessian(free):
        both = free[:, None] & free[None, :]
        return jnp.where(both, H, eye)

    def body(_, carry):
        d, ok = carry
        grad = H @ d + g
        clamped = ((d <= lower) & (grad > 0)) | ((d >= upper) & (grad < 0))
        free = ~clamped
        chol = jnp.linalg.cholesky(free_hessian(free))
        ok = ok & jnp.all(jnp.isfinite(chol))
        newton = -cho_solve((chol, True), jnp.where(free, grad, 0.0))
        newton = jnp.where(free, newton, 0.0)
        trials = jnp.stack([jnp.clip(d + a * newton, lower, upper) for a in (1.0, 0.5, 0.25, 0.125)])
        values = jax.vmap(value)(trials)
        better = values < value(d)
        pick = jnp.argmax(better)
        d = jnp.where(jnp.any(better) & ok, trials[pick], d)
        return d, ok

    d0 = jnp.clip(jnp.zeros_like(g), lower, upper)
    d, ok = jax.lax.fori_loop(0, iterations, body, (d0, jnp.array(True)))
    grad = H @ d + g
    free = ~(((d <= lower) & (grad > 0)) | ((d >= upper) & (grad < 0)))
    return d, free, ok


def _backward_pass(lin: _Linearization, mu, U=None, lower=None, upper=None):
    """Feedforward k [T, m], feedback K [T, m, n], predicted decrease terms, success flag.

    Levenberg–Marquardt: the gains use ``Q_uu + μ I``; the value function is updated with the
    unregularised Q's (Tassa et al. 2012, eq. 11) so that it stays the cost-to-go of the policy.

    With a box (``lower``/``upper`` [m], the nominal controls ``U`` [T, m]) the controls
    ū_k + δ_k stay in it: the feedforward solves the box QP of :func:`_box_qp` and the feedback
    acts only on the free components (K = −H_ff⁻¹ Q_ux on them, 0 on the clamped ones: a
    clamped control cannot respond).
    """
    m = lin.B.shape[-1]
    eye = jnp.eye(m, dtype=lin.B.dtype)
    boxed = lower is not None

    def gains(Qu, Quu, Qux, u):
        H = Quu + mu * eye
        chol = jnp.linalg.cholesky(H)  # NaN when not positive-definite
        ok = jnp.all(jnp.isfinite(chol))
        if not boxed:
            return -cho_solve((chol, True), Qu), -cho_solve((chol, True), Qux), ok
        k, free, qp_ok = _box_qp(H, Qu, lower - u, upper - u)
        both = free[:, None] & free[None, :]
        chol_free = jnp.linalg.cholesky(jnp.where(both, H, eye))
        K = jnp.where(free[:, None], -cho_solve((chol_free, True), jnp.where(free[:, None], Qux, 0.0)), 0.0)
        return k, K, ok & qp_ok

    def body(carry, inp):
        Vx, Vxx, ok = carry
        A, B, lx, lu, lxx, lux, luu, u = inp
        Qx = lx + A.T @ Vx
        Qu = lu + B.T @ Vx
        Qxx = lxx + A.T @ Vxx @ A
        Qux = lux + B.T @ Vxx @ A
        Quu = luu + B.T @ Vxx @ B
        Quu = 0.5 * (Quu + Quu.T)
        k, K, step_ok = gains(Qu, Quu, Qux, u)
        ok = ok & step_ok
        Vx = Qx + K.T @ Quu @ k + K.T @ Qu + Qux.T @ k
        Vxx = Qxx + K.T @ Quu @ K + K.T @ Qux + Qux.T @ K
        Vxx = 0.5 * (Vxx + Vxx.T)
        return (Vx, Vxx, ok), (k, K, k @ Qu, 0.5 * k @ Quu @ k)

    init = (lin.px, 0.5 * (lin.pxx + lin.pxx.T), jnp.array(True))
    (_, _, ok), (k, K, dv1, dv2) = jax.lax.scan(
        body, init, (lin.A, lin.B, lin.lx, lin.lu, lin.lxx, lin.lux, lin.luu, U), reverse=True
    )
    return k, K, jnp.sum(dv1), jnp.sum(dv2), ok


def _forward_pass(problem: _Problem, substeps: int, X, U, k, K, alpha):
    """Roll out the policy u = ū + α k + K (x − x̄); returns (X', U', J')."""
    ts = problem.ts

    def body(x, inp):
        xbar, ubar, kk, KK, t, dt = inp
        u = _clip_controls(problem, ubar + alpha * kk + KK @ (x - xbar))
        x_next = _dynamics(problem, substeps, x, u, t, dt)
        return x_next, (x_next, u)

    _, (xs, us) = jax.lax.scan(body, problem.x0, (X[:-1], U, k, K, ts[:-1], jnp.diff(ts)))
    Xn = jnp.concatenate([problem.x0[None], xs], axis=0)
    return Xn, us, _cost(problem, Xn, us)


# ----------------------------------------------------------------------------- the solver
class _LoopState(NamedTuple):
    X: jax.Array
    U: jax.Array
    J: jax.Array
    mu: jax.Array
    it: jax.Array
    status: jax.Array
    pending: jax.Array  # status to report once the gradient at the new nominal is recorded
    costs: jax.Array
    gnorms: jax.Array
    mus: jax.Array
    alphas: jax.Array


@stored_jit(static_argnames=("substeps", "max_iterations", "max_line_search"))
def _solve(problem: _Problem, U0, opts: _Options, substeps: int, max_iterations: int, max_line_search: int):
    X0 = _rollout(problem, substeps, U0)
    J0 = _cost(problem, X0, U0)
    nan_hist = jnp.full((max_iterations + 1,), jnp.nan, dtype=J0.dtype)
    init = _LoopState(
        X0, U0, J0, opts.mu_init, jnp.array(0, jnp.int32),
        jnp.where(jnp.isfinite(J0), _RUNNING, _BADINIT).astype(jnp.int32), jnp.array(_RUNNING, jnp.int32),
        nan_hist.at[0].set(J0), nan_hist, nan_hist.at[0].set(opts.mu_init), nan_hist.at[0].set(0.0),
    )

    def cond(s: _LoopState):
        return s.status == _RUNNING

    def body(s: _LoopState):
        lin = _linearize(problem, substeps, s.X, s.U)
        gnorm = jnp.max(jnp.abs(_projected_gradient(problem, s.U, _adjoint_gradient(lin))))
        scale = jnp.maximum(jnp.abs(s.J), jnp.finfo(s.J.dtype).tiny)
        gnorms = s.gnorms.at[s.it].set(gnorm)
        grad_small = gnorm <= opts.grad_tolerance * jnp.maximum(1.0, jnp.abs(s.J))

        def iterate(_):
            k, K, dv1, dv2, bp_ok = _backward_pass(lin, s.mu, s.U, problem.control_lower, problem.control_upper)
            # Predicted decrease of the full step; with μ = 0 and convex Q_uu it is ½ Quᵀ Quu⁻¹ Qu.
            # Only an unregularised prediction counts: a large μ shrinks it artificially.
            predicted_small = bp_ok & (s.mu <= opts.mu_min) & (-(dv1 + dv2) <= opts.tolerance * scale)

            def ls_cond(c):
                i, accepted, *_ = c
                return bp_ok & ~predicted_small & ~accepted & (i < max_line_search)

            def ls_body(c):
                i, _, _, Xb, Ub, Jb = c
                alpha = 0.5 ** i.astype(s.J.dtype)
                Xn, Un, Jn = _forward_pass(problem, substeps, s.X, s.U, k, K, alpha)
                predicted = -(alpha * dv1 + alpha**2 * dv2)
                ok = jnp.isfinite(Jn) & jnp.all(jnp.isfinite(Xn)) & (s.J - Jn >= opts.armijo * predicted) & (Jn < s.J)
                return (
                    i + 1,
                    ok,
                    jnp.where(ok, alpha, 0.0),
                    jnp.where(ok, Xn, Xb),
                    jnp.where(ok, Un, Ub),
                    jnp.where(ok, Jn, Jb),
                )

            _, accepted, alpha, Xn, Un, Jn = jax.lax.while_loop(
                ls_cond, ls_body, (jnp.array(0), jnp.array(False), jnp.zeros_like(s.J), s.X, s.U, s.J)
            )
            # μ: shrink after success (to 0 below mu_min, so LQ problems get the exact Newton step),
            # grow after a failed backward pass or line search.
            mu_down = jnp.where(s.mu / opts.mu_factor < opts.mu_min, 0.0, s.mu / opts.mu_factor)
            mu_up = jnp.maximum(s.mu * opts.mu_factor, opts.mu_min)
            mu = jnp.where(accepted, mu_down, jnp.where(predicted_small, s.mu, mu_up))
            it = s.it + 1
            rel_small = accepted & ((s.J - Jn) <= opts.tolerance * scale)
            # Exits found here are reported by the next pass, after it has recorded the gradient at
            # the new nominal (so the linearisation is compiled once, inside the loop).
            pending = jnp.select(
                [rel_small, mu > opts.mu_max, it >= max_iterations], [_RELCOST, _MUMAX, _MAXITER], _RUNNING
            ).astype(jnp.int32)
            status = jnp.where(predicted_small, _EXPECTED, _RUNNING).astype(jnp.int32)
            # A predicted-small exit is no iteration (nothing was tried): keep the histories.
            it = jnp.where(predicted_small, s.it, it).astype(jnp.int32)
            keep = lambda hist, val: hist.at[it].set(jnp.where(predicted_small, hist[it], val))
            return _LoopState(
                Xn, Un, Jn, mu, it, status, pending,
                keep(s.costs, Jn), gnorms, keep(s.mus, mu), keep(s.alphas, alpha),
            )

        def stop(_):
            status = jnp.where(grad_small, _GRAD, s.pending).astype(jnp.int32)
            return s._replace(status=status, gnorms=gnorms)

        return jax.lax.cond(grad_small | (s.pending != _RUNNING), stop, iterate, None)

    return jax.lax.while_loop(cond, body, init)


# ----------------------------------------------------------------------------- input handling
def _as_partial(fn: Any, name: str) -> Partial:
    """Wrap a cost function as a pytree so arrays bound with ``Partial`` are traced, not baked in."""
    if isinstance(fn, Partial):
        return fn
    if not callable(fn):
        raise TypeError(f"{name} must be a function, got {type(fn).__name__}")
    return Partial(fn)


_SCALAR_FN_CHECKED: dict = {}  # keys of cost functions that passed _check_scalar_fn (bounded below)


def _check_scalar_fn(fn: Partial, name: str, *shapes) -> None:
    """Trace ``fn`` on float64 arguments of ``shapes`` and require a scalar; remembered per
    function and bound shapes (the trace costs ~0.5 ms, a twentieth of a warm solve)."""
    key = pytree_shape_key(fn)
    remembered_check(_SCALAR_FN_CHECKED, None if key is None else (key, shapes),
                     lambda: _check_scalar_fn_traced(fn, name, *shapes))


def _check_scalar_fn_traced(fn: Partial, name: str, *shapes) -> None:
    structs = [jax.ShapeDtypeStruct(s, jnp.float64) for s in shapes]
    try:
        out = jax.eval_shape(fn, *structs)
    except Exception as exc:
        sig = ", ".join(f"[{', '.join(map(str, s))}]" if s else "scalar" for s in shapes)
        raise ShapeError(f"{name} could not be evaluated on arguments of shape ({sig}): {exc}") from exc
    if getattr(out, "shape", None) != ():
        raise ShapeError(
            f"{name} must return a scalar, got shape {getattr(out, 'shape', type(out).__name__)}; "
            "sum or contract the cost to one number"
        )


def _build_problem(system, ts, x0, terminal_cost, control_cost_weight, running_state_cost):
    _validate(system)
    n, m = system.state_dim, system.control_dim
    ts = check_time_grid(ts)
    x0 = as_float_array(x0, "x0", (n,))
    R = check_spd(as_float_array(control_cost_weight, "control_cost_weight", (m, m), host=True), "control_cost_weight")
    term = _as_partial(terminal_cost, "terminal_cost")
    _check_scalar_fn(term, "terminal_cost(x)", (n,))
    run = None
    if running_state_cost is not None:
        run = _as_partial(running_state_cost, "running_state_cost")
        _check_scalar_fn(run, "running_state_cost(x, t)", (n,), ())
    return _Problem(_SystemBox(system), ts, x0, jnp.asarray(R), term, run)


def _check_controls(controls, problem: _Problem, name: str) -> jax.Array:
    T, m = problem.ts.shape[0] - 1, problem.R.shape[0]
    if controls is None:
        return jnp.zeros((T, m))
    controls = as_float_array(controls, name)
    if controls.shape != (T, m):
        raise ShapeError(
            f"{name} must have shape [T, m] = ({T}, {m}) (one held control per interval of ts), "
            f"got shape {tuple(controls.shape)}"
        )
    return controls


# ----------------------------------------------------------------------------- public API
def open_loop_rollout(system: System, ts: Any, x0: Any, controls: Any, *, substeps: int = 1) -> jax.Array:
    """States [T+1, n] of held controls [T, m] from x0 [n] (iLQR's dynamics S_k)."""
    _validate(system)
    problem = _build_problem(system, ts, x0, _zero_cost, np.eye(system.control_dim), None)
    U = _check_controls(controls, problem, "controls")
    substeps = check_positive(substeps, "substeps", integer=True)
    return _rollout_jit(problem, U, substeps)


def _zero_cost(x):
    return jnp.zeros((), x.dtype)


@partial(jax.jit, static_argnames=("substeps",))
def _rollout_jit(problem, U, substeps):
    return _rollout(problem, substeps, U)


def _checked(system, ts, x0, controls, terminal_cost, control_cost_weight, running_state_cost, substeps):
    """(problem, U, substeps) of :func:`trajectory_cost` and :func:`cost_gradient`, validated."""
    problem = _build_problem(system, ts, x0, terminal_cost, control_cost_weight, running_state_cost)
    return problem, _check_controls(controls, problem, "controls"), check_positive(substeps, "substeps", integer=True)


def trajectory_cost(
    system: System,
    ts: Any,
    x0: Any,
    controls: Any,
    *,
    terminal_cost: Callable[[jax.Array], jax.Array],
    control_cost_weight: Any,
    running_state_cost: Callable[[jax.Array, jax.Array], jax.Array] | None = None,
    substeps: int = 1,
) -> jax.Array:
    """The iLQR objective J(U) (scalar) for controls [T, m]; arguments as in :func:`ilqr`."""
    return _cost_jit(*_checked(system, ts, x0, controls, terminal_cost, control_cost_weight, running_state_cost, substeps))


@partial(jax.jit, static_argnames=("substeps",))
def _cost_jit(problem, U, substeps):
    return _cost(problem, _rollout(problem, substeps, U), U)


@partial(jax.jit, static_argnames=("substeps",))
def _gradient_jit(problem, U, substeps):
    X = _rollout(problem, substeps, U)
    return _adjoint_gradient(_linearize(problem, substeps, X, U))


def cost_gradient(
    system: System,
    ts: Any,
    x0: Any,
    controls: Any,
    *,
    terminal_cost: Callable[[jax.Array], jax.Array],
    control_cost_weight: Any,
    running_state_cost: Callable[[jax.Array, jax.Array], jax.Array] | None = None,
    substeps: int = 1,
) -> jax.Array:
    """∂J/∂U [T, m] by the discrete adjoint on iLQR's linearisation (the gradient iLQR tests).

    Units: cost per unit of control (e.g. per N·m). Arguments as in :func:`ilqr`.
    """
    return _gradient_jit(*_checked(system, ts, x0, controls, terminal_cost, control_cost_weight, running_state_cost, substeps))


def ilqr(
    system: System,
    ts: Any,
    x0: Any,
    *,
    terminal_cost: Callable[[jax.Array], jax.Array],
    control_cost_weight: Any,
    running_state_cost: Callable[[jax.Array, jax.Array], jax.Array] | None = None,
    controls_init: Any = None,
    max_iterations: int = 100,
    tolerance: float = 1e-10,
    grad_tolerance: float = 1e-9,
    max_line_search: int = 16,
    mu_init: float = 0.0,
    mu_min: float = 1e-6,
    mu_max: float = 1e10,
    mu_factor: float = 10.0,
    armijo: float = 1e-4,
    substeps: int = 1,
    control_lower: Any = None,
    control_upper: Any = None,
    throw: bool = False,
) -> ILQRResult:
    """Discrete-time iLQR for ``system`` on the grid ``ts`` (see the module docstring).

    Args:
        system: a system of the protocol. A registered pytree (``LinearSystem``, ``TwoLinkArm``)
            is traced, other (hashable) objects are compiled in as constants.
        ts: time grid [T+1] (s), strictly increasing.
        x0: initial state [n].
        terminal_cost: Φ(x) -> scalar for x [n]. A ``jax.tree_util.Partial`` may carry arrays
            (e.g. a goal), which then change without recompiling.
        control_cost_weight: R [m, m], symmetric positive-definite; the cost is
            ``Σ Δt_k u_kᵀ R u_k`` (no factor ½).
        running_state_cost: optional ℓ(x, t) -> scalar (cost per second).
        controls_init: initial controls [T, m]; default zeros.
        max_iterations: cap on backward/forward passes.
        tolerance: stop when the achieved (or predicted) decrease is below
            ``tolerance · |J|``.
        grad_tolerance: stop when ``max |∂J/∂U| <= grad_tolerance · max(1, |J|)``.
        max_line_search: trials α = 1, ½, … per iteration before μ is raised.
        mu_init: first Levenberg–Marquardt damping μ of ``Q_uu + μ I`` (units of R Δt: cost
            per control²).
        mu_min: μ is raised at least to ``mu_min`` after a failure and set to 0 below it after
            a success.
        mu_max: the solve stops when μ exceeds it.
        mu_factor: μ is multiplied by it after a failure and divided by it after a success.
        armijo: accepted trials reach this fraction of the predicted decrease.
        substeps: RK4 steps per interval (use the same value in ``rollout``).
        control_lower: optional lower bounds [m] on every control u_k (units of u; −inf where a
            component is unbounded; None: no lower bounds).
        control_upper: optional upper bounds [m] (as ``control_lower``). With a box, iLQR is
            box-constrained (control-limited DDP): the backward pass solves a box QP for the
            feedforward by projected Newton and gives the clamped components no feedback, the
            forward pass clips, ``controls_init`` is clipped into the box, and the gradient
            stop uses the projected gradient. Every returned control lies in the box.
        throw: raise :class:`~minattention.errors.SolveError` when not converged.

    Returns:
        :class:`ILQRResult` (states [T+1, n], controls [T, m], histories, status).
    """
    problem = _build_problem(system, ts, x0, terminal_cost, control_cost_weight, running_state_cost)
    U0 = _check_controls(controls_init, problem, "controls_init")
    if control_lower is not None or control_upper is not None:

        lower, upper = check_bound_pair(control_lower, control_upper, problem.R.shape[0], "control_lower", "control_upper", "m")
        problem = problem._replace(control_lower=lower, control_upper=upper)
        U0 = _clip_controls(problem, U0)
    max_iterations = check_positive(max_iterations, "max_iterations", integer=True)
    max_line_search = check_positive(max_line_search, "max_line_search", integer=True)
    substeps = check_positive(substeps, "substeps", integer=True)
    for name, val in (("tolerance", tolerance), ("grad_tolerance", grad_tolerance), ("mu_min", mu_min)):
        check_positive(val, name, minimum=0.0)
    check_positive(mu_init, "mu_init", minimum=0.0)
    check_positive(mu_max, "mu_max")
    check_positive(armijo, "armijo", minimum=0.0)
    if check_positive(mu_factor, "mu_factor") <= 1.0:
        raise InputValueError(f"mu_factor must be > 1 (it scales the regularisation), got {mu_factor}")
    # NumPy scalars go through jit's fast argument path (a jnp.asarray each costs ~50 µs).
    opts = _Options(*(np.float64(v) for v in (tolerance, grad_tolerance, mu_init, mu_min, mu_max, mu_factor, armijo)))
    out = _solve(problem, U0, opts, substeps, max_iterations, max_line_search)
    # One transfer of the scalars and histories (the states and controls stay JAX arrays).
    it, code, cost, costs, gnorms, mus, alphas = jax.device_get(
        (out.it, out.status, out.J, out.costs, out.gnorms, out.mus, out.alphas))
    it, code = int(it), int(code)
    result = ILQRResult(
        states=out.X,
        controls=out.U,
        cost=float(cost),
        cost_history=costs[: it + 1],
        grad_norm_history=gnorms[: it + 1],
        regularization_history=mus[: it + 1],
        step_size_history=alphas[: it + 1],
        converged=code in _CONVERGED,
        iterations=it,
        status=_STATUS[code],
    )
    if throw and not result.converged:
        raise SolveError(f"ilqr did not converge after {it} iterations: {result.status}")
    return result
