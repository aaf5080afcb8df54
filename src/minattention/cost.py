"""Attention and terminal costs of an affine law (the discretised η of the paper).

Shapes: N particles, T intervals (T+1 grid points), n states, m controls, p outputs.

Given particle trajectories ``x_i(t_k)`` [N, T+1, n] of the sampled-data law and the held
controls extended to the last grid point, ``u_{i,k} = K_k x_{i,k} + v_k`` [N, T+1, m]:

* **terminal** ``γ · mean_i ‖W^{1/2}(φ(x_{i,T}) − φ_f)‖²`` — the particle estimate of
  ``γ ∫ ‖φ(x) − φ_f‖² ρ(x, T) dx`` (Section IV).
* **state attention** ``∫ ‖∂u/∂x‖² = Σ_k ω_k ‖K_k‖_F²`` (trapezoid weights ω_k over time). With
  ``attention_domain="density"`` the integrand is weighted by ρ(x, t), whose mass is one, so the
  term is independent of x; with ``"box"`` it is multiplied by the box volume |X|.
* **time attention** ``∫∫ w ‖∂u/∂t‖²``:

  - ``time_derivative="total"``: du/dt = K̇x + K f + v̇ along each trajectory. With
    ``time_stencil="difference"`` (default) it is integrated exactly for a control that is
    linear between grid points, ``Σ_k ‖u_{k+1} − u_k‖² / Δt_k``, averaged over particles.
    The centred stencil of the paper cannot see grid-to-grid zig-zag (NOTES.md); it is
    available as ``time_stencil="centred"`` (trapezoid of the squared centred derivative).
  - ``time_derivative="partial"``: ∂u/∂t = K̇x + v̇ at fixed x, ``Σ_k ½(‖ΔK_k x_k + Δv_k‖² +
    ‖ΔK_k x_{k+1} + Δv_k‖²)/Δt_k`` over particles (difference stencil), or the centred variant.
  - ``attention_domain="box"`` (as printed): ∫_X ‖K̇x + v̇‖² dx in closed form from the box's
    moments, ``|X| (tr(K̇ S K̇ᵀ) + 2 v̇ᵀ K̇ μ + ‖v̇‖²)`` with μ, S the mean and second moment of
    the uniform distribution on X (only the partial derivative is defined there).

Everything here is a pure JAX function, differentiable with respect to K and v.
"""

from __future__ import annotations

from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .law import AffineLaw, time_derivative
from .simulate import _rollout, held_step

__all__ = ["AttentionTerms", "attention_terms", "trapezoid_weights", "box_moments", "grid_oscillation"]


class AttentionTerms(NamedTuple):
    """The terms of η (each a scalar). ``total = terminal + state_attention + time_attention``."""

    total: jax.Array
    terminal: jax.Array
    state_attention: jax.Array
    time_attention: jax.Array

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in self._asdict().items()}


def trapezoid_weights(ts: jax.Array) -> jax.Array:
    """Weights ω [T+1] with Σ ω_k g(t_k) the trapezoid rule on the grid ``ts`` (s)."""
    dts = jnp.diff(ts)
    return jnp.concatenate([dts[:1] / 2, (dts[:-1] + dts[1:]) / 2, dts[-1:] / 2])


def box_moments(lower: jax.Array, upper: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Volume |X|, mean μ [n] and second moment S = E[x xᵀ] [n, n] of the uniform box."""
    volume = jnp.prod(upper - lower)
    mean = (lower + upper) / 2
    var = (upper - lower) ** 2 / 12
    second = jnp.outer(mean, mean) + jnp.diag(var)
    return volume, mean, second


def _closed_loop_controls(K: jax.Array, v: jax.Array, states: jax.Array) -> jax.Array:
    """u_{i,k} = K_k x_{i,k} + v_k [N, T+1, m] for states [N, T+1, n]."""
    return jnp.einsum("kmn,ikn->ikm", K, states) + v[None]


def _time_residuals(static: dict, arrays: dict, K, v, states) -> jax.Array:
    """Residuals r (flat) with ‖r‖² = the time-attention term (before the weight a_t)."""
    domain = static["attention_domain"]
    deriv = static["time_derivative"]
    stencil = static["time_stencil"]
    ts = arrays["ts"]
    dts = jnp.diff(ts)
    if domain == "box":
        # |X| Σ_k w_k E_uniform‖K̇x + v̇‖² = |X| Σ_k w_k ‖[K̇ v̇] L‖², L Lᵀ = E[(x, 1)(x, 1)ᵀ].
        volume, mean, second = box_moments(arrays["lower"], arrays["upper"])
        moments = jnp.block([[second, mean[:, None]], [mean[None, :], jnp.ones((1, 1))]])
        chol = jnp.linalg.cholesky(moments)
        if stencil == "difference":
            K_rate = jnp.diff(K, axis=0) / dts[:, None, None]
            v_rate = jnp.diff(v, axis=0) / dts[:, None]
            weights = dts
        else:
            K_rate = time_derivative(K, ts)
            v_rate = time_derivative(v, ts)
            weights = trapezoid_weights(ts)
        affine = jnp.concatenate([K_rate, v_rate[:, :, None]], axis=2)  # [k, m, n+1]
        r = jnp.einsum("kmi,ij->kmj", affine, chol) * jnp.sqrt(volume * weights)[:, None, None]
        return r.ravel()
    num = states.shape[0]
    if deriv == "total":
        u = _closed_loop_controls(K, v, states)  # [N, T+1, m]
        if stencil == "difference":
            # exact ∫‖du/dt‖² dt for u linear between grid points: Σ ‖Δu‖²/Δt
            return (jnp.diff(u, axis=1) / jnp.sqrt(num * dts)[None, :, None]).ravel()
        rate = jax.vmap(lambda ui: time_derivative(ui, ts))(u)
        return (rate * jnp.sqrt(trapezoid_weights(ts) / num)[None, :, None]).ravel()
    # partial derivative at fixed x
    if stencil == "difference":
        dK = jnp.diff(K, axis=0)  # [T, m, n]
        dv = jnp.diff(v, axis=0)  # [T, m]
        at_start = jnp.einsum("kmn,ikn->ikm", dK, states[:, :-1]) + dv[None]
        at_end = jnp.einsum("kmn,ikn->ikm", dK, states[:, 1:]) + dv[None]
        scale = jnp.sqrt(0.5 / (num * dts))[None, :, None]
        return jnp.concatenate([(at_start * scale).ravel(), (at_end * scale).ravel()])
    K_rate = time_derivative(K, ts)
    v_rate = time_derivative(v, ts)
    rate = jnp.einsum("kmn,ikn->ikm", K_rate, states) + v_rate[None]
    return (rate * jnp.sqrt(trapezoid_weights(ts) / num)[None, :, None]).ravel()


def residual_blocks(static: dict, arrays: dict, K, v, states) -> tuple[jax.Array, jax.Array, jax.Array]:
    """η as a sum of squares: flat residuals (terminal, state attention, time attention).

    ``‖r_terminal‖² + ‖r_state‖² + ‖r_time‖² = η``; the Gauss–Newton solver uses the Jacobian
    of their concatenation. Every term of η is defined here, once.
    """
    r_terminal = _terminal_residuals(static, arrays, states[:, -1], states.shape[0]).ravel()
    r_state = _state_residuals(static, arrays, K).ravel()
    r_time = jnp.sqrt(arrays["a_t"]) * _time_residuals(static, arrays, K, v, states)
    return r_terminal, r_state, r_time


def _terminal_residuals(static: dict, arrays: dict, final_states, num: int) -> jax.Array:
    """[N', p] residuals sqrt(γ/N) W^{1/2}(φ(x_T) − φ_f) of final states [N', n], N particles in all."""
    err = jax.vmap(static["output"])(final_states) - arrays["goal"][None]
    return jnp.sqrt(arrays["gamma"] / num) * err @ arrays["W_sqrt"]


def _state_residuals(static: dict, arrays: dict, K) -> jax.Array:
    """[T+1, m, n] residuals sqrt(ω_k a_x (|X|)) K_k of the state-attention term."""
    state_scale = trapezoid_weights(arrays["ts"]) * arrays["a_x"]
    if static["attention_domain"] == "box":
        state_scale = state_scale * box_moments(arrays["lower"], arrays["upper"])[0]
    return K * jnp.sqrt(state_scale)[:, None, None]


def _terms_from_states(static: dict, arrays: dict, K, v, states) -> AttentionTerms:
    r_terminal, r_state, r_time = residual_blocks(static, arrays, K, v, states)
    terminal, state_att, time_att = (jnp.sum(r**2) for r in (r_terminal, r_state, r_time))
    return AttentionTerms(terminal + state_att + time_att, terminal, state_att, time_att)


def _psd_sqrt(matrix) -> jax.Array:
    """Symmetric square root S (S S = W) of a positive semi-definite matrix."""
    eigval, eigvec = np.linalg.eigh(np.asarray(matrix))
    return jnp.asarray((eigvec * np.sqrt(np.clip(eigval, 0.0, None))) @ eigvec.T)


def problem_parts(problem: Any) -> tuple[dict, dict]:
    """Split a problem into static configuration (hashable choices, functions) and arrays."""
    static = {
        "system": problem.system,
        "output": problem.output,
        "attention_domain": problem.attention_domain,
        "time_derivative": problem.time_derivative,
        "time_stencil": problem.time_stencil,
        "substeps": problem.substeps,
    }
    arrays = {
        "ts": problem.ts,
        "goal": problem.goal,
        "gamma": jnp.asarray(problem.terminal_weight),
        "W_sqrt": _psd_sqrt(problem.terminal_matrix),
        "lower": problem.state_lower,
        "upper": problem.state_upper,
        "a_x": jnp.asarray(problem.attention_weight * problem.state_attention_weight),
        "a_t": jnp.asarray(problem.attention_weight * problem.time_attention_weight),
    }
    return static, arrays


def evaluate_residuals(static: dict, arrays: dict, K: jax.Array, v: jax.Array, x0s: jax.Array) -> jax.Array:
    """All residuals of η, concatenated (‖r‖² = η). Pure; jit or differentiate it."""
    law = AffineLaw.tree_unflatten(None, (arrays["ts"], K, v))
    states = _rollout(static["system"], law, x0s, static["substeps"], False).states
    return jnp.concatenate(residual_blocks(static, arrays, K, v, states))


def evaluate(static: dict, arrays: dict, K: jax.Array, v: jax.Array, x0s: jax.Array) -> tuple[AttentionTerms, jax.Array]:
    """Roll out ``x0s`` under (K, v) and return (terms of η, states [N, T+1, n]). Pure; jit it."""
    law = AffineLaw.tree_unflatten(None, (arrays["ts"], K, v))
    result = _rollout(static["system"], law, x0s, static["substeps"], False)
    return _terms_from_states(static, arrays, K, v, result.states), result.states


@partial(jax.jit, static_argnums=0)
def _terms_jit(static_key: tuple, arrays: dict, K: jax.Array, v: jax.Array, x0s: jax.Array) -> AttentionTerms:
    return evaluate(dict(static_key), arrays, K, v, x0s)[0]


def attention_terms(problem: Any, law: AffineLaw, x0s: jax.Array | None = None) -> AttentionTerms:
    """The terms of η for ``law`` on ``problem`` (particles: ``problem.particles`` by default).
    Compiled once per static configuration (as the solver's objective)."""
    static, arrays = problem_parts(problem)
    x0s = problem.particles if x0s is None else x0s
    return _terms_jit(tuple(static.items()), arrays, law.K, law.v, x0s)


def grid_oscillation(values: jax.Array) -> jax.Array:
    """Grid-to-grid zig-zag of a sequence ``values`` [T+1, ...]: the ratio of the energy of the
    second difference to that of the first difference, ``Σ‖Δ²z‖² / (4 Σ‖Δz‖²)``.

    A smooth sequence gives ≈ 0; the alternating sequence (−1)^k gives 1 (its maximum).
    """
    d1 = jnp.diff(values, axis=0)
    d2 = jnp.diff(values, n=2, axis=0)
    return jnp.sum(d2**2) / (4 * jnp.sum(d1**2) + 1e-300)


def state_sensitivities(system, ts, K, v, x0s, substeps: int = 1, basis=None) -> tuple[jax.Array, jax.Array]:
    """States [N, T+1, n] and their sensitivities ∂x_{i,k}/∂z [N, T+1, n, Z] to the law's
    parameters z = (C_K.ravel(), C_v.ravel()), where K = Φ C_K and v = Φ C_v for a time basis
    Φ = ``basis`` [T+1, b] (default identity: z are the grid values, Z = (T+1)(mn + m)), by the
    forward recursion

        S_{k+1} = (F_k + G_k K_k) S_k + G_k ∂u_k/∂z,   F_k = ∂x_{k+1}/∂x_k|_u,  G_k = ∂x_{k+1}/∂u_k,

    with ∂u_k/∂C_K[b, a, c] = Φ[k, b] δ_a x_k[c] and ∂u_k/∂C_v[b, a] = Φ[k, b] δ_a. It needs the
    n×n and n×m step Jacobians only (n + m tangents per step), instead of pushing Z tangents
    through every Runge–Kutta stage as ``jax.jacfwd`` of the rollout would.
    """
    n_t = ts.shape[0]
    m, n = K.shape[1], K.shape[2]
    basis = jnp.eye(n_t, dtype=K.dtype) if basis is None else basis
    dts = jnp.diff(ts)

    def held(x, u, t, dt):
        return held_step(system, x, u, t, dt, substeps)

    def one_particle(x0):
        def body(carry, k):
            x, sens = carry
            u = K[k] @ x + v[k]
            x_next = held(x, u, ts[k], dts[k])
            F, G = jax.jacfwd(held, argnums=(0, 1))(x, u, ts[k], dts[k])
            direct_K = jnp.einsum("ia,b,c->ibac", G, basis[k], x).reshape(n, -1)
            direct_v = jnp.einsum("ia,b->iba", G, basis[k]).reshape(n, -1)
            sens_next = (F + G @ K[k]) @ sens + jnp.concatenate([direct_K, direct_v], axis=1)
            return (x_next, sens_next), (x_next, sens_next)

        size = basis.shape[1] * (m * n + m)
        init = (x0, jnp.zeros((n, size), x0.dtype))
        _, (xs, sens) = jax.lax.scan(body, init, jnp.arange(n_t - 1))
        states = jnp.concatenate([x0[None], xs])
        sens = jnp.concatenate([jnp.zeros((1, n, size), x0.dtype), sens])
        return states, sens

    return jax.vmap(one_particle)(x0s)


def residual_jacobian(
    static: dict, arrays: dict, K: jax.Array, v: jax.Array, x0s: jax.Array, basis: jax.Array | None = None
) -> tuple[jax.Array, jax.Array]:
    """Residuals r [R] of η and their exact Jacobian ∂r/∂z [R, Z] (z as in :func:`state_sensitivities`).

    J = ∂r/∂(K, v)|_states · ∂(K, v)/∂z + ∂r/∂states · ∂states/∂z, with the state sensitivities
    of :func:`state_sensitivities`; the residuals are cheap functions of (K, v, states), so their
    Z directional derivatives are too. Equals ``jax.jacfwd`` of :func:`evaluate_residuals`
    (tested) at a fraction of its cost.
    """
    n_t, m, n = K.shape
    basis = jnp.eye(n_t, dtype=K.dtype) if basis is None else basis
    nb = basis.shape[1]
    states, sens = state_sensitivities(static["system"], arrays["ts"], K, v, x0s, static["substeps"], basis)

    def r_of(K_, v_, states_):
        return jnp.concatenate(residual_blocks(static, arrays, K_, v_, states_))

    r = r_of(K, v, states)
    size_K, size_v = nb * m * n, nb * m
    eye_K = jnp.eye(size_K, dtype=K.dtype).reshape(size_K, nb, m, n)
    eye_v = jnp.eye(size_v, dtype=K.dtype).reshape(size_v, nb, m)
    tangents_K = jnp.concatenate(
        [jnp.einsum("kb,zbmn->zkmn", basis, eye_K), jnp.zeros((size_v, n_t, m, n), K.dtype)]
    )
    tangents_v = jnp.concatenate([jnp.zeros((size_K, n_t, m), K.dtype), jnp.einsum("kb,zbm->zkm", basis, eye_v)])
    tangents_states = jnp.moveaxis(sens, -1, 0)  # [Z, N, T+1, n]

    def column(dK, dv, dstates):
        return jax.jvp(r_of, (K, v, states), (dK, dv, dstates))[1]

    # One column at a time: measured faster than vmap or batches of 64 here (195 vs 220–330 ms
    # at N = 256, Z = 160), and it keeps only one column's intermediates alive.
    J = jax.lax.map(lambda args: column(*args), (tangents_K, tangents_v, tangents_states))
    return r, J.T


def _fused_applies(static: dict) -> bool:
    """The fused normal equations cover the default η (density domain, total derivative,
    difference stencil); the other variants take the generic Jacobian path."""
    return (
        static["attention_domain"] == "density"
        and static["time_derivative"] == "total"
        and static["time_stencil"] == "difference"
    )


def causal_segments(basis: Any, pieces: int = 4) -> tuple[tuple[int, int, int], ...]:
    """Static time segments for :func:`_fused_normal_equations`: ``(k_start, k_end, b)`` with the
    steps k_start ≤ k < k_end touching only the first b basis columns.

    A column of the time basis Φ [T+1, b] whose first non-zero row is after t_{k+1} cannot have
    moved the state or the control yet (causality), so its sensitivities are exactly zero up to
    step k; the fused scan skips those columns (for the 16 cubic B-splines on 41 points ~40 % of
    the columns, ~60 % of the JᵀJ work are zero). ``basis`` must be concrete (NumPy).
    """
    basis = np.asarray(basis)
    n_t, nb = basis.shape
    nonzero = np.abs(basis) > 0
    first_row = np.where(nonzero.any(axis=0), nonzero.argmax(axis=0), n_t)

    def active(k):  # columns needed at step k (rows ≤ k + 1): a prefix up to the last active one
        idx = np.nonzero(first_row <= k + 1)[0]
        return int(idx.max()) + 1 if idx.size else 1

    steps = n_t - 1
    bounds = np.unique(np.linspace(0, steps, max(1, min(pieces, steps)) + 1).round().astype(int))
    return tuple((int(a), int(b), active(int(b) - 1)) for a, b in zip(bounds[:-1], bounds[1:]))


def _fused_normal_equations(static: dict, arrays: dict, K, v, x0s, basis, segments=None):
    """(η, Jᵀr, JᵀJ) for the default η without forming J: a time-major scan carries the state
    sensitivities S_k = ∂x_k/∂z [n, N, Z] and adds each interval's time-attention rows
    D_k = (∂u_{k+1}/∂z − ∂u_k/∂z)·w_k [m·N, Z] into JᵀJ and Jᵀr as it goes; the terminal and
    state-attention blocks are added at the end. ``segments`` (:func:`causal_segments`, static)
    splits the scan so that each piece works only on the basis columns already active.

    In a segment of width b the sensitivities hold the columns of the first b basis functions:
    their gain coefficients [b, m, n], then their feedforward ones [b, m] (the solver's order,
    restricted); the segment's JᵀJ and Jᵀr are added at those columns.

    Why: the generic path stores S for every step ([N, T+1, n, Z], 52 MB at N = 256) and pushes
    Z tangents through the residuals one column at a time; here every operation is an
    element-wise multiply-add over [N, Z] arrays (vectorised) or one [m·N, Z]ᵀ[m·N, Z] product
    per step. The terminal and state-attention residuals are those of :func:`residual_blocks`
    (the same functions); the time-attention rows restate its difference stencil step by step.
    Equal to the generic path and to ``jax.jacfwd`` to rounding (tested).
    """
    system, ts = static["system"], arrays["ts"]
    substeps = static["substeps"]
    n_t, m, n = K.shape
    nb, num = basis.shape[1], x0s.shape[0]
    per_basis = m * n + m
    size = nb * per_basis
    segments = ((0, n_t - 1, nb),) if segments is None else segments
    dts = jnp.diff(ts)
    weight_time = jnp.sqrt(arrays["a_t"]) / jnp.sqrt(num * dts)  # [T]
    eye_m = jnp.eye(m, dtype=K.dtype)

    def held(x, u, t, dt):
        return held_step(system, x, u, t, dt, substeps)

    step_all = jax.vmap(held, in_axes=(0, 0, None, None))
    step_jacobians = jax.vmap(jax.jacfwd(held, argnums=(0, 1)), in_axes=(0, 0, None, None))

    def columns(gain_part, feedforward_part, width):
        """[..., b, m, n] and [..., b, m] -> [..., b·m·n + b·m] (gain columns, then feedforward)."""
        lead = gain_part.shape[:-3]
        return jnp.concatenate([gain_part.reshape(*lead, width * m * n), feedforward_part.reshape(*lead, width * m)], axis=-1)

    def widen(a, old, new):
        """Insert zero columns for the basis functions old..new−1 (gain part and feedforward part)."""
        gain, ff = a[..., : old * m * n], a[..., old * m * n :]
        pad = [(0, 0)] * (a.ndim - 1)
        return jnp.concatenate(
            [jnp.pad(gain, pad + [(0, (new - old) * m * n)]), jnp.pad(ff, pad + [(0, (new - old) * m)])], axis=-1
        )

    def column_index(width):
        return np.concatenate([np.arange(width * m * n), nb * m * n + np.arange(width * m)])

    def control_sensitivity(k, x, S, width):
        """u_k [N, m] and ∂u_k/∂z [m, N, Z'] = K_k S_k + ∂u_k/∂z|_x (basis Φ[k] times x or 1)."""
        phi = basis[k, :width]
        rows = []
        for a in range(m):
            through_state = sum(K[k, a, j] * S[j] for j in range(n))
            direct_K = phi[None, :, None, None] * eye_m[a][None, None, :, None] * x[:, None, None, :]
            direct_v = jnp.broadcast_to(phi[:, None] * eye_m[a][None, :], (num, width, m))
            rows.append(through_state + columns(direct_K, direct_v, width))
        return x @ K[k].T + v[k], jnp.stack(rows)

    def segment(carry, k_start, k_end, width):
        zw = width * per_basis

        def body(inner, k):
            x, S, u, du, jtj, jtr = inner
            x_next = step_all(x, u, ts[k], dts[k])
            F, G = step_jacobians(x, u, ts[k], dts[k])  # [N, n, n], [N, n, m]
            closed_loop = F + jnp.einsum("Nia,aj->Nij", G, K[k])
            phi = basis[k, :width]
            direct_K = phi[None, None, :, None, None] * G[:, :, None, :, None] * x[:, None, None, None, :]
            direct_v = phi[None, None, :, None] * G[:, :, None, :]
            direct = jnp.moveaxis(columns(direct_K, direct_v, width), 1, 0)  # [n, N, Z']
            S_next = jnp.stack([sum(closed_loop[:, i, j, None] * S[j] for j in range(n)) for i in range(n)]) + direct
            u_next, du_next = control_sensitivity(k + 1, x_next, S_next, width)
            rows = ((du_next - du) * weight_time[k]).reshape(m * num, zw)
            r = (jnp.moveaxis(u_next - u, 1, 0) * weight_time[k]).reshape(m * num)
            return (x_next, S_next, u_next, du_next, jtj + rows.T @ rows, jtr + rows.T @ r), jnp.sum(r**2)

        x, S, u, du, old = carry
        if width != old:  # newly active columns: zero sensitivity so far
            S, du = widen(S, old, width), widen(du, old, width)
        inner = (x, S, u, du, jnp.zeros((zw, zw), x0s.dtype), jnp.zeros(zw, x0s.dtype))
        (x, S, u, du, jtj, jtr), squares = jax.lax.scan(body, inner, jnp.arange(k_start, k_end))
        return (x, S, u, du, width), jtj, jtr, jnp.sum(squares)

    first = segments[0][2]
    S0 = jnp.zeros((n, num, first * per_basis), x0s.dtype)
    u0, du0 = control_sensitivity(0, x0s, S0, first)
    carry = (x0s, S0, u0, du0, first)
    jtj = jnp.zeros((size, size), x0s.dtype)
    jtr = jnp.zeros(size, x0s.dtype)
    eta_time = jnp.zeros((), x0s.dtype)
    for k_start, k_end, width in segments:
        carry, jtj_seg, jtr_seg, squares = segment(carry, k_start, k_end, width)
        idx = column_index(width)
        jtj = jtj.at[np.ix_(idx, idx)].add(jtj_seg)
        jtr = jtr.at[idx].add(jtr_seg)
        eta_time = eta_time + squares
    x_T, S_T = carry[0], widen(carry[1], carry[4], nb)

    # terminal and state-attention blocks, from their definitions (J by forward mode: per particle
    # through x_T, then the sensitivities; the state block is linear in the gain coefficients)
    r_terminal = _terminal_residuals(static, arrays, x_T, num).ravel()
    terminal_jac = jax.vmap(jax.jacfwd(lambda x: _terminal_residuals(static, arrays, x[None], num)[0]))(x_T)  # [N, p, n]
    J_terminal = jnp.einsum("ipn,niz->ipz", terminal_jac, S_T).reshape(-1, size)
    r_state = _state_residuals(static, arrays, K).ravel()
    state_of_coefficients = lambda C: _state_residuals(static, arrays, jnp.einsum("kb,bmn->kmn", basis, C))
    gain_columns = jax.jacfwd(state_of_coefficients)(jnp.zeros((nb, m, n), K.dtype))  # [T+1, m, n, b, m, n]
    J_state = columns(gain_columns.reshape(n_t * m * n, nb, m, n), jnp.zeros((n_t * m * n, nb, m), K.dtype), nb)
    jtj = jtj + J_terminal.T @ J_terminal + J_state.T @ J_state
    jtr = jtr + J_terminal.T @ r_terminal + J_state.T @ r_state
    eta = jnp.sum(r_terminal**2) + jnp.sum(r_state**2) + eta_time
    return eta, jtr, jtj


def normal_equations(
    static: dict, arrays: dict, K: jax.Array, v: jax.Array, x0s: jax.Array, basis: jax.Array | None = None,
    segments: tuple[tuple[int, int, int], ...] | None = None,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(η = ‖r‖², Jᵀr [Z], JᵀJ [Z, Z]) of the residuals of η with respect to z (as in
    :func:`state_sensitivities`). The default η takes a fused scan that never forms J
    (:func:`_fused_normal_equations`, split by ``segments`` from :func:`causal_segments` of the
    concrete basis, static); other variants form J by :func:`residual_jacobian`."""
    basis = jnp.eye(K.shape[0], dtype=K.dtype) if basis is None else basis
    if _fused_applies(static):
        return _fused_normal_equations(static, arrays, K, v, x0s, basis, segments)
    r, J = residual_jacobian(static, arrays, K, v, x0s, basis)
    return jnp.sum(r**2), J.T @ r, J.T @ J
