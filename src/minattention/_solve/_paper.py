"""Algorithm 1 of the paper: its update direction and its line search.

Along the nominal trajectory x(t) from the centre of ρ0: λ(x(t), t) = γ‖φ(x(T)) − φ_f‖²_W
carried along the flow, ∂λ/∂x from the flow's sensitivity (the product of the closed-loop step
Jacobians ∂x_{k+1}/∂x_k), ρ(x(t), t) from the density package (the characteristic density, or
Algorithm 2's particle counts on the problem's grid), and

    Δv = −ρ Bᵀ ∂λ/∂x + v̈ + 2K̇f + K(Af + BKf + Bv̇),     ΔK = K̈ + K B K̇,

with K̇, K̈, v̇, v̈ from the paper's stencils and A, B, f at (x(t), u(t)).

``update="printed"``: v ← v − εΔv, K ← K − εΔK. ``"corrected"``: v ← v + εΔv, K ← K + εΔK.
Derivation: for the along-trajectory rate w = du/dt = K̇x + Kf + v̇, the first variation of
½∫‖w‖² dt with respect to v at fixed trajectory is −ẇ + BᵀKᵀw, and
ẇ = (K̈ + KBK̇)x + v̈ + 2K̇f + K(Af + BKf + Bv̇); the terminal term contributes +ρBᵀ∂λ/∂x. Hence
−(δη/δv) ≈ ẇ − ρBᵀ∂λ/∂x = Δv + ΔK x: the printed Δv, ΔK are (the v- and x-coefficient parts of)
a *descent* direction, and subtracting them ascends. The sign of the smoothing terms shows it
too: v ← v − εv̈ is the backward heat equation.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..density import characteristic_density, count_particles
from ..law import AffineLaw, time_derivative
from ..problem import AttentionProblem
from ..cost import rollout_problem
from ..simulate import step
from ._objective import check_law
from ._runner import Runner
from ._solution import LineSearchRecord

__all__ = ["PaperRunner"]


@jax.jit
def _nominal_quantities(problem: AttentionProblem, K, v, center):
    """States, costates ∂λ/∂x, f, A, B, the log-density change and the stencil derivatives
    along the nominal trajectory from ``center`` (all on the grid, [T+1, ...])."""
    system, ts, sub = problem.system, problem.ts, problem.substeps
    dts = jnp.diff(ts)

    def flow(x, k):
        return step(system, x, K[k], v[k], ts[k], dts[k], sub)

    def body(x, k):
        x_next = flow(x, k)
        return x_next, (x_next, jax.jacfwd(flow)(x, k))

    _, (xs, jacs) = jax.lax.scan(body, center, jnp.arange(ts.shape[0] - 1))
    states = jnp.concatenate([center[None], xs])  # [T+1, n]

    def lam_T(x):  # λ at t = T
        e = problem.output(x) - problem.goal
        return problem.terminal_weight * e @ problem.terminal_matrix @ e

    p_T = jax.grad(lam_T)(states[-1])
    _, ps = jax.lax.scan(lambda p, jac: (jac.T @ p,) * 2, p_T, jacs, reverse=True)
    costates = jnp.concatenate([ps, p_T[None]])  # ∂λ/∂x at t_k
    controls = jnp.einsum("kmn,kn->km", K, states) + v
    f = jax.vmap(system.dynamics)(states, controls, ts)
    A, B = jax.vmap(jax.jacfwd(system.dynamics, argnums=(0, 1)))(states, controls, ts)
    _, logdets = jax.lax.scan(lambda c, j: (c - jnp.linalg.slogdet(j)[1],) * 2, 0.0, jacs)
    log_change = jnp.concatenate([jnp.zeros(1), logdets])
    Kd, vd = time_derivative(K, ts), time_derivative(v, ts)
    return dict(states=states, costates=costates, f=f, A=A, B=B, log_density_change=log_change,
                Kd=Kd, Kdd=time_derivative(Kd, ts), vd=vd, vdd=time_derivative(vd, ts))


@jax.jit
def _direction(K, q, rho):
    B, A, f = q["B"], q["A"], q["f"]
    closed_loop_rate = (
        jnp.einsum("kij,kj->ki", A, f)
        + jnp.einsum("kij,kjl,kl->ki", B, K, f)
        + jnp.einsum("kij,kj->ki", B, q["vd"])
    )
    dv = (
        -rho[:, None] * jnp.einsum("knm,kn->km", B, q["costates"])
        + q["vdd"]
        + 2 * jnp.einsum("kmn,kn->km", q["Kd"], f)
        + jnp.einsum("kmn,kn->km", K, closed_loop_rate)
    )
    dK = q["Kdd"] + jnp.einsum("kmi,kij,kjn->kmn", K, B, q["Kd"])
    return dK, dv


def _density_center(problem: AttentionProblem) -> jax.Array:
    dens = problem.initial_density
    for attr in ("center", "mean"):
        val = getattr(dens, attr, None)
        if val is not None:
            return jnp.asarray(val, jnp.float64)
    return jnp.mean(problem.particles, axis=0)


def _nominal_density(problem: AttentionProblem, K, v, q, center, density: str) -> jax.Array:
    """ρ at the nominal states [T+1]: the characteristic density, or Algorithm 2's counts."""
    if density == "characteristic":
        return characteristic_density(problem.initial_density, center[None], q["log_density_change"][None]).density[0]
    law = AffineLaw.tree_unflatten(None, (problem.ts, K, v))
    particles = rollout_problem(problem, law).states
    counts = count_particles(np.asarray(particles), problem.grid)
    return jnp.asarray(counts.density_at_particles(np.asarray(q["states"])[None])[0])


def _paper_step(problem: AttentionProblem, K, v, density: str):
    center = _density_center(problem)
    q = _nominal_quantities(problem, K, v, center)
    q["rho"] = _nominal_density(problem, K, v, q, center, density)
    dK, dv = _direction(K, q, q["rho"])
    return dK, dv, q


class PaperRunner(Runner):
    """Algorithm 1 as printed (or with the corrected sign), with the paper's line search."""

    record_type = LineSearchRecord

    def iterate(self):
        K, v = self.obj.unpack(self.z)
        dK, dv, _ = _paper_step(self.problem, K, v, self.solver.density)
        sign = -1.0 if self.solver.update == "printed" else 1.0
        d = self.obj.pack(sign * dK, sign * dv)
        eps = self.eps
        halvings = nonfinite = 0
        previous_trial = self.eta  # η_(−1) of the printed exit: the current iterate
        printed_exit = self.solver.line_search_exit == "printed"
        self.begin_trials()
        while True:
            self.trial_point()
            z_new = self.z + eps * d
            eta_new, terms_new = self.obj.value(z_new)
            finite = np.isfinite(eta_new)
            nonfinite += 0 if finite else 1
            if finite and (eta_new <= previous_trial if printed_exit else eta_new < self.eta):
                break
            if finite:
                previous_trial = eta_new
            if halvings >= self.solver.max_halvings:
                return self.fail(halvings, nonfinite, f"halvings (eps {eps:.3e})", step_size=eps, halvings=halvings)
            eps *= 0.5
            halvings += 1
        self.nonfinite += nonfinite
        self.eps = 1.5 * eps
        reason = self.accept(z_new, eta_new, terms_new)
        self.record(eta_new, self.terms_hist[-1], True, nonfinite, step_size=eps, halvings=halvings)
        return reason
