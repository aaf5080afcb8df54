"""A user's own system for minattention: a mass on a spring with a nonlinear (cubic) stiffening.

Any class with state_dim, control_dim and dynamics(x, u, t) written with jax.numpy works;
output(x), state_box and the names and units that label the figures (state_names, state_units,
control_names, control_units) are optional. It must be hashable: a frozen dataclass is.
"""

from dataclasses import dataclass

import jax.numpy as jnp


@dataclass(frozen=True)
class MySystem:
    """x = (position (m), velocity (m/s)), u = force (N): m q'' = u - k q - k3 q^3 - c q'."""

    mass: float = 1.0
    stiffness: float = 4.0
    cubic: float = 1.0
    damping: float = 0.1

    state_dim = 2
    control_dim = 1
    state_names, state_units = ("q", "q̇"), ("m", "m/s")  # optional: figure and table labels
    control_names, control_units = ("F",), ("N",)

    def dynamics(self, x, u, t):
        q, dq = x[0], x[1]
        force = u[0] - self.stiffness * q - self.cubic * q**3 - self.damping * dq
        return jnp.stack([dq, force / self.mass])

    def output(self, x):  # the goal is set on the position only
        return x[:1]
