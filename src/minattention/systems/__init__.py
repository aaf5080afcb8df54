"""Controlled systems: the protocol, linear systems, the two-link arm and a library of others.

Library (each with parameters and units in its docstring, ``output`` and ``state_box``):
:class:`DoubleIntegrator`, :class:`Pendulum`, :class:`CartPole` (mechanical),
:class:`Unicycle`, :class:`PlanarQuadrotor` (vehicles). :data:`LIBRARY` maps the names used by
a configuration's ``[system] name`` to the classes.
"""

from ._arm import ArmParams, LibmTrigArm, TwoLinkArm
from ._base import full_state, scalable_parameters, with_parameters, with_scaled_parameters
from ._mechanical import CartPole, DoubleIntegrator, Pendulum
from ._protocol import (
    Linearization,
    LinearSystem,
    NotTraceableError,
    System,
    closed_loop_divergence,
    linearize,
    validate_system,
    variable_names,
)
from ._scales import output_scale, scaled_terminal_matrix
from ._vehicles import PlanarQuadrotor, Unicycle

#: Configuration names of the library's systems (``[system] name = ...``); "arm" is the paper's.
LIBRARY = {
    "arm": TwoLinkArm,
    "double_integrator": DoubleIntegrator,
    "pendulum": Pendulum,
    "cartpole": CartPole,
    "unicycle": Unicycle,
    "planar_quadrotor": PlanarQuadrotor,
}

__all__ = [
    "LibmTrigArm",
    "System",
    "LinearSystem",
    "Linearization",
    "linearize",
    "closed_loop_divergence",
    "validate_system",
    "variable_names",
    "output_scale",
    "scaled_terminal_matrix",
    "NotTraceableError",
    "ArmParams",
    "TwoLinkArm",
    "DoubleIntegrator",
    "Pendulum",
    "CartPole",
    "Unicycle",
    "PlanarQuadrotor",
    "full_state",
    "with_scaled_parameters",
    "with_parameters",
    "scalable_parameters",
    "LIBRARY",
]
