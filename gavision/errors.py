"""Typed errors raised by gavision for structural misuse.

Every error subclasses :class:`GavisionError` *and* the matching builtin, so
``except ValueError`` keeps working for callers who do not know gavision.
Data-dependent failure (a degenerate sample, too few inliers, no convergence)
is never an exception: it is a per-problem ``success`` flag on the result.
"""

from __future__ import annotations

__all__ = [
    "GavisionError",
    "ShapeError",
    "DTypeError",
    "NonFiniteError",
    "NotUnitError",
    "NotInvertibleError",
    "OptionError",
]


class GavisionError(Exception):
    """Base class of all errors raised by gavision."""


class ShapeError(GavisionError, ValueError):
    """An argument has the wrong shape, or batch shapes do not broadcast."""


class DTypeError(GavisionError, TypeError):
    """An argument has an unsupported dtype or type."""


class NonFiniteError(GavisionError, ValueError):
    """An argument contains NaN or infinity where finite values are required."""


class NotUnitError(GavisionError, ValueError):
    """A unit element (rotor, quaternion, direction) was required and not given."""


class NotInvertibleError(GavisionError, ValueError):
    """An element has no inverse (e.g. a null multivector)."""


class OptionError(GavisionError, ValueError):
    """An option is unknown or has an invalid value."""
