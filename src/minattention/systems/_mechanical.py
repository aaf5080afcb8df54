"""Mechanical systems of the library: double integrator, pendulum, cart-pole.

Angles follow one convention: θ = 0 hangs straight down, θ = π is upright; gravity g acts
downwards. Every system has ``output(x) = x`` (the goal is a state) and a ``state_box``
(lower [n], upper [n]) that :class:`~minattention.AttentionProblem` uses when no box is given.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import InputValueError
from ._base import check_params, static_system
from ._protocol import LinearSystem

__all__ = ["DoubleIntegrator", "Pendulum", "CartPole"]


@static_system
@dataclass(frozen=True)
class DoubleIntegrator:
    """A point mass in ``dimension`` directions driven by forces: ``m q̈ = u``.

    State ``x = (q_1..q_d, q̇_1..q̇_d)`` [2d] (m, m/s); control ``u`` [d] forces (N).

    Args:
        dimension: d >= 1 (1: a cart on a line; 2: a puck on a plane).
        mass: m (kg), default 1.
        position_limit, velocity_limit: half-widths of the default state box (m, m/s).

    Invariant: with ``u = 0`` the velocity is constant and so is the energy ½ m ‖q̇‖² (J).
    Any equilibrium: q̇ = 0, u = 0. :meth:`as_linear` gives the same system as a
    :class:`~minattention.LinearSystem` (A, B).
    """

    dimension: int = 1
    mass: float = 1.0
    position_limit: float = 10.0
    velocity_limit: float = 10.0

    def __post_init__(self) -> None:
        if isinstance(self.dimension, bool) or not isinstance(self.dimension, int) or self.dimension < 1:

            raise InputValueError(f"DoubleIntegrator.dimension must be an integer >= 1, got {self.dimension!r}")
        check_params(self, positive=("mass", "position_limit", "velocity_limit"))

    @property
    def state_dim(self) -> int:
        return 2 * self.dimension

    @property
    def state_names(self) -> tuple[str, ...]:
        d = self.dimension
        if d == 1:
            return ("q", "q̇")
        return tuple(f"q{i + 1}" for i in range(d)) + tuple(f"q̇{i + 1}" for i in range(d))

    @property
    def state_units(self) -> tuple[str, ...]:
        return ("m",) * self.dimension + ("m/s",) * self.dimension

    @property
    def control_names(self) -> tuple[str, ...]:
        return ("F",) if self.dimension == 1 else tuple(f"F{i + 1}" for i in range(self.dimension))

    @property
    def control_units(self) -> tuple[str, ...]:
        return ("N",) * self.dimension

    @property
    def plot_coordinates(self) -> tuple[int, int]:
        return (0, 1) if self.dimension > 1 else (0, 1)

    @property
    def control_dim(self) -> int:
        return self.dimension

    def dynamics(self, x, u, t=0.0):
        """ẋ = (q̇, u / m) [2d] for x [2d], u [d] (N)."""
        d = self.dimension
        return jnp.concatenate([x[d:], u / self.mass])

    def output(self, x):
        """The full state x [2d]."""
        return x

    def energy(self, x):
        """Kinetic energy ½ m ‖q̇‖² (J)."""
        return 0.5 * self.mass * jnp.sum(x[..., self.dimension:] ** 2, axis=-1)

    def as_linear(self) -> LinearSystem:
        """The same dynamics as ``LinearSystem(A, B)``."""
        d = self.dimension
        A = np.zeros((2 * d, 2 * d))
        A[:d, d:] = np.eye(d)
        B = np.concatenate([np.zeros((d, d)), np.eye(d) / self.mass])
        return LinearSystem(A, B)

    @property
    def state_box(self) -> tuple[np.ndarray, np.ndarray]:
        """±position_limit (m) on positions, ±velocity_limit (m/s) on velocities."""
        d = self.dimension
        upper = np.concatenate([np.full(d, self.position_limit), np.full(d, self.velocity_limit)])
        return -upper, upper


@static_system
@dataclass(frozen=True)
class Pendulum:
    """A torque-driven pendulum: ``m l² θ̈ = u − m g l sin θ − b θ̇``.

    State ``x = (θ, θ̇)`` (rad, rad/s), θ = 0 hanging down, θ = π upright; control ``u`` [1] the
    torque at the pivot (N·m).

    Args:
        mass: m (kg), a point mass at the end of a massless rod; default 1.
        length: l (m), default 1.
        gravity: g (m/s²), default 9.81.
        damping: b (N·m·s/rad), viscous friction at the pivot; default 0.

    Invariant: with ``u = 0`` and ``b = 0`` the energy ½ m l² θ̇² − m g l cos θ (J) is
    conserved. Equilibria with ``u = 0``: (0, 0) (stable) and (π, 0) (upright, unstable).
    """

    mass: float = 1.0
    length: float = 1.0
    gravity: float = 9.81
    damping: float = 0.0

    state_dim = 2
    control_dim = 1
    state_names = ("θ", "θ̇")
    state_units = ("rad", "rad/s")
    control_names = ("τ",)
    control_units = ("N·m",)
    plot_coordinates = (0, 1)

    def __post_init__(self) -> None:
        check_params(self, positive=("mass", "length"), nonnegative=("damping",), finite=("gravity",))

    def dynamics(self, x, u, t=0.0):
        """ẋ = (θ̇, (u − m g l sin θ − b θ̇) / (m l²)) [2] for x [2], u [1] (N·m)."""
        m, l, g, b = self.mass, self.length, self.gravity, self.damping
        theta, omega = x[0], x[1]
        alpha = (u[0] - m * g * l * jnp.sin(theta) - b * omega) / (m * l * l)
        return jnp.stack([omega, alpha])

    def output(self, x):
        """The full state (θ, θ̇)."""
        return x

    def sample_goals(self, rng, num: int):
        """``num`` goals [num, 2] for a goal study (the protocol's optional hook): at rest at an
        angle θ_f ~ U(π/2, 3π/2) rad, i.e. anywhere in the upper half circle (upright ± 90°)."""
        theta = rng.uniform(0.5 * np.pi, 1.5 * np.pi, size=int(num))
        return np.stack([theta, np.zeros_like(theta)], axis=1)

    def energy(self, x):
        """½ m l² θ̇² − m g l cos θ (J)."""
        m, l, g = self.mass, self.length, self.gravity
        return 0.5 * m * l * l * x[..., 1] ** 2 - m * g * l * jnp.cos(x[..., 0])

    @property
    def state_box(self) -> tuple[np.ndarray, np.ndarray]:
        """θ ∈ [−2π, 2π] rad, θ̇ ∈ [−4π, 4π] rad/s."""
        return np.array([-2 * np.pi, -4 * np.pi]), np.array([2 * np.pi, 4 * np.pi])


@static_system
@dataclass(frozen=True)
class CartPole:
    """A cart on a rail with a pole hinged on it, pushed by a horizontal force.

    State ``x = (p, θ, ṗ, θ̇)`` (m, rad, m/s, rad/s): cart position p, pole angle θ (0 hanging
    down, π upright); control ``u`` [1] the force on the cart (N). The pole is a point mass at
    the end of a massless rod (Tedrake, *Underactuated Robotics*, ch. 3)::

        (M + m) p̈ + m l θ̈ cos θ − m l θ̇² sin θ = u
        m l p̈ cos θ + m l² θ̈ + m g l sin θ = 0

    Args:
        cart_mass: M (kg), default 1. pole_mass: m (kg), default 0.1.
        length: l (m), pivot to the pole's mass; default 0.5. gravity: g (m/s²), default 9.81.

    Invariants with ``u = 0``: the energy ½(M+m)ṗ² + m l ṗ θ̇ cos θ + ½ m l² θ̇² − m g l cos θ (J)
    and the horizontal momentum (M+m) ṗ + m l θ̇ cos θ (kg·m/s). Equilibria: any p with θ = 0
    or π at rest.
    """

    cart_mass: float = 1.0
    pole_mass: float = 0.1
    length: float = 0.5
    gravity: float = 9.81

    state_dim = 4
    control_dim = 1
    state_names = ("p", "θ", "ṗ", "θ̇")
    state_units = ("m", "rad", "m/s", "rad/s")
    control_names = ("F",)
    control_units = ("N",)
    plot_coordinates = (0, 1)

    def __post_init__(self) -> None:
        check_params(self, positive=("cart_mass", "pole_mass", "length"), finite=("gravity",))

    def dynamics(self, x, u, t=0.0):
        """ẋ = (ṗ, θ̇, p̈, θ̈) [4] for x [4], u [1] (N), by the closed-form 2x2 solve."""
        M, m, l, g = self.cart_mass, self.pole_mass, self.length, self.gravity
        theta, dp, dtheta = x[1], x[2], x[3]
        s, c = jnp.sin(theta), jnp.cos(theta)
        den = M + m * s * s
        ddp = (u[0] + m * s * (l * dtheta * dtheta + g * c)) / den
        ddtheta = (-u[0] * c - m * l * dtheta * dtheta * c * s - (M + m) * g * s) / (l * den)
        return jnp.stack([dp, dtheta, ddp, ddtheta])

    def output(self, x):
        """The full state (p, θ, ṗ, θ̇)."""
        return x

    def energy(self, x):
        """Total mechanical energy (J)."""
        M, m, l, g = self.cart_mass, self.pole_mass, self.length, self.gravity
        theta, dp, dtheta = x[..., 1], x[..., 2], x[..., 3]
        return (0.5 * (M + m) * dp**2 + m * l * dp * dtheta * jnp.cos(theta)
                + 0.5 * m * l * l * dtheta**2 - m * g * l * jnp.cos(theta))

    def momentum(self, x):
        """Horizontal momentum (M + m) ṗ + m l θ̇ cos θ (kg·m/s)."""
        M, m, l = self.cart_mass, self.pole_mass, self.length
        return (M + m) * x[..., 2] + m * l * x[..., 3] * jnp.cos(x[..., 1])

    @property
    def state_box(self) -> tuple[np.ndarray, np.ndarray]:
        """p ∈ [−3, 3] m, θ ∈ [−π/2, 3π/2] rad, ṗ ∈ [−10, 10] m/s, θ̇ ∈ [−20, 20] rad/s: both
        hanging (θ = 0) and upright (θ = π) lie well inside, so either is a natural start."""
        return np.array([-3.0, -np.pi / 2, -10.0, -20.0]), np.array([3.0, 1.5 * np.pi, 10.0, 20.0])
