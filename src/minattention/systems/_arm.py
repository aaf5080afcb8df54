"""Two-link planar arm of the paper's Appendix A, with its errata fixed (docs/paper-errata-and-choices.md#errata).

State ``x = (q1, q2, q̇1, q̇2)`` (rad, rad/s), control ``u = τ`` joint torques (N·m).
Dynamics ``M(q) q̈ + b(q, q̇) = τ`` with (I1, I2 inertias *about the joints*, docs/paper-errata-and-choices.md#erratum-joint-inertias)::

    m11 = I1 + I2 + 2 M2 L1 S2 cos q2 + M2 L1²      m12 = m21 = I2 + M2 L1 S2 cos q2
    m22 = I2
    b1  = -M2 L1 S2 (2 q̇1 + q̇2) q̇2 sin q2 + B11 q̇1 + B12 q̇2              (erratum 1, 3)
          + g [(M1 S1 + M2 L1) sin q1 + M2 S2 sin(q1 + q2)]                  (erratum 2)
    b2  =  M2 L1 S2 q̇1² sin q2 + B22 q̇2 + B21 q̇1 + g M2 S2 sin(q1 + q2)

Gravity acts along +X of the kinematics frame (q = 0 hangs at rest); default g = 0, the
horizontal arm the parameter values (Li & Todorov 2004) were made for.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from .._checks import as_float_array, check_shape
from ..fastmath import cos, sincos
from ..errors import InputValueError, UnreachableGoalError

__all__ = ["ArmParams", "TwoLinkArm", "ARM_PARAMETERS", "ARM_VISCOSITY", "ARM_STATE_LOWER", "ARM_STATE_UPPER"]

#: Li & Todorov's (2004) two-link arm, the values the paper's experiments use (it prints none;
#: docs/paper-errata-and-choices.md#arm-parameters): masses (kg), lengths and joint-to-centre
#: distances (m), inertias about the joints (kg m²).
ARM_PARAMETERS = dict(M1=1.4, M2=1.0, L1=0.30, L2=0.33, S1=0.11, S2=0.16, I1=0.025, I2=0.045)
#: Joint viscosity B (N m s / rad).
ARM_VISCOSITY = ((0.05, 0.025), (0.025, 0.05))
#: The arm's state box X = [−5, 5]² × [−300, 300]² of (q1, q2, q̇1, q̇2) (rad, rad/s).
ARM_STATE_LOWER = (-5.0, -5.0, -300.0, -300.0)
ARM_STATE_UPPER = (5.0, 5.0, 300.0, 300.0)


@dataclass(frozen=True)
class ArmParams:
    """Physical parameters of the two-link arm (SI units). Defaults: Li & Todorov 2004.

    Attributes:
        M1, M2: link masses (kg). L1, L2: link lengths (m). S1, S2: distance from the joint to
        the link's centre of mass (m). I1, I2: link inertias about their joints (kg·m²).
        viscosity: joint viscous friction matrix B (N·m·s/rad), as a nested tuple.
        gravity: g (m/s²), acting along +X.
    """

    M1: float = ARM_PARAMETERS["M1"]
    M2: float = ARM_PARAMETERS["M2"]
    L1: float = ARM_PARAMETERS["L1"]
    L2: float = ARM_PARAMETERS["L2"]
    S1: float = ARM_PARAMETERS["S1"]
    S2: float = ARM_PARAMETERS["S2"]
    I1: float = ARM_PARAMETERS["I1"]
    I2: float = ARM_PARAMETERS["I2"]
    viscosity: tuple[tuple[float, float], tuple[float, float]] = ARM_VISCOSITY
    gravity: float = 0.0

    def __post_init__(self) -> None:
        for name in ("M1", "M2", "L1", "L2", "I1", "I2"):
            val = getattr(self, name)
            if not np.isfinite(val) or val <= 0:
                raise InputValueError(f"ArmParams.{name} must be a finite positive number, got {val!r}")
        for name in ("S1", "S2", "gravity"):
            if not np.isfinite(getattr(self, name)):
                raise InputValueError(f"ArmParams.{name} must be finite, got {getattr(self, name)!r}")
        visc = np.asarray(self.viscosity, dtype=float)
        if visc.shape != (2, 2) or not np.all(np.isfinite(visc)):
            raise InputValueError(f"ArmParams.viscosity must be a finite 2x2 matrix, got {self.viscosity!r}")
        object.__setattr__(self, "viscosity", tuple(tuple(float(c) for c in row) for row in visc))
        # M must be positive-definite for every q2: its determinant is smallest at cos q2 = ±1.
        for c in (-1.0, 1.0):
            m11 = self.I1 + self.I2 + 2 * self.M2 * self.L1 * self.S2 * c + self.M2 * self.L1**2
            m12 = self.I2 + self.M2 * self.L1 * self.S2 * c
            if m11 * self.I2 - m12**2 <= 0:
                raise InputValueError(
                    "ArmParams give a mass matrix that is not positive-definite (det M <= 0 at "
                    f"cos q2 = {c:+.0f}); check I1, I2 (inertias about the joints) against M2 L1 S2"
                )


@jax.tree_util.register_pytree_node_class
@dataclass(frozen=True, eq=False, init=False)
class TwoLinkArm:
    """The paper's two-link planar arm (a :class:`~minattention.systems.System`).

    Args:
        params: an :class:`ArmParams`; ``TwoLinkArm(gravity=9.81)`` is a shortcut that
            overrides the default parameters' gravity.
    """

    params: ArmParams = field(default_factory=ArmParams)
    state_dim: int = field(default=4, init=False)
    control_dim: int = field(default=2, init=False)
    state_names = ("q1", "q2", "q̇1", "q̇2")
    state_units = ("rad", "rad", "rad/s", "rad/s")
    control_names = ("τ1", "τ2")
    control_units = ("N·m", "N·m")
    #: the hand output (X, Y, Ẋ, Ẏ) is weighted by the identity, as in the paper (γ I): unit scales
    output_scale = (1.0, 1.0, 1.0, 1.0)

    def __init__(self, params: ArmParams | None = None, *, gravity: float | None = None) -> None:
        if params is None:
            params = ArmParams()
        if not isinstance(params, ArmParams):
            raise TypeError(f"params must be an ArmParams, got {type(params).__name__}")
        if gravity is not None:
            params = ArmParams(**{**params.__dict__, "gravity": float(gravity)})
        object.__setattr__(self, "params", params)
        object.__setattr__(self, "state_dim", 4)
        object.__setattr__(self, "control_dim", 2)

    # -- pytree: parameters are static (hashable), so a change of parameters recompiles.
    def tree_flatten(self):
        return (), self.params

    @classmethod
    def tree_unflatten(cls, params, children):
        return cls(params)

    def __hash__(self) -> int:
        return hash((type(self), self.params))

    def __eq__(self, other) -> bool:
        # Exact type: a subclass with other dynamics must not share this arm's compiled code.
        return type(other) is type(self) and other.params == self.params

    # -- dynamics
    # One component-wise implementation serves mass_matrix, bias, dynamics and the rollout's
    # structure-of-arrays fast path (simulate._rollout_soa), so they agree to the last bit. It
    # uses minattention.fastmath's vectorisable sin/cos (jnp.sin/cos are scalar libm calls on
    # XLA's CPU backend), evaluates sin q2 and cos q2 once, and leaves the gravity terms (and
    # their sin q1, cos q1) out of the traced program when the static gravity is 0.
    def _mass_terms(self, c2):
        """(m11, m12, m22) of M(q) (kg·m²) from cos q2 (any shape)."""
        p = self.params
        h = p.M2 * p.L1 * p.S2
        return p.I1 + p.I2 + 2.0 * h * c2 + p.M2 * p.L1**2, p.I2 + h * c2, p.I2

    def _bias_terms(self, q1, q2, dq1, dq2, s2, c2):
        """(b1, b2) of b(q, q̇) (N·m); s2, c2 = sin q2, cos q2 (all the same shape)."""
        p = self.params
        h = p.M2 * p.L1 * p.S2
        (b11, b12), (b21, b22) = p.viscosity
        b1 = -h * (2.0 * dq1 + dq2) * dq2 * s2 + b11 * dq1 + b12 * dq2
        b2 = h * dq1 * dq1 * s2 + b22 * dq2 + b21 * dq1
        if p.gravity != 0.0:  # static: g = 0 traces no gravity trig at all
            s1, c1 = sincos(q1)
            s12 = s1 * c2 + c1 * s2  # sin(q1 + q2) from the sines and cosines already at hand
            b1 = b1 + p.gravity * ((p.M1 * p.S1 + p.M2 * p.L1) * s1 + p.M2 * p.S2 * s12)
            b2 = b2 + p.gravity * p.M2 * p.S2 * s12
        return b1, b2

    def _dynamics_components(self, x, u, t=0.0):
        """ẋ as a tuple of 4 arrays from x = (q1, q2, q̇1, q̇2), u = (τ1, τ2), tuples of arrays
        of one common shape (rad, rad/s, N·m); the structure-of-arrays form of :meth:`dynamics`
        (the arm is time-invariant: ``t`` is unused)."""
        q1, q2, dq1, dq2 = x
        s2, c2 = sincos(q2)
        m11, m12, m22 = self._mass_terms(c2)
        b1, b2 = self._bias_terms(q1, q2, dq1, dq2, s2, c2)
        r1, r2 = u[0] - b1, u[1] - b2
        # Closed-form 2x2 solve M q̈ = r: cheaper than a general LU inside vmap'd RK4 stages.
        det = m11 * m22 - m12 * m12
        return dq1, dq2, (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det

    def mass_matrix(self, q: jax.Array) -> jax.Array:
        """M(q) [2, 2] (kg·m²) for joint angles q [2]."""
        m11, m12, m22 = self._mass_terms(cos(q[1]))
        return jnp.array([[m11, m12], [m12, m22 + 0.0 * m12]])

    def bias(self, q: jax.Array, dq: jax.Array) -> jax.Array:
        """b(q, q̇) [2] (N·m): Coriolis/centrifugal, viscous and gravity torques."""
        s2, c2 = sincos(q[1])
        return jnp.stack(self._bias_terms(q[0], q[1], dq[0], dq[1], s2, c2))

    def dynamics(self, x: jax.Array, u: jax.Array, t: jax.Array | float = 0.0) -> jax.Array:
        """ẋ = (q̇, M(q)⁻¹ (u − b(q, q̇))) [4] (rad/s, rad/s²) for x [4], u [2] (N·m)."""
        return jnp.stack(self._dynamics_components((x[0], x[1], x[2], x[3]), (u[0], u[1])))

    def energy(self, x: jax.Array) -> jax.Array:
        """Total mechanical energy ½ q̇ᵀ M q̇ + V(q) (J); V uses the same gravity convention."""
        p = self.params
        q, dq = x[:2], x[2:]
        kinetic = 0.5 * dq @ self.mass_matrix(q) @ dq
        potential = -p.gravity * (
            (p.M1 * p.S1 + p.M2 * p.L1) * jnp.cos(q[0]) + p.M2 * p.S2 * jnp.cos(q[0] + q[1])
        )
        return kinetic + potential

    # -- kinematics (Appendix B, erratum 4 fixed)
    @property
    def state_box(self) -> tuple[np.ndarray, np.ndarray]:
        """The arm's state box X (lower [4], upper [4]): q ∈ [−5, 5]² rad, q̇ ∈ [−300, 300]² rad/s
        (:data:`ARM_STATE_LOWER`, :data:`ARM_STATE_UPPER`; the paper's box)."""
        return np.array(ARM_STATE_LOWER), np.array(ARM_STATE_UPPER)

    def output(self, x: jax.Array) -> jax.Array:
        """The system's output, the hand state :meth:`end_effector` (X, Y, Ẋ, Ẏ) (m, m/s): the goal
        φ_f is set on it (the protocol's optional ``output`` hook)."""
        return self.end_effector(x)

    def _links(self, q1, q2):
        """(L1 cos q1, L1 sin q1) and (L2 cos(q1 + q2), L2 sin(q1 + q2)): the two links as vectors
        (m), and the cosines and sines they are made of; the one forward kinematics of the arm."""
        p = self.params
        c1, s1 = jnp.cos(q1), jnp.sin(q1)
        c12, s12 = jnp.cos(q1 + q2), jnp.sin(q1 + q2)
        return (p.L1 * c1, p.L1 * s1), (p.L2 * c12, p.L2 * s12), (c1, s1, c12, s12)

    def end_effector(self, x: jax.Array) -> jax.Array:
        """φ(x) = (X, Y, Ẋ, Ẏ) of the hand (m, m/s) for x [4] (or [..., 4])."""
        p = self.params
        q1, q2, dq1, dq2 = x[..., 0], x[..., 1], x[..., 2], x[..., 3]
        (ex, ey), (lx, ly), (c1, s1, c12, s12) = self._links(q1, q2)
        X = ex + lx
        Y = ey + ly
        dX = -p.L1 * dq1 * s1 - p.L2 * (dq1 + dq2) * s12
        dY = p.L1 * dq1 * c1 + p.L2 * (dq1 + dq2) * c12
        return jnp.stack([X, Y, dX, dY], axis=-1)

    def link_positions(self, x: jax.Array) -> jax.Array:
        """The points a figure draws the arm through, [..., 3, 2] (m): shoulder (the origin),
        elbow and hand, for states x [..., 4] (the protocol's optional drawing hook)."""
        (ex, ey), (lx, ly), _ = self._links(x[..., 0], x[..., 1])
        zero = jnp.zeros_like(ex)
        return jnp.stack([jnp.stack([zero, zero], -1), jnp.stack([ex, ey], -1), jnp.stack([ex + lx, ey + ly], -1)], axis=-2)

    def inverse_kinematics(
        self, hand: jax.Array, elbow: Literal["up", "down"] = "down"
    ) -> np.ndarray:
        """Joint state x [4] whose hand state φ(x) equals ``hand`` = (X, Y, Ẋ, Ẏ).

        ``elbow="down"`` takes q2 > 0, ``"up"`` q2 < 0. Raises :class:`UnreachableGoalError`
        when (X, Y) is outside the annulus |L1 − L2| ≤ r ≤ L1 + L2, or at its boundary, where
        the Jacobian is singular and the hand velocity cannot be inverted.
        """
        hand = np.asarray(as_float_array(hand, "hand"))
        check_shape(hand, "hand", (4,))
        if elbow not in ("up", "down"):
            raise InputValueError(f"elbow must be 'up' or 'down', got {elbow!r}")
        p = self.params
        X, Y, dX, dY = hand
        r2 = X * X + Y * Y
        c2 = (r2 - p.L1**2 - p.L2**2) / (2.0 * p.L1 * p.L2)
        if not (-1.0 + 1e-9 < c2 < 1.0 - 1e-9):
            raise UnreachableGoalError(
                f"hand position ({X:.4g}, {Y:.4g}) at distance {np.sqrt(r2):.4g} m is unreachable: "
                f"the arm reaches {abs(p.L1 - p.L2):.4g} m < r < {p.L1 + p.L2:.4g} m"
            )
        q2 = np.arccos(c2) * (1.0 if elbow == "down" else -1.0)
        q1 = np.arctan2(Y, X) - np.arctan2(p.L2 * np.sin(q2), p.L1 + p.L2 * np.cos(q2))
        J = np.array(
            [
                [-p.L1 * np.sin(q1) - p.L2 * np.sin(q1 + q2), -p.L2 * np.sin(q1 + q2)],
                [p.L1 * np.cos(q1) + p.L2 * np.cos(q1 + q2), p.L2 * np.cos(q1 + q2)],
            ]
        )
        dq = np.linalg.solve(J, np.array([dX, dY]))
        return np.array([q1, q2, dq[0], dq[1]])


def libm_trig_dynamics(params: ArmParams, x: jax.Array, u: jax.Array) -> jax.Array:
    """ẋ [4] of the arm written straight from the formulas above with XLA's ``jnp.sin``/``cos``
    (scalar libm calls on CPU) and sin(q1 + q2) evaluated directly: the implementation before
    the vectorisable trigonometry of :mod:`minattention.fastmath`. Kept as an independent
    reference for tests and for the before/after ratio of ``benchmarks/rollout.py``; on a GPU,
    where ``jnp.sin`` is vectorised, it is also a fair alternative."""
    p = params
    q, dq = x[:2], x[2:]
    h = p.M2 * p.L1 * p.S2
    c2, s2, s12 = jnp.cos(q[1]), jnp.sin(q[1]), jnp.sin(q[0] + q[1])
    m11 = p.I1 + p.I2 + 2.0 * h * c2 + p.M2 * p.L1**2
    m12 = p.I2 + h * c2
    (b11, b12), (b21, b22) = p.viscosity
    b1 = (
        -h * (2.0 * dq[0] + dq[1]) * dq[1] * s2 + b11 * dq[0] + b12 * dq[1]
        + p.gravity * ((p.M1 * p.S1 + p.M2 * p.L1) * jnp.sin(q[0]) + p.M2 * p.S2 * s12)
    )
    b2 = h * dq[0] ** 2 * s2 + b22 * dq[1] + b21 * dq[0] + p.gravity * p.M2 * p.S2 * s12
    r1, r2 = u[0] - b1, u[1] - b2
    det = m11 * p.I2 - m12**2
    return jnp.stack([dq[0], dq[1], (p.I2 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det])


class LibmTrigArm(TwoLinkArm):
    """:class:`TwoLinkArm` with :func:`libm_trig_dynamics` and no structure-of-arrays components,
    so :func:`~minattention.rollout` takes the generic vmap-of-scan path (the arm before the fast
    path; a reference for tests and benchmarks)."""

    _dynamics_components = None

    def __hash__(self) -> int:
        return hash(("LibmTrigArm", self.params))

    def __eq__(self, other) -> bool:
        return type(other) is LibmTrigArm and other.params == self.params

    def dynamics(self, x, u, t=0.0):
        return libm_trig_dynamics(self.params, x, u)

