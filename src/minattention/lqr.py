"""Time-varying LQR around a reference (x*, u*): the initial gains K0 and feedforward v0.

Problem contract
----------------
Shapes: ``T`` intervals on a grid ``ts`` [T+1] (s); ``n`` states, ``m`` controls. The reference
is ``states`` x* [T+1, n] and ``controls`` u* [T, m] (one held control per interval, as returned by
:func:`minattention.ilqr.ilqr`). For deviations δx = x − x*, δu = u − u*, the LQ cost is

    δx_Tᵀ P_f δx_T + ∫_0^T (δxᵀ Q δx + δuᵀ R δu) dt                          (Q = 0 by default)

and the law (paper, Section III, eqs. K_initial / v_initial) is

    u = u* + K0 (x − x*),   i.e.  K0 = −R⁻¹ Bᵀ P  and  v0 = u* − K0 x*,

so ``K0 x* + v0 = u*`` at every grid point (to rounding).

Two discretisations (``method``):

* ``"discrete"`` (default): the Riccati recursion of the *sampled-data rollout itself*.
  ``A_k = ∂S_k/∂x``, ``B_k = ∂S_k/∂u`` are autodiff Jacobians of the held-control RK4 step
  :func:`minattention.simulate.step` (the map the rollout applies), and the interval cost is
  ``Δt_k (δxᵀQδx + δuᵀRδu)``::

      P_T = P_f
      K_k = −(R Δt_k + B_kᵀ P_{k+1} B_k)⁻¹ B_kᵀ P_{k+1} A_k
      P_k = Q Δt_k + (A_k + B_k K_k)ᵀ P_{k+1} (A_k + B_k K_k) + K_kᵀ R Δt_k K_k   (Joseph form)

  As Δt → 0 this is the paper's Riccati ODE and K_k → −R⁻¹BᵀP (its "discrete analogue"), and it
  is the exact optimum for the law the rollout runs (docs/paper-errata-and-choices.md#sampled-data-hold).
* ``"continuous"``: the paper's Riccati ODE −Ṗ = PA + AᵀP − PBR⁻¹BᵀP + Q, P(T) = P_f, with
  A(t), B(t) the continuous Jacobians of ``dynamics`` (linear in t over each interval between
  their values at (x*_k, u*_k) and (x*_{k+1}, u*_k)), and K_k = −R⁻¹B(t_k)ᵀP(t_k). With
  P_f = 10⁵ the ODE is stiff (rates ~ ‖B‖²P_f/R ~ 10⁹ s⁻¹), so it is integrated for
  S = P⁻¹, which obeys the non-stiff Ṡ = AS + SAᵀ − BR⁻¹Bᵀ + SQS (requires P_f positive-definite),
  with ``riccati_substeps`` RK4 steps per interval. Note: held over 12.5 ms, its gains near t = T
  (K(T) = −R⁻¹BᵀP_f ~ 10⁷) are far beyond what a sampled-data loop tolerates; use it to compare
  with the paper's formulas, not to roll out.

**The last grid point.** ``K_T, v_T`` act on no interval (the sampled-data law holds u_{T−1} up to
T). They are defined so that the law is continuous in the sense the attention cost sees:
``u*_T := u*_{T−1}`` (the held control extended), ``K_T = K_{T−1}`` for ``"discrete"`` (a
discrete gain needs an interval; copying gives a zero one-sided derivative K̇_T instead of an
artificial jump), and ``K_T = −R⁻¹B(x*_T, u*_{T−1})ᵀP_f`` for ``"continuous"`` (the ODE's value).
Either way ``v_T = u*_T − K_T x*_T``.

P_f and R have no defaults: they are the problem's weights (the paper's arm values are in
:mod:`minattention.paper`; :func:`minattention.initial_law` chooses the reading of P_f).
"""

from __future__ import annotations

from functools import partial
from typing import Any, Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import cho_factor, cho_solve

from ._checks import as_float_array, check_positive, check_shape, check_spd
from .errors import InputValueError, ShapeError
from .law import AffineLaw, check_time_grid
from ._ilqr import _SystemBox
from ._program_store import stored_jit
from .simulate import _validate, step
from .systems import System

__all__ = [
    "TVLQRResult",
    "tvlqr",
    "step_jacobians",
]

class TVLQRResult(NamedTuple):
    """Output of :func:`tvlqr`.

    Attributes:
        law: the :class:`~minattention.law.AffineLaw` (K0 [T+1, m, n], v0 [T+1, m]).
        P: Riccati matrices [T+1, n, n] on the grid (P[T] = P_f).
        K: = ``law.K`` [T+1, m, n].
        v: = ``law.v`` [T+1, m].
        A: [T, n, n] Jacobians used: ∂S_k/∂x (discrete) or ∂f/∂x at (x*_k, u*_k) (continuous).
        B: [T, n, m] likewise ∂S_k/∂u or ∂f/∂u.
        method: ``"discrete"`` or ``"continuous"``.
    """

    law: AffineLaw
    P: jax.Array
    K: jax.Array
    v: jax.Array
    A: jax.Array
    B: jax.Array
    method: str


def _step_jacobians(box, ts, X, U, substeps):
    """(∂S_k/∂x [T, n, n], ∂S_k/∂u [T, n, m]) of the held-control RK4 step along (X, U)."""
    system = box.system
    n, m = X.shape[-1], U.shape[-1]
    zero_gain = jnp.zeros((m, n), X.dtype)
    flow = lambda x, u, t, dt: step(system, x, zero_gain, u, t, dt, substeps)
    return jax.vmap(jax.jacfwd(flow, argnums=(0, 1)))(X[:-1], U, ts[:-1], jnp.diff(ts))


def _affine_terms(K, X, U):
    """v = u* − K x* on the grid, with u*_T := u*_{T−1} (the held control extended)."""
    u_ext = jnp.concatenate([U, U[-1:]], axis=0)
    return u_ext - jnp.einsum("kmn,kn->km", K, X)


@stored_jit(static_argnames=("substeps",))
def _discrete(box, ts, X, U, P_f, R, Q, substeps):
    A, B = _step_jacobians(box, ts, X, U, substeps)

    def body(P, inp):
        Ak, Bk, dt = inp
        Rd = R * dt
        S = Rd + Bk.T @ P @ Bk
        K = -cho_solve(cho_factor(0.5 * (S + S.T), lower=True), Bk.T @ P @ Ak)
        Acl = Ak + Bk @ K
        # Joseph form: a sum of PSD terms, so rounding cannot make P indefinite.
        P_new = Q * dt + Acl.T @ P @ Acl + K.T @ Rd @ K
        P_new = 0.5 * (P_new + P_new.T)
        return P_new, (P_new, K)

    _, (Ps, Ks) = jax.lax.scan(body, P_f, (A, B, jnp.diff(ts)), reverse=True)
    P = jnp.concatenate([Ps, P_f[None]], axis=0)
    K = jnp.concatenate([Ks, Ks[-1:]], axis=0)  # K_T := K_{T-1} (see module docstring)
    return P, K, _affine_terms(K, X, U), A, B


@partial(jax.jit, static_argnames=("riccati_substeps",))
def _continuous(box, ts, X, U, P_f, R, Q, riccati_substeps):
    lin = jax.vmap(jax.jacfwd(box.system.dynamics, argnums=(0, 1)))
    A0, B0 = lin(X[:-1], U, ts[:-1])  # at (x*_k, u*_k, t_k)
    A1, B1 = lin(X[1:], U, ts[1:])  # at (x*_{k+1}, u*_k, t_{k+1}): same held control
    Rinv = jnp.linalg.inv(R)

    def rate(S, Ak, Bk):
        return Ak @ S + S @ Ak.T - Bk @ Rinv @ Bk.T + S @ Q @ S

    def interval(S, inp):
        # Integrate from t_{k+1} back to t_k; s runs from 1 to 0 along the interval.
        a0, b0, a1, b1, dt = inp
        h = 1.0 / riccati_substeps

        def sub(i, S):
            s = 1.0 - i * h
            AB = lambda s: (a0 + s * (a1 - a0), b0 + s * (b1 - b0))
            f = lambda S, s: dt * rate(S, *AB(s))  # dS/ds; we step s downwards (−h)
            k1 = f(S, s)
            k2 = f(S - 0.5 * h * k1, s - 0.5 * h)
            k3 = f(S - 0.5 * h * k2, s - 0.5 * h)
            k4 = f(S - h * k3, s - h)
            S = S - (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
            return 0.5 * (S + S.T)

        S = jax.lax.fori_loop(0, riccati_substeps, sub, S)
        return S, S

    S_f = jnp.linalg.inv(P_f)
    _, Ss = jax.lax.scan(interval, S_f, (A0, B0, A1, B1, jnp.diff(ts)), reverse=True)
    P = jnp.linalg.inv(jnp.concatenate([Ss, S_f[None]], axis=0))
    P = (0.5 * (P + jnp.swapaxes(P, -1, -2))).at[-1].set(P_f)
    B_grid = jnp.concatenate([B0, B1[-1:]], axis=0)  # B(t_k) at every grid point
    K = -jnp.einsum("ij,kaj,kab->kib", Rinv, B_grid, P)
    return P, K, _affine_terms(K, X, U), A0, B0


def step_jacobians(system: System, ts: Any, states: Any, controls: Any, *, substeps: int = 1):
    """(A_k = ∂S_k/∂x [T, n, n], B_k = ∂S_k/∂u [T, n, m]) of the rollout step along (x*, u*)."""
    _validate(system)
    ts, X, U = _check_reference(system, ts, states, controls)
    substeps = check_positive(substeps, "substeps", integer=True)
    return _step_jacobians_jit(_SystemBox(system), ts, X, U, substeps)


_step_jacobians_jit = jax.jit(_step_jacobians, static_argnums=4)


def _check_reference(system, ts, states, controls):
    n, m = system.state_dim, system.control_dim
    ts = check_time_grid(ts)
    T = ts.shape[0] - 1
    X = as_float_array(states, "states")
    if X.shape != (T + 1, n):
        raise ShapeError(f"states must have shape [T+1, n] = ({T + 1}, {n}), got shape {tuple(X.shape)}")
    U = as_float_array(controls, "controls")
    if U.shape != (T, m):
        raise ShapeError(
            f"controls must have shape [T, m] = ({T}, {m}) (one held control per interval), "
            f"got shape {tuple(U.shape)}"
        )
    return ts, X, U


def _check_weight(value, name, size, *, semi):
    arr = as_float_array(value, name)
    check_shape(arr, name, (size, size))
    return jnp.asarray(check_spd(arr, name, semi=semi))


def tvlqr(
    system: System,
    ts: Any,
    states: Any,
    controls: Any,
    *,
    P_f: Any,
    R: Any,
    Q: Any = None,
    method: Literal["discrete", "continuous"] = "discrete",
    substeps: int = 1,
    riccati_substeps: int = 16,
) -> TVLQRResult:
    """Backward Riccati recursion around (x*, u*) and the law K0 = −R⁻¹BᵀP, v0 = u* − K0 x*.

    Args:
        system: a system of the protocol.
        ts: time grid [T+1] (s).
        states: x* [T+1, n]; controls: u* [T, m] (held per interval).
        P_f: terminal weight [n, n], symmetric positive-semidefinite (positive-definite for
            ``"continuous"``); required (the paper's: :data:`minattention.paper.P_F_PRINTED`).
        R: control weight [m, m], symmetric positive-definite, per second; required (the
            paper's: :data:`minattention.paper.R`).
        Q: state weight [n, n] per second, symmetric positive-semidefinite; default 0.
        method: ``"discrete"`` (Riccati of the rollout's step; exact for the sampled-data law)
            or ``"continuous"`` (the paper's Riccati ODE). See the module docstring.
        substeps: RK4 steps per interval of the rollout step (``"discrete"``; match ``rollout``).
        riccati_substeps: RK4 steps per interval for the ``"continuous"`` ODE.

    Returns:
        :class:`TVLQRResult` with the law, P [T+1, n, n] and the Jacobians used.
    """
    _validate(system)
    n, m = system.state_dim, system.control_dim
    ts, X, U = _check_reference(system, ts, states, controls)
    if method not in ("discrete", "continuous"):
        raise InputValueError(f"method must be 'discrete' or 'continuous', got {method!r}")
    P_f = _check_weight(P_f, "P_f", n, semi=method == "discrete")
    R = _check_weight(R, "R", m, semi=False)
    Q = jnp.zeros((n, n)) if Q is None else _check_weight(Q, "Q", n, semi=True)
    if method == "discrete":
        substeps = check_positive(substeps, "substeps", integer=True)
        P, K, v, A, B = _discrete(_SystemBox(system), ts, X, U, P_f, R, Q, substeps)
    else:
        riccati_substeps = check_positive(riccati_substeps, "riccati_substeps", integer=True)
        P, K, v, A, B = _continuous(_SystemBox(system), ts, X, U, P_f, R, Q, riccati_substeps)
    law = AffineLaw(ts, K, v)
    return TVLQRResult(law, P, K, v, A, B, method)
