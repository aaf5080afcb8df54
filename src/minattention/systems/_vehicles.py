"""Vehicles of the library: the unicycle (nonholonomic) and the planar quadrotor.

Both have ``output(x) = x`` (the goal is a pose or a full state) and a ``state_box``.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from ._base import check_params, static_system

__all__ = ["Unicycle", "PlanarQuadrotor"]


@static_system
@dataclass(frozen=True)
class Unicycle:
    """The kinematic unicycle: ``ẋ = v cos θ, ẏ = v sin θ, θ̇ = ω``.

    State ``x = (x, y, θ)`` (m, m, rad): position and heading; control ``u = (v, ω)``: forward
    speed (m/s) and turn rate (rad/s). Nonholonomic: it cannot move sideways,
    ``ẋ sin θ − ẏ cos θ = 0`` at every state and control.

    Args:
        position_limit: half-width of the default box on x and y (m), default 5.

    Closed form: constant (v, ω ≠ 0) runs a circle of radius v / ω; ω = 0 a straight line.
    Every state is an equilibrium of u = 0.
    """

    position_limit: float = 5.0

    state_dim = 3
    control_dim = 2
    state_names = ("x", "y", "θ")
    state_units = ("m", "m", "rad")
    control_names = ("v", "ω")
    control_units = ("m/s", "rad/s")
    plot_coordinates = (0, 1)

    def __post_init__(self) -> None:
        check_params(self, positive=("position_limit",))

    def dynamics(self, x, u, t=0.0):
        """ẋ = (v cos θ, v sin θ, ω) [3] for x [3], u = (v, ω) [2]."""
        theta = x[2]
        return jnp.stack([u[0] * jnp.cos(theta), u[0] * jnp.sin(theta), u[1]])

    def output(self, x):
        """The pose (x, y, θ)."""
        return x

    @property
    def state_box(self) -> tuple[np.ndarray, np.ndarray]:
        """x, y ∈ [−position_limit, position_limit] m, θ ∈ [−2π, 2π] rad."""
        L = self.position_limit
        return np.array([-L, -L, -2 * np.pi]), np.array([L, L, 2 * np.pi])


@static_system
@dataclass(frozen=True)
class PlanarQuadrotor:
    """A quadrotor in the vertical (x, z) plane with two rotors at ±``arm_length``.

    State ``x = (x, z, θ, ẋ, ż, θ̇)`` (m, m, rad, m/s, m/s, rad/s), θ the roll angle (θ > 0 tilts
    the thrust towards −x); control ``u = (u1, u2)`` the rotor thrusts (N)::

        m ẍ = −(u1 + u2) sin θ,   m z̈ = (u1 + u2) cos θ − m g,   I θ̈ = r (u1 − u2)

    Args:
        mass: m (kg), default 0.486. arm_length: r (m), default 0.25. inertia: I (kg·m²),
        default 0.00383 (Tedrake, *Underactuated Robotics*). gravity: g (m/s²), default 9.81.

    Invariant with ``u = 0``: free fall conserves ½ m (ẋ² + ż²) + ½ I θ̇² + m g z (J).
    Equilibrium: any position at θ = 0 at rest with hover thrust u1 = u2 = m g / 2
    (:attr:`hover_thrust`).
    """

    mass: float = 0.486
    arm_length: float = 0.25
    inertia: float = 0.00383
    gravity: float = 9.81

    state_dim = 6
    control_dim = 2
    state_names = ("x", "z", "θ", "ẋ", "ż", "θ̇")
    state_units = ("m", "m", "rad", "m/s", "m/s", "rad/s")
    control_names = ("u1", "u2")
    control_units = ("N", "N")
    plot_coordinates = (0, 1)

    def __post_init__(self) -> None:
        check_params(self, positive=("mass", "arm_length", "inertia"), finite=("gravity",))

    @property
    def hover_thrust(self) -> np.ndarray:
        """(m g / 2, m g / 2) [2] (N): the controls that hold any level pose at rest."""
        return np.full(2, 0.5 * self.mass * self.gravity)

    def dynamics(self, x, u, t=0.0):
        """ẋ [6] for x [6], u [2] (N)."""
        m, r, I, g = self.mass, self.arm_length, self.inertia, self.gravity
        theta = x[2]
        thrust = u[0] + u[1]
        return jnp.stack([
            x[3], x[4], x[5],
            -thrust * jnp.sin(theta) / m,
            thrust * jnp.cos(theta) / m - g,
            r * (u[0] - u[1]) / I,
        ])

    def output(self, x):
        """The full state."""
        return x

    def energy(self, x):
        """½ m (ẋ² + ż²) + ½ I θ̇² + m g z (J)."""
        m, I, g = self.mass, self.inertia, self.gravity
        return 0.5 * m * (x[..., 3] ** 2 + x[..., 4] ** 2) + 0.5 * I * x[..., 5] ** 2 + m * g * x[..., 1]

    @property
    def state_box(self) -> tuple[np.ndarray, np.ndarray]:
        """x, z ∈ [−5, 5] m, θ ∈ [−π, π] rad, ẋ, ż ∈ [−10, 10] m/s, θ̇ ∈ [−20, 20] rad/s."""
        return (np.array([-5.0, -5.0, -np.pi, -10.0, -10.0, -20.0]),
                np.array([5.0, 5.0, np.pi, 10.0, 10.0, 20.0]))
