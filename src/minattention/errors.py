"""Errors raised by minattention.

Three tiers, following diffrax:

* bad *structure* (shapes, dtypes, types, unknown names) raises at once, before any
  tracing, with the offending value and the fix in the message;
* bad *runtime values* (NaN in a trial law, particles leaving the box) are handled inside
  the compiled code and reported in a result field;
* a failed solve is reported in ``Solution.converged`` / ``Solution.status`` and raised as
  :class:`SolveError` only when the caller asks for it (``throw=True``).
"""

from __future__ import annotations

__all__ = [
    "MinAttentionError",
    "ShapeError",
    "InputValueError",
    "ConfigError",
    "SolveError",
    "UnreachableGoalError",
]


class MinAttentionError(Exception):
    """Base class of every error minattention raises on purpose."""


class ShapeError(MinAttentionError, ValueError):
    """An array has the wrong shape, rank or dtype."""


class InputValueError(MinAttentionError, ValueError):
    """An input has a value outside what is accepted (NaN, not positive-definite, ...)."""


class ConfigError(MinAttentionError, ValueError):
    """An experiment configuration (TOML) is malformed: unknown/missing keys, wrong types."""


class UnreachableGoalError(InputValueError):
    """An end-effector goal lies outside the workspace of the arm."""


class SolveError(MinAttentionError, RuntimeError):
    """A solve failed and the caller asked for failures to be raised."""
