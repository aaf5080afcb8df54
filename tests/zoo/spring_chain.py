"""A chain of three masses joined by cubic springs, pushed at its two ends, written from the
docs as a user would.

x = (q1, q2, q3, q1_dot, q2_dot, q3_dot) (m, m/s), u = (force on mass 1, force on mass 3) (N).
Springs between neighbours: F = k d + k3 d^3 for an extension d; light viscous damping.
"""

from dataclasses import dataclass

import jax.numpy as jnp


@dataclass(frozen=True)
class SpringChain:
    mass: float = 1.0        # kg, each
    stiffness: float = 2.0   # N/m
    cubic: float = 5.0       # N/m^3
    damping: float = 0.1     # N s/m

    state_dim = 6
    control_dim = 2
    state_names = ("q1", "q2", "q3", "q1_dot", "q2_dot", "q3_dot")
    control_names = ("force 1", "force 3")
    state_box = ((-3.0, -3.0, -3.0, -6.0, -6.0, -6.0), (3.0, 3.0, 3.0, 6.0, 6.0, 6.0))

    def dynamics(self, x, u, t):
        q, dq = x[:3], x[3:]
        d = q[1:] - q[:-1]                              # extensions of the two springs
        f = self.stiffness * d + self.cubic * d**3      # spring tensions
        force = jnp.stack([f[0], f[1] - f[0], -f[1]]) - self.damping * dq
        force = force + jnp.stack([u[0], 0.0, u[1]])
        return jnp.concatenate([dq, force / self.mass])
