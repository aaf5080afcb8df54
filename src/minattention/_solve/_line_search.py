"""L-BFGS and steepest descent on the exact (reverse-mode) gradient, with a NaN-safe
backtracking line search: a non-finite trial is rejected like any trial that does not decrease η."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ._runner import Runner
from ._solution import LineSearchRecord
from ._status import Status

__all__ = ["GradientRunner", "LBFGSRunner", "DescentRunner"]


#: An accepted step halved this many times (a factor 2¹⁰ below its first trial) is cut short.
STALL_HALVINGS = 10


class GradientRunner(Runner):
    """A line search along −H g (L-BFGS, :class:`LBFGSRunner`) or −g (descent,
    :class:`DescentRunner`) on the exact gradient."""

    record_type = LineSearchRecord
    #: L-BFGS's two-loop recursion and Armijo test (True), or steepest descent with the paper's
    #: step rule (False)
    quasi_newton: bool = False

    def initial_evaluation(self):
        eta, terms, grad = self.obj.value_and_grad(self.z)
        self.grad = grad
        self.s_hist: list[jax.Array] = []
        self.y_hist: list[jax.Array] = []
        return eta, terms

    @property
    def _lbfgs(self) -> bool:
        return self.quasi_newton

    def _direction(self) -> jax.Array:
        """−H g from the two-loop recursion over the stored pairs (−g for descent)."""
        g = self.grad
        if not self._lbfgs or not self.s_hist:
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

    def iterate(self):
        lbfgs = self._lbfgs
        d = self._direction()
        slope = float(jnp.dot(self.grad, d))
        if not np.isfinite(slope) or slope >= 0:  # memory gave no descent: restart from -g
            self.s_hist.clear(), self.y_hist.clear()
            d = -self.grad
            slope = float(jnp.dot(self.grad, d))
        if slope == 0.0:
            return Status.GRADIENT_ZERO, "the gradient is zero"
        if lbfgs:
            # First step (no curvature yet): largest change of a variable = 1e3·ε0 (N·m units).
            alpha = 1.0 if self.s_hist else 1e3 * self.solver.step_size / float(jnp.max(jnp.abs(d)))
        else:
            alpha = self.eps
        halvings = nonfinite = 0
        self.begin_trials()
        while True:
            self.trial_point()
            z_new = self.z + alpha * d
            eta_new, terms_new, grad_new = self.obj.value_and_grad(z_new)
            finite = np.isfinite(eta_new) and bool(jnp.all(jnp.isfinite(grad_new)))
            if not finite:
                nonfinite += 1
            armijo = 1e-4 * alpha * slope if lbfgs else 0.0
            if finite and eta_new < self.eta + armijo:
                break
            if halvings >= self.solver.max_halvings:
                return self.fail(halvings, nonfinite, f"halvings (step {alpha:.3e})", step_size=alpha, halvings=halvings)
            alpha *= 0.5
            halvings += 1
        self.nonfinite += nonfinite
        if lbfgs:
            s, y = z_new - self.z, grad_new - self.grad
            if float(jnp.dot(s, y)) > 1e-12 * float(jnp.linalg.norm(s) * jnp.linalg.norm(y)):
                self.s_hist.append(s), self.y_hist.append(y)
                if len(self.s_hist) > self.solver.history:
                    self.s_hist.pop(0), self.y_hist.pop(0)
        else:
            self.eps = 1.5 * alpha
        self.grad = grad_new
        self._halvings = halvings
        reason = self.accept(z_new, eta_new, terms_new)
        self.record(eta_new, self.terms_hist[-1], True, nonfinite, step_size=alpha, halvings=halvings)
        return reason

    def cut_short(self):
        if self._halvings < STALL_HALVINGS:
            return None
        return f"the accepted step was halved {self._halvings} times (>= {STALL_HALVINGS})"

    def dump(self):
        out = super().dump()
        out["grad"] = np.asarray(self.grad)
        k = len(self.s_hist)
        size = int(np.asarray(self.z).shape[0])
        out["s_hist"] = np.stack([np.asarray(s) for s in self.s_hist]) if k else np.zeros((0, size))
        out["y_hist"] = np.stack([np.asarray(y) for y in self.y_hist]) if k else np.zeros((0, size))
        return out

    def load(self, data, source):
        super().load(data, source)
        self.grad = jnp.asarray(data["grad"])
        self.s_hist = [jnp.asarray(s) for s in data["s_hist"]]
        self.y_hist = [jnp.asarray(y) for y in data["y_hist"]]


class LBFGSRunner(GradientRunner):
    """The runner of :class:`~minattention.LBFGS` (needs the solver's ``history`` and ``step_size``)."""

    quasi_newton = True


class DescentRunner(GradientRunner):
    """The runner of :class:`~minattention.Descent` (needs the solver's ``step_size``)."""

    quasi_newton = False
