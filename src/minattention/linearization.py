"""The linearisation of η for the Gauss–Newton solver: state sensitivities, the residuals'
Jacobian, and the fused normal equations (JᵀJ, Jᵀr) that never form J.

Shapes: N particles, T intervals (T+1 grid points), n states, m controls, b time-basis functions
(Φ [T+1, b]: K = Φ C_K, v = Φ C_v), Z = b (m n + m) parameters z = (C_K.ravel(), C_v.ravel()),
R residuals. η = ‖r(z)‖² with r from :func:`minattention.cost.residual_blocks`; everything here is
a pure JAX function of an :class:`~minattention.AttentionProblem` and arrays, equal to
``jax.jacfwd`` of :func:`minattention.cost.evaluate_residuals` to rounding (tested).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .cost import _state_residuals, _terminal_residuals, residual_blocks, violation
from .problem import AttentionProblem
from .simulate import held_step, saturate

__all__ = ["state_sensitivities", "residual_jacobian", "causal_segments", "normal_equations"]


def _saturation_mask(u, control_limits):
    """(applied u, ∂applied/∂u as a 0/1 mask) of the plant (:func:`~minattention.simulate.saturate`):
    the mask is 1 where a component is inside its limits, 0 where it is clipped."""
    if control_limits is None:
        return u, None
    lower, upper = control_limits
    inside = (u > lower) & (u < upper)
    return saturate(u, control_limits), inside.astype(u.dtype)


def state_sensitivities(system, ts, K, v, x0s, substeps: int = 1, basis=None, control_limits=None) -> tuple[jax.Array, jax.Array]:
    """States [N, T+1, n] and their sensitivities ∂x_{i,k}/∂z [N, T+1, n, Z] to the law's
    parameters z = (C_K.ravel(), C_v.ravel()), where K = Φ C_K and v = Φ C_v for a time basis
    Φ = ``basis`` [T+1, b] (default identity: z are the grid values, Z = (T+1)(mn + m)), by the
    forward recursion

        S_{k+1} = (F_k + G_k K_k) S_k + G_k ∂u_k/∂z,   F_k = ∂x_{k+1}/∂x_k|_u,  G_k = ∂x_{k+1}/∂u_k,

    with ∂u_k/∂C_K[b, a, c] = Φ[k, b] δ_a x_k[c] and ∂u_k/∂C_v[b, a] = Φ[k, b] δ_a. A saturated
    plant (``control_limits``) applies sat(u_k): G_k is then taken at the applied control and
    multiplied by the saturation mask (a clipped component does not move the state). It needs the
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
            u, mask = _saturation_mask(K[k] @ x + v[k], control_limits)
            x_next = held(x, u, ts[k], dts[k])
            F, G = jax.jacfwd(held, argnums=(0, 1))(x, u, ts[k], dts[k])
            G = G if mask is None else G * mask[None, :]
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
    problem: AttentionProblem, K: Float[Array, "T+1 m n"], v: Float[Array, "T+1 m"], basis: Float[Array, "T+1 b"] | None = None
) -> tuple[Float[Array, "R"], Float[Array, "R Z"]]:
    """Residuals r [R] of η and their exact Jacobian ∂r/∂z [R, Z] (z as in :func:`state_sensitivities`).

    J = ∂r/∂(K, v)|_states · ∂(K, v)/∂z + ∂r/∂states · ∂states/∂z, with the state sensitivities
    of :func:`state_sensitivities`; the residuals are cheap functions of (K, v, states), so their
    Z directional derivatives are too. Equals ``jax.jacfwd`` of :func:`evaluate_residuals`
    (tested) at a fraction of its cost.
    """
    n_t, m, n = K.shape
    basis = jnp.eye(n_t, dtype=K.dtype) if basis is None else basis
    nb = basis.shape[1]
    states, sens = state_sensitivities(problem.system, problem.ts, K, v, problem.particles, problem.substeps, basis,
                                       problem.control_limits)

    def r_of(K_, v_, states_):
        return jnp.concatenate(residual_blocks(problem, K_, v_, states_))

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


def _hinge(value, lower, upper):
    """(violation, d violation / d value) of ``cost.violation``: +1 above, −1 below, 0 inside."""
    above, below = value > upper, value < lower
    return violation(value, lower, upper), above.astype(value.dtype) - below.astype(value.dtype)


def _fused_applies(problem: AttentionProblem) -> bool:
    """The fused normal equations cover the default η (goal terminal term, density domain, total
    derivative, difference stencil); the other variants take the generic Jacobian path (which
    refuses a density target: it has no residuals)."""
    return (
        not problem.has_target_density
        and problem.attention_domain == "density"
        and problem.time_derivative == "total"
        and problem.time_stencil == "difference"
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


def _fused_normal_equations(problem: AttentionProblem, K, v, basis, segments=None):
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
    (the same functions); the time-attention rows restate its difference stencil step by step,
    and the bound and effort rows (:func:`~minattention.cost.bound_residuals`,
    :func:`~minattention.cost.effort_residuals`, when the problem has them: static) those of
    each applied u_k.
    Equal to the generic path and to ``jax.jacfwd`` to rounding (tested).
    """
    system, ts, x0s = problem.system, problem.ts, problem.particles
    substeps = problem.substeps
    n_t, m, n = K.shape
    nb, num = basis.shape[1], x0s.shape[0]
    per_basis = m * n + m
    size = nb * per_basis
    segments = ((0, n_t - 1, nb),) if segments is None else segments
    dts = jnp.diff(ts)
    weight_time = jnp.sqrt(problem.time_attention_scale) / jnp.sqrt(num * dts)  # [T]
    weight_bound = jnp.sqrt(problem.bound_weight * dts / num)  # [T]
    weight_effort = jnp.sqrt(dts / num)  # [T]
    eye_m = jnp.eye(m, dtype=K.dtype)

    def held(x, u, t, dt):
        return held_step(system, x, u, t, dt, substeps)

    step_all = jax.vmap(held, in_axes=(0, 0, None, None))
    step_jacobians = jax.vmap(jax.jacfwd(held, argnums=(0, 1)), in_axes=(0, 0, None, None))
    # One jitted callee for the width-independent part (the step and its Jacobians): traced and
    # lowered once and called by every segment, instead of traced again in each (the trace of
    # the whole program is paid by every fresh process, even with the compilation cache).
    step_and_jacobians = jax.jit(lambda x, u, t, dt: (step_all(x, u, t, dt), step_jacobians(x, u, t, dt)))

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
            applied, mask = _saturation_mask(u, problem.control_limits)  # u: the commanded control
            x_next, (F, G) = step_and_jacobians(x, applied, ts[k], dts[k])  # F [N, n, n], G [N, n, m]
            if mask is not None:  # a saturated plant: clipped components do not act
                G = G * mask[:, None, :]
            closed_loop = F + jnp.einsum("Nia,aj->Nij", G, K[k])
            phi = basis[k, :width]
            direct_K = phi[None, None, :, None, None] * G[:, :, None, :, None] * x[:, None, None, None, :]
            direct_v = phi[None, None, :, None] * G[:, :, None, :]
            direct = jnp.moveaxis(columns(direct_K, direct_v, width), 1, 0)  # [n, N, Z']
            S_next = jnp.stack([sum(closed_loop[:, i, j, None] * S[j] for j in range(n)) for i in range(n)]) + direct
            u_next, du_next = control_sensitivity(k + 1, x_next, S_next, width)
            rows = ((du_next - du) * weight_time[k]).reshape(m * num, zw)
            r = (jnp.moveaxis(u_next - u, 1, 0) * weight_time[k]).reshape(m * num)
            jtj, jtr, squares = jtj + rows.T @ rows, jtr + rows.T @ r, jnp.sum(r**2)
            # the bound penalty's rows (cost.bound_residuals): the applied u_k, the state x_{k+1}
            for on, value, sens, lower, upper in (
                (problem.has_control_penalty, u.T, du, problem.control_lower, problem.control_upper),
                (problem.has_state_bounds, x_next.T, S_next, problem.state_limit_lower, problem.state_limit_upper),
            ):
                if on:  # static
                    rb, slope = _hinge(value, lower[:, None], upper[:, None])  # [d, N] each
                    rows_b = (weight_bound[k] * slope[..., None] * sens).reshape(-1, zw)
                    rb = (weight_bound[k] * rb).reshape(-1)
                    jtj, jtr, squares = jtj + rows_b.T @ rows_b, jtr + rows_b.T @ rb, squares + jnp.sum(rb**2)
            if problem.has_effort:  # static: rows sqrt(Δt_k / N) R^{1/2} applied u_k (cost.effort_residuals)
                root = problem.control_weight_sqrt
                d_applied = du if mask is None else du * mask.T[:, :, None]  # [m, N, Z']
                rows_e = (weight_effort[k] * jnp.einsum("ab,bNz->aNz", root, d_applied)).reshape(m * num, zw)
                re = (weight_effort[k] * (applied @ root.T).T).reshape(m * num)
                jtj, jtr, squares = jtj + rows_e.T @ rows_e, jtr + rows_e.T @ re, squares + jnp.sum(re**2)
            return (x_next, S_next, u_next, du_next, jtj, jtr), squares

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
    r_terminal = _terminal_residuals(problem, x_T, num).ravel()
    terminal_jac = jax.vmap(jax.jacfwd(lambda x: _terminal_residuals(problem, x[None], num)[0]))(x_T)  # [N, p, n]
    J_terminal = jnp.einsum("ipn,niz->ipz", terminal_jac, S_T).reshape(-1, size)
    r_state = _state_residuals(problem, K).ravel()
    state_of_coefficients = lambda C: _state_residuals(problem, jnp.einsum("kb,bmn->kmn", basis, C))
    gain_columns = jax.jacfwd(state_of_coefficients)(jnp.zeros((nb, m, n), K.dtype))  # [T+1, m, n, b, m, n]
    J_state = columns(gain_columns.reshape(n_t * m * n, nb, m, n), jnp.zeros((n_t * m * n, nb, m), K.dtype), nb)
    jtj = jtj + J_terminal.T @ J_terminal + J_state.T @ J_state
    jtr = jtr + J_terminal.T @ r_terminal + J_state.T @ r_state
    eta = jnp.sum(r_terminal**2) + jnp.sum(r_state**2) + eta_time
    return eta, jtr, jtj


def normal_equations(
    problem: AttentionProblem, K: Float[Array, "T+1 m n"], v: Float[Array, "T+1 m"], basis: Float[Array, "T+1 b"] | None = None,
    segments: tuple[tuple[int, int, int], ...] | None = None,
) -> tuple[Float[Array, ""], Float[Array, "Z"], Float[Array, "Z Z"]]:
    """(η = ‖r‖², Jᵀr [Z], JᵀJ [Z, Z]) of the residuals of η with respect to z (as in
    :func:`state_sensitivities`). The default η takes a fused scan that never forms J
    (:func:`_fused_normal_equations`, split by ``segments`` from :func:`causal_segments` of the
    concrete basis, static); other variants form J by :func:`residual_jacobian`."""
    basis = jnp.eye(K.shape[0], dtype=K.dtype) if basis is None else basis
    if _fused_applies(problem):
        return _fused_normal_equations(problem, K, v, basis, segments)
    r, J = residual_jacobian(problem, K, v, basis)
    return jnp.sum(r**2), J.T @ r, J.T @ J
