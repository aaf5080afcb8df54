"""A damped mass on a cubic spring, ẍ = u − x³ − c ẋ, for ``examples/density_mixture.toml`` (the
system of ``examples/density_mixture.py``, written as a user's system file)."""

from dataclasses import dataclass

import jax.numpy as jnp


@dataclass(frozen=True)
class CubicSpring:
    """x = (position (m), velocity (m/s)), u = force per unit mass (m/s²)."""

    damping: float = 0.8
    state_dim = 2
    control_dim = 1
    state_names, state_units = ("x", "ẋ"), ("m", "m/s")
    control_names, control_units = ("u",), ("m/s²",)
    state_box = ((-3.0, -3.0), (3.0, 3.0))

    def dynamics(self, x, u, t):
        return jnp.stack([x[1], u[0] - x[0] ** 3 - self.damping * x[1]])
