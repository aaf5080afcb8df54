"""An underactuated double pendulum, written from the docs as a user would: two point masses on
massless rods, the shoulder is a free pivot, the only torque acts at the elbow (an acrobot).

x = (theta1, theta2, theta1_dot, theta2_dot) (rad, rad/s; theta1 from hanging, theta2 relative
to the upper rod), u = elbow torque (N m).
"""

from dataclasses import dataclass

import jax.numpy as jnp


@dataclass(frozen=True)
class DoublePendulum:
    m1: float = 1.0      # kg
    m2: float = 1.0      # kg
    l1: float = 1.0      # m
    l2: float = 1.0      # m
    gravity: float = 9.81
    damping: float = 0.05

    state_dim = 4
    control_dim = 1
    state_names = ("theta1", "theta2", "theta1_dot", "theta2_dot")
    control_names = ("elbow torque",)

    def dynamics(self, x, u, t):
        q1, q2, dq1, dq2 = x
        m1, m2, l1, l2, g = self.m1, self.m2, self.l1, self.l2, self.gravity
        c2, s2 = jnp.cos(q2), jnp.sin(q2)
        M11 = (m1 + m2) * l1**2 + m2 * l2**2 + 2 * m2 * l1 * l2 * c2
        M12 = m2 * l2**2 + m2 * l1 * l2 * c2
        M22 = m2 * l2**2
        h = m2 * l1 * l2 * s2
        C1 = -h * (2 * dq1 * dq2 + dq2**2)
        C2 = h * dq1**2
        G1 = (m1 + m2) * g * l1 * jnp.sin(q1) + m2 * g * l2 * jnp.sin(q1 + q2)
        G2 = m2 * g * l2 * jnp.sin(q1 + q2)
        tau1 = -self.damping * dq1
        tau2 = u[0] - self.damping * dq2
        det = M11 * M22 - M12**2
        r1, r2 = tau1 - C1 - G1, tau2 - C2 - G2
        ddq1 = (M22 * r1 - M12 * r2) / det
        ddq2 = (-M12 * r1 + M11 * r2) / det
        return jnp.stack([dq1, dq2, ddq1, ddq2])

    def output(self, x):  # the pose: both angles
        return x[:2]
