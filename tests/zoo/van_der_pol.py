"""A forced Van der Pol oscillator, written from the docs as a user would.

x = (position, velocity), u = force: q'' = mu (1 - q^2) q' - q + u.
"""

from dataclasses import dataclass

import jax.numpy as jnp


@dataclass(frozen=True)
class VanDerPol:
    mu: float = 1.0

    state_dim = 2
    control_dim = 1
    state_box = ((-4.0, -6.0), (4.0, 6.0))

    def dynamics(self, x, u, t):
        q, dq = x[0], x[1]
        return jnp.stack([dq, self.mu * (1.0 - q**2) * dq - q + u[0]])
