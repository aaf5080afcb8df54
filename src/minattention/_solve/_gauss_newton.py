"""Levenberg–Marquardt on η = ‖r(z)‖² with the exact Jacobian of the residuals.

Every term of η is a sum of squares (:func:`minattention.cost.residual_blocks`), so the
Gauss–Newton matrix JᵀJ is a positive semi-definite model of the Hessian that captures the very
different sensitivities of the law's parameters (which ruin plain gradient descent here).
Marquardt's scaling (damping μ·diag(JᵀJ)) makes the step invariant to the units of K and v. A
trial that does not decrease η, or is non-finite, is rejected and μ grows ×4; an accepted step
shrinks μ ÷3.

Warm start (a :class:`GaussNewtonModel`): the first linearisation is replaced by the model's JᵀJ
and the exact gradient at the start (reverse mode, about 1/15 of a linearisation's cost); every
later iteration linearises as usual, so for a moved goal the iterates are those of a cold start to
rounding, one linearisation cheaper. A chord variant that kept JᵀJ frozen for later iterations
was measured and dropped: on Experiment 1 JᵀJ changes by ~9 % per step and the frozen steps
needed 3–8 damping increases each.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .._program_store import stored_jit
from ._runner import Runner
from ._solution import GaussNewtonModel, GaussNewtonRecord
from ._status import Status


def damping_diagonal(gn) -> np.ndarray:
    """Marquardt's scaling D = diag(JᵀJ), floored at 1e-12 of its largest entry (a variable with
    no curvature still gets some damping)."""
    diag = np.diag(np.asarray(gn)).copy()
    return np.maximum(diag, 1e-12 * max(float(diag.max()), 1e-300))


def increased_damping(mu: float) -> float:
    """μ after a rejected trial (×4)."""
    return mu * 4.0


def decreased_damping(mu: float) -> float:
    """μ after an accepted step (÷3, floored at 1e-12)."""
    return max(mu / 3.0, 1e-12)


#: A step accepted at a damping μ at or above this (Marquardt's scaling: each variable's step is
#: then at most about half its Gauss–Newton step) is cut short ...
STALL_DAMPING = 1.0
#: ... when the lightly damped model (μ = the solver's initial damping) still predicts a relative
#: decrease of η above this many times the tolerance.
STALL_PREDICTION = 10.0


def predicted_relative_decrease(gn, grad_half, damping_diag, mu: float, eta: float) -> float:
    """The Gauss–Newton model's decrease of η for the step damped by μ, relative to η:
    ``−(2 gᵀδ + δᵀ JᵀJ δ) / η`` with ``g = Jᵀr`` and ``δ`` of :func:`_damped_step`."""
    delta = np.asarray(_damped_step(gn, grad_half, damping_diag, mu))
    g, G = np.asarray(grad_half), np.asarray(gn)
    return float(-(2.0 * g @ delta + delta @ G @ delta) / max(abs(eta), 1e-300))


def cut_short_text(mu_used: float, gn, grad_half, damping_diag, initial_damping: float, eta: float,
                   tolerance: float) -> str | None:
    """Why a Gauss–Newton step accepted at damping ``mu_used`` was cut short (see
    :data:`STALL_DAMPING`, :data:`STALL_PREDICTION`), or None if it was not."""
    if mu_used < STALL_DAMPING:
        return None
    predicted = predicted_relative_decrease(gn, grad_half, damping_diag, initial_damping, eta)
    if not np.isfinite(predicted) or predicted <= STALL_PREDICTION * tolerance:
        return None
    return (f"damping mu {mu_used:.3e} >= {STALL_DAMPING:g}, and the model at mu {initial_damping:g} still "
            f"predicts a relative decrease of {predicted:.3e}")


def damping_failure_text(mu: float) -> str:
    """How the failed trials of a damping search are named in ``Solution.detail``."""
    return f"increases of the damping (mu {mu:.3e})"


@stored_jit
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


class GaussNewtonRunner(Runner):
    """The runner of :class:`~minattention.GaussNewton` (module docstring)."""

    record_type = GaussNewtonRecord
    trial_attributes = ("mu",)  # the damping grows during the trials of an iteration

    def initial_evaluation(self):
        model = self.warm_model
        self.mu = self.solver.initial_damping  # as a cold start (the final μ of the last solve, ~1e-6, overshoots)
        if model is not None:
            self._set_matrix(jnp.asarray(model.matrix))
            eta, terms, grad = self.obj.value_and_grad(self.z)
            self.grad_half = jnp.asarray(0.5 * np.asarray(grad))  # NumPy: no eager XLA op to compile here
            self.linearized_at_z = False
            return eta, terms
        self._linearize()
        return self.obj.value(self.z)

    def _set_matrix(self, gn):
        self.damping_diag = jnp.asarray(damping_diagonal(gn))
        self.gn = jnp.asarray(gn)

    def _normal_equations(self, z):
        return self.obj.normal_equations(z, reference=self.solver.jacobian == "autodiff")

    def _linearize(self):
        _, grad_half, gn = self._normal_equations(self.z)
        self.grad_half = jnp.asarray(grad_half)  # ½∇η = Jᵀr
        self._set_matrix(gn)
        self.linearized_at_z = True

    def iterate(self):
        increases = nonfinite = 0
        if not np.any(np.asarray(self.grad_half) != 0):  # on the host: no eager program to compile
            return Status.GRADIENT_ZERO, "the gradient is zero"
        self.begin_trials()
        while True:
            self.trial_point()
            delta = _damped_step(self.gn, self.grad_half, self.damping_diag, self.mu)
            z_new = self.z + jnp.asarray(delta)
            eta_new, terms_new = self.obj.value(z_new)
            finite = bool(np.isfinite(eta_new))
            nonfinite += 0 if finite else 1
            if finite and eta_new < self.eta:
                break
            if increases >= self.solver.max_halvings:
                return self.fail(increases, nonfinite, damping_failure_text(self.mu),
                                  damping=self.mu, damping_increases=increases)
            self.mu = increased_damping(self.mu)
            increases += 1
        self.nonfinite += nonfinite
        mu_used = self._mu_used = self.mu
        self._eta_before = self.eta
        self.mu = decreased_damping(self.mu)
        reason = self.accept(z_new, eta_new, terms_new)
        self.record(eta_new, self.terms_hist[-1], True, nonfinite, damping=mu_used, damping_increases=increases)
        self.linearized_at_z = False
        self.consistent_point()  # the step is accepted; the linearisation below may take long
        if reason is None and not self.should_stop():  # stopping: resume re-linearises (load)
            self._linearize()
        return reason

    def cut_short(self):
        # the linearisation of this iteration (at the point the step left) is still in self.gn
        return cut_short_text(self._mu_used, self.gn, self.grad_half, self.damping_diag,
                              self.solver.initial_damping, self._eta_before, self.tolerance)

    def model(self) -> GaussNewtonModel:
        matrix = np.asarray(self.gn) if self.linearized_at_z else None
        shape = (int(self.problem.ts.shape[0]), self.problem.control_dim, self.problem.state_dim)
        return GaussNewtonModel(
            (lambda z=self.z: self._normal_equations(z)[2]),
            spline_basis=self.obj.spline_basis, shape=shape, matrix=matrix,
            warm_up=lambda obj=self.obj, z=self.z: jax.block_until_ready(obj.value_and_grad(z)[2]),
        )

    def dump(self):
        out = super().dump()
        out["mu"] = np.asarray(self.mu)
        return out

    def load(self, data, source):
        super().load(data, source)
        self.mu = float(data["mu"])
        counted = self.obj.evaluations
        self._linearize()  # rebuilds the state the checkpoint left out; the count stays the run's
        self.obj.evaluations = counted
