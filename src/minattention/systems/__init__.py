"""Controlled systems: the protocol, linear systems and the two-link arm."""

from ._arm import ArmParams, LibmTrigArm, TwoLinkArm
from ._protocol import (
    Linearization,
    LinearSystem,
    System,
    closed_loop_divergence,
    linearize,
    validate_system,
)

__all__ = [
    "LibmTrigArm",
    "System",
    "LinearSystem",
    "Linearization",
    "linearize",
    "closed_loop_divergence",
    "validate_system",
    "ArmParams",
    "TwoLinkArm",
]
