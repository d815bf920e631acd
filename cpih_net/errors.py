"""The error hierarchy of cpih-net.

Every exception the library raises on purpose derives from :class:`CpihError`.
Each subclass also inherits the built-in exception a caller would expect, so
``except ValueError`` keeps working for code that does not know about cpih-net.
"""

from __future__ import annotations

__all__ = [
    "CpihError",
    "DimensionMismatchError",
    "InvalidInputError",
    "InvalidRegionError",
    "LevelOutOfRangeError",
    "NumericalError",
]


class CpihError(Exception):
    """Base class of every error raised by cpih-net."""


class InvalidInputError(CpihError, ValueError):
    """Input that cannot be used as given (raised at the library's boundaries)."""


class InvalidRegionError(InvalidInputError):
    """A region with non-finite coordinates, a negative size or a malformed shape."""


class DimensionMismatchError(InvalidInputError):
    """Inputs that do not all live in the same dimension."""


class LevelOutOfRangeError(InvalidInputError):
    """A depth level outside the range the region list allows."""


class NumericalError(CpihError, ArithmeticError):
    """A numerical routine (linear program, hull) failed on input it should handle."""
