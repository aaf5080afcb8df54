"""Attention and terminal costs of an affine law (the discretised η of the paper).

Shapes: N particles, T intervals (T+1 grid points), n states, m controls, p outputs.

Given particle trajectories ``x_i(t_k)`` [N, T+1, n] of the sampled-data law and the held
controls extended to the last grid point, ``u_{i,k} = K_k x_{i,k} + v_k`` [N, T+1, m]:

* **terminal** ``γ · mean_i ‖W^{1/2}(φ(x_{i,T}) − φ_f)‖²`` — the particle estimate of
  ``γ ∫ ‖φ(x) − φ_f‖² ρ(x, T) dx`` (Section IV); or, for a problem with a density target ψ,
  the density matching ``γ ∫ (ρ(x, T) − ψ(x))² dx`` estimated from the particles' exact
  characteristic densities (:func:`~minattention.terminal_cost.density_matching_terminal`; the
  rollout then carries the log density). That term is not a sum of squares:
  :func:`residual_blocks` refuses it and only η and its gradient exist (L-BFGS, descent).
* **state attention** ``∫ ‖∂u/∂x‖² = Σ_k ω_k ‖K_k‖_F²`` (trapezoid weights ω_k over time). With
  ``attention_domain="density"`` the integrand is weighted by ρ(x, t), whose mass is one, so the
  term is independent of x; with ``"box"`` it is multiplied by the box volume |X|.
* **time attention** ``∫∫ w ‖∂u/∂t‖²``:

  - ``time_derivative="total"``: du/dt = K̇x + K f + v̇ along each trajectory. With
    ``time_stencil="difference"`` (default) it is integrated exactly for a control that is
    linear between grid points, ``Σ_k ‖u_{k+1} − u_k‖² / Δt_k``, averaged over particles.
    The centred stencil of the paper cannot see grid-to-grid zig-zag (docs/paper-errata-and-choices.md#centred-stencil); it is
    available as ``time_stencil="centred"`` (trapezoid of the squared centred derivative).
  - ``time_derivative="partial"``: ∂u/∂t = K̇x + v̇ at fixed x, ``Σ_k ½(‖ΔK_k x_k + Δv_k‖² +
    ‖ΔK_k x_{k+1} + Δv_k‖²)/Δt_k`` over particles (difference stencil), or the centred variant.
  - ``attention_domain="box"`` (as printed): ∫_X ‖K̇x + v̇‖² dx in closed form from the box's
    moments, ``|X| (tr(K̇ S K̇ᵀ) + 2 v̇ᵀ K̇ μ + ‖v̇‖²)`` with μ, S the mean and second moment of
    the uniform distribution on X (only the partial derivative is defined there).
* **effort** (optional, not in the paper; ``control_weight`` R, default 0): ``Σ_k Δt_k mean_i
  u_{i,k}ᵀ R u_{i,k}`` over the applied samples k = 0..T−1, the particle estimate of
  ∫∫ ρ uᵀRu dx dt (units of R·u²·s: N²·m²·s times R for the arm's torques). The control is the
  one applied: with ``control_bound_method="saturation"`` the saturated sat(K_k x + v_k). A
  problem with R = 0 has no effort residuals at all (:func:`effort_residuals`).

Everything here is a pure JAX function, differentiable with respect to K and v.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxtyping import Array, Float

from .density import GaussianDensity
from .law import AffineLaw, time_derivative
from .problem import AttentionProblem
from ._program_store import stored_jit
from .simulate import _rollout, saturate
from .systems import LinearSystem
from .errors import InputValueError
from .terminal_cost import density_matching_terminal, terminal_residuals

__all__ = [
    "AttentionTerms",
    "attention_terms",
    "evaluate",
    "evaluate_residuals",
    "residual_blocks",
    "bound_residuals",
    "effort_residuals",
    "bound_violations",
    "density_target_estimate",
    "gaussian_closed_form",
    "violation_report",
    "rollout_problem",
    "violation",
    "trapezoid_weights",
    "box_moments",
    "grid_oscillation",
]


class AttentionTerms(NamedTuple):
    """The terms of η (each a scalar). ``total = terminal + state_attention + time_attention +
    bounds + effort``; ``terminal`` is the goal term γ E‖φ(x_T) − φ_f‖²_W, or with a density target the
    density matching term γ ∫(ρ_T − ψ)² dx; ``bounds`` (the penalty on control and state bounds)
    is 0 for an unbounded problem; ``effort`` (Σ_k Δt_k mean_i uᵀRu, see the module docstring)
    is 0 without a ``control_weight``."""

    total: jax.Array
    terminal: jax.Array
    state_attention: jax.Array
    time_attention: jax.Array
    bounds: jax.Array = 0.0
    effort: jax.Array = 0.0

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


def _time_residuals(problem: AttentionProblem, K, v, states) -> jax.Array:
    """Residuals r (flat) with ‖r‖² = the time-attention term (before the weight a_t)."""
    domain = problem.attention_domain
    deriv = problem.time_derivative
    stencil = problem.time_stencil
    ts = problem.ts
    dts = jnp.diff(ts)
    if domain == "box":
        # |X| Σ_k w_k E_uniform‖K̇x + v̇‖² = |X| Σ_k w_k ‖[K̇ v̇] L‖², L Lᵀ = E[(x, 1)(x, 1)ᵀ].
        volume, mean, second = box_moments(problem.state_lower, problem.state_upper)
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


def residual_blocks(problem: AttentionProblem, K, v, states) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array, jax.Array]:
    """η as a sum of squares: flat residuals (terminal, state attention, time attention, bounds,
    effort).

    ``‖r_terminal‖² + ‖r_state‖² + ‖r_time‖² + ‖r_bounds‖² + ‖r_effort‖² = η``; the Gauss–Newton
    solver uses the Jacobian of their concatenation. Every term of η is defined here, once (the
    density-matching terminal term in :func:`_density_terminal`). ``r_bounds`` is empty for a
    problem without bounds, ``r_effort`` for one without a ``control_weight``.

    Raises:
        InputValueError: for a problem with a density target (not a sum of squares).
    """
    if problem.has_target_density:
        raise InputValueError(
            "eta with a density target (target_density) is not a sum of squares: there are no "
            "residuals or Gauss-Newton model; solve it with LBFGS() or Descent()"
        )
    r_terminal = _terminal_residuals(problem, states[:, -1], states.shape[0]).ravel()
    r_state = _state_residuals(problem, K).ravel()
    r_time = jnp.sqrt(problem.time_attention_scale) * _time_residuals(problem, K, v, states)
    return r_terminal, r_state, r_time, bound_residuals(problem, K, v, states), effort_residuals(problem, K, v, states)


def violation(values, lower, upper):
    """How far ``values [..., d]`` lie outside [lower, upper] [d] per component (0 inside)."""
    return jnp.maximum(values - upper, 0.0) + jnp.maximum(lower - values, 0.0)


def bound_residuals(problem: AttentionProblem, K, v, states) -> jax.Array:
    """Flat residuals of the bound penalty: ``sqrt(w Δt_k / N) · violation(u_{i,k})`` of the applied
    controls (k < T) and ``sqrt(w Δt_{k-1} / N) · violation(x_{i,k})`` of the limited states
    (k >= 1), so that their squares sum to ``w Σ_k Δt_k mean_i ‖violation‖²`` (units of η).
    Smooth where no particle sits exactly on a bound (a squared hinge: C¹, exact gradient)."""
    blocks = []
    num, dts = states.shape[0], jnp.diff(problem.ts)
    if problem.has_control_penalty:  # a saturated plant applies controls inside the box
        u = _closed_loop_controls(K[:-1], v[:-1], states[:, :-1])  # [N, T, m]: the applied samples
        scale = jnp.sqrt(problem.bound_weight * dts / num)[None, :, None]
        blocks.append((scale * violation(u, problem.control_lower, problem.control_upper)).ravel())
    if problem.has_state_bounds:
        scale = jnp.sqrt(problem.bound_weight * dts / num)[None, :, None]
        blocks.append((scale * violation(states[:, 1:], problem.state_limit_lower, problem.state_limit_upper)).ravel())
    return jnp.concatenate(blocks) if blocks else jnp.zeros((0,), states.dtype)


def effort_residuals(problem: AttentionProblem, K, v, states) -> jax.Array:
    """Flat residuals of the effort term: ``sqrt(Δt_k / N) · R^{1/2} u_{i,k}`` of the applied
    controls (k < T; saturated when the plant saturates), so that their squares sum to
    ``Σ_k Δt_k mean_i u_{i,k}ᵀ R u_{i,k}``. Empty when ``control_weight`` is 0 (static)."""
    if not problem.has_effort:
        return jnp.zeros((0,), states.dtype)
    num, dts = states.shape[0], jnp.diff(problem.ts)
    u = saturate(_closed_loop_controls(K[:-1], v[:-1], states[:, :-1]), problem.control_limits)  # [N, T, m]
    scale = jnp.sqrt(dts / num)[None, :, None]
    return (scale * jnp.einsum("ab,ikb->ika", problem.control_weight_sqrt, u)).ravel()


def _terminal_residuals(problem: AttentionProblem, final_states, num: int) -> jax.Array:
    """[N', p] residuals sqrt(γ/N) W^{1/2}(φ(x_T) − φ_f) of final states [N', n], N particles in all."""
    return terminal_residuals(final_states, problem.output, problem.goal, problem.terminal_weight,
                              problem.terminal_matrix_sqrt, num)


def _state_residuals(problem: AttentionProblem, K) -> jax.Array:
    """[T+1, m, n] residuals sqrt(ω_k a_x (|X|)) K_k of the state-attention term."""
    state_scale = trapezoid_weights(problem.ts) * problem.state_attention_scale
    if problem.attention_domain == "box":
        state_scale = state_scale * box_moments(problem.state_lower, problem.state_upper)[0]
    return K * jnp.sqrt(state_scale)[:, None, None]


def _density_terminal(problem: AttentionProblem, final_states, final_log_density_change) -> jax.Array:
    """γ ∫(ρ_T − ψ)² from the final states [N, n] and their log-density change [N]."""
    log_rho = problem.initial_log_density + final_log_density_change
    return density_matching_terminal(final_states, log_rho, problem.target_density,
                                     problem.target_sq_integral, problem.terminal_weight)


def _terms_from_states(problem: AttentionProblem, K, v, states, log_density_change=None) -> AttentionTerms:
    if problem.has_target_density:
        terminal = _density_terminal(problem, states[:, -1], log_density_change[:, -1])
        r_state = _state_residuals(problem, K)
        r_time = jnp.sqrt(problem.time_attention_scale) * _time_residuals(problem, K, v, states)
        r_bounds = bound_residuals(problem, K, v, states)
        r_effort = effort_residuals(problem, K, v, states)
    else:
        r_terminal, r_state, r_time, r_bounds, r_effort = residual_blocks(problem, K, v, states)
        terminal = jnp.sum(r_terminal**2)
    state_att, time_att, bounds = jnp.sum(r_state**2), jnp.sum(r_time**2), jnp.sum(r_bounds**2)
    effort = jnp.sum(r_effort**2)  # exactly 0 (no residuals) without a control_weight
    return AttentionTerms(terminal + state_att + time_att + bounds + effort, terminal, state_att, time_att, bounds, effort)


def rollout_problem(problem: AttentionProblem, law: AffineLaw, with_log_density: bool = False):
    """The rollout (no input checks) of the problem's particles under ``law`` with the problem's
    substeps and plant (saturated when ``control_bound_method="saturation"``): the one rollout
    that η, its derivatives' checks, the solvers and the reports share."""
    return _rollout(problem.system, law, problem.particles, problem.substeps, with_log_density,
                    control_limits=problem.control_limits)


def evaluate_residuals(problem: AttentionProblem, K: Float[Array, "T+1 m n"], v: Float[Array, "T+1 m"]) -> Float[Array, "R"]:
    """All residuals of η at the problem's particles, concatenated (‖r‖² = η). Pure; jit or
    differentiate it. A density-target problem has none (:func:`residual_blocks` raises)."""
    if problem.has_target_density:
        residual_blocks(problem, K, v, None)  # raises the one clear error
    law = AffineLaw.tree_unflatten(None, (problem.ts, K, v))
    states = rollout_problem(problem, law).states
    return jnp.concatenate(residual_blocks(problem, K, v, states))


def evaluate(problem: AttentionProblem, K: Float[Array, "T+1 m n"], v: Float[Array, "T+1 m"]) -> tuple[AttentionTerms, Float[Array, "N T+1 n"]]:
    """Roll out the problem's particles under (K, v); return (terms of η, states [N, T+1, n]).
    Pure; jit it."""
    law = AffineLaw.tree_unflatten(None, (problem.ts, K, v))
    density = problem.has_target_density  # the density term needs log ρ along the particles
    result = rollout_problem(problem, law, density)
    return _terms_from_states(problem, K, v, result.states, result.log_density_change), result.states


# Compiled once per static configuration of the problem (its treedef): a new goal, γ, weight or
# particle set reuses the program; traced once per configuration on a machine (_program_store).
@stored_jit
def _terms_jit(problem: AttentionProblem, K, v) -> AttentionTerms:
    return evaluate(problem, K, v)[0]


def attention_terms(problem: AttentionProblem, law: AffineLaw, x0s: Any | None = None) -> AttentionTerms:
    """The terms of η for ``law`` on ``problem`` (particles: ``problem.particles``, or the
    initial states ``x0s`` [N', n] to judge the law on other particles)."""
    if x0s is not None:
        problem = problem.with_particles(x0s)
    return _terms_jit(problem, law.K, law.v)


def density_target_estimate(problem: AttentionProblem, law: AffineLaw, x0s: Any | None = None) -> dict[str, float]:
    """∫(ρ_T − ψ)² dx of a density-target problem under ``law`` (γ left out), estimated from a
    cloud (default the problem's particles; fresh ``x0s`` [N', n] judge the law out of sample),
    with its Monte Carlo standard error.

    The estimator is η's (:func:`~minattention.terminal_cost.density_matching_terminal`):
    ``∫ψ² + mean_i a_i`` with ``a_i = ρ_T(x_i) − 2 ψ(x_i)`` at the particles' final states; its
    standard error is ``std(a) / sqrt(N)``. On the problem's own particles a solved law is fitted
    to them (its value can be below the truth, even below 0); on fresh particles it is unbiased.

    Returns: ``{"value", "standard_error", "particles", "overlap"}`` (floats; particles: N;
    overlap: ∫ρ_T ψ / ∫ψ², estimated as ``mean_i ψ(x_i) / ∫ψ²``: 1 when ρ_T = ψ, near 0 when
    the cloud misses ψ).
    """
    if not problem.has_target_density:
        raise InputValueError("density_target_estimate needs a density-target problem (target_density=psi)")
    if x0s is not None:
        problem = problem.with_particles(x0s)
    result = rollout_problem(problem, law, True)
    final = np.asarray(result.states)[:, -1]
    log_rho = np.asarray(problem.initial_log_density) + np.asarray(result.log_density_change)[:, -1]
    psi = np.exp(np.asarray(problem.target_density.log_pdf(jnp.asarray(final))))
    a = np.exp(log_rho) - 2.0 * psi
    num = int(a.shape[0])
    se = float(np.std(a, ddof=1) / np.sqrt(num)) if num > 1 else float("inf")
    sq = float(problem.target_sq_integral)
    return {"value": sq + float(np.mean(a)), "standard_error": se, "particles": num, "overlap": float(np.mean(psi)) / sq}


def gaussian_closed_form(problem: AttentionProblem, law: AffineLaw) -> float | None:
    """The exact ∫(ρ_T − ψ)² dx where it has a closed form, else None: a
    :class:`~minattention.LinearSystem` on an unsaturated plant with Gaussian ρ0 and ψ. The
    sampled-data RK4 flow under u = K x + v is then affine, x_T = M x_0 + c (M and c from the
    rollout itself: x_T of μ0 and of μ0 + e_j), so ρ_T = N(M μ0 + c, M Σ0 Mᵀ) and
    ∫(ρ_T − ψ)² = ∫ρ_T² + ∫ψ² − 2 N(μ_T; μ_ψ, Σ_T + Σ_ψ), with ∫N(μ, Σ)² = det(4πΣ)^(−1/2)."""
    rho0, psi = problem.initial_density, problem.target_density
    if not (isinstance(problem.system, LinearSystem) and isinstance(rho0, GaussianDensity)
            and isinstance(psi, GaussianDensity) and problem.control_limits is None):
        return None
    mu0 = np.asarray(rho0.mean, float)
    n = mu0.shape[0]
    starts = np.concatenate([mu0[None], mu0[None] + np.eye(n)])
    ends = np.asarray(_rollout(problem.system, law, jnp.asarray(starts), problem.substeps, False).states)[:, -1]
    mu_T, M = ends[0], (ends[1:] - ends[0]).T
    S_T = M @ np.asarray(rho0.covariance, float) @ M.T
    S_psi, mu_psi = np.asarray(psi.covariance, float), np.asarray(psi.mean, float)
    sq = lambda S: 1.0 / np.sqrt(np.linalg.det(4.0 * np.pi * S))
    C = S_T + S_psi
    d = mu_T - mu_psi
    cross = np.exp(-0.5 * d @ np.linalg.solve(C, d)) / np.sqrt(np.linalg.det(2.0 * np.pi * C))
    return float(sq(S_T) + sq(S_psi) - 2.0 * cross)


def bound_violations(problem: AttentionProblem, law: AffineLaw, x0s: Any | None = None) -> dict[str, Any]:
    """How far ``law`` breaks the problem's bounds over a cloud (default the problem's particles;
    pass fresh ``x0s`` [N', n] to judge it out of sample).

    Returns a dict of NumPy values: ``control_max`` [m] and ``state_max`` [n], the largest
    violation per component (units of u and x; 0 where the component has no bound or is never
    violated), ``control_fraction`` and ``state_fraction``, the fraction of (particle, grid time)
    pairs where any component is violated (controls at the applied times k < T, states at k >= 1),
    and ``saturated_fraction``, the fraction of (particle, applied time) pairs where a saturated
    plant clipped a commanded component (0 for the penalty method). The controls judged are the
    applied ones: with ``control_bound_method="saturation"`` they lie in the box by
    construction, and ``saturated_fraction`` says how often the law leaned on the limit.
    """
    if x0s is not None:
        problem = problem.with_particles(x0s)
    return violation_report(problem, law, rollout_problem(problem, law).states)


def violation_report(problem: AttentionProblem, law: AffineLaw, states: Any) -> dict[str, Any]:
    """:func:`bound_violations` of a cloud already rolled out under ``law`` on the problem's
    plant: ``states`` [N, T+1, n]. The commanded controls K_k x_k + v_k are recomputed from the
    states and saturated as the plant does, so no rollout is repeated (``result.json`` reports
    the trajectories of :class:`~minattention.app.run.RunResult` this way)."""
    states = np.asarray(states)
    commanded = np.einsum("kmn,ikn->ikm", np.asarray(law.K)[:-1], states[:, :-1]) + np.asarray(law.v)[None, :-1]
    lower, upper = np.asarray(problem.control_lower), np.asarray(problem.control_upper)
    applied = np.clip(commanded, lower, upper) if problem.saturates else commanded
    cv = np.asarray(violation(applied, problem.control_lower, problem.control_upper))
    sv = np.asarray(violation(states[:, 1:], problem.state_limit_lower, problem.state_limit_upper))
    clipped = np.asarray(violation(commanded, problem.control_lower, problem.control_upper)) > 0 if problem.saturates else np.zeros_like(cv, bool)
    return {
        "control_max": cv.max(axis=(0, 1)), "state_max": sv.max(axis=(0, 1)),
        "control_fraction": float(np.mean(np.any(cv > 0, axis=2))),
        "state_fraction": float(np.mean(np.any(sv > 0, axis=2))),
        "saturated_fraction": float(np.mean(np.any(clipped, axis=2))),
        "particles": int(states.shape[0]),
    }


def grid_oscillation(values: jax.Array) -> jax.Array:
    """Grid-to-grid zig-zag of a sequence ``values`` [T+1, ...]: the ratio of the energy of the
    second difference to that of the first difference, ``Σ‖Δ²z‖² / (4 Σ‖Δz‖²)``.

    A smooth sequence gives ≈ 0; the alternating sequence (−1)^k gives 1 (its maximum).
    """
    d1 = jnp.diff(values, axis=0)
    d2 = jnp.diff(values, n=2, axis=0)
    return jnp.sum(d2**2) / (4 * jnp.sum(d1**2) + 1e-300)


