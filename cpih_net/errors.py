"""The error hierarchy of cpih-net.

Every exception the library raises on purpose derives from :class:`CpihError`.
Each subclass also inherits the built-in exception a caller would expect, so
``except ValueError`` keeps working for code that does not know about cpih-net.
"""

from __future__ import annotations

__all__ = [
    "CpihError",
    "DimensionMismatchError",
    "ExecutorError",
    "InvalidInputError",
    "InvalidRegionError",
    "InventoryError",
    "LevelOutOfRangeError",
    "NumericalError",
    "PluginError",
    "ProtocolError",
    "ScenarioError",
]


class CpihError(Exception):
    """Base class of every error raised by cpih-net."""


class ExecutorError(CpihError, RuntimeError):
    """The runs could not be executed: the cluster cannot be reached or its workers cannot run them.

    A run that fails by itself is not this error: it is recorded with the run's results.
    """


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


class ProtocolError(CpihError, ValueError):
    """A wire message that breaks the protocol; receivers count it by :attr:`reason` and drop it.

    Parameters
    ----------
    reason : str
        A short, stable, machine-readable label (for example ``"version"`` or ``"signature"``)
        under which receivers count rejections; :mod:`cpih_net.wire.messages` lists them.
    detail : str
        A human-readable explanation of what exactly was wrong.
    """

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail

    def __reduce__(self) -> tuple[type[ProtocolError], tuple[str, str]]:
        return (type(self), (self.reason, self.detail))


class InventoryError(InvalidInputError):
    """A deployment inventory that cannot be used; the message names the field."""


class ScenarioError(InvalidInputError):
    """A scenario that cannot be run: an unknown field, a wrong type or an invalid value.

    The message starts with the dotted name of the offending field (``rule.alpha: ...``).
    """


class PluginError(ScenarioError):
    """A Byzantine strategy (built in or a plug-in by dotted path) that failed: it could not be
    imported or built, raised while the run went on, or returned something other than one
    vector of ``dim`` finite numbers per receiver.

    A run whose adversary did not run as configured cannot be judged (exit code 2). The
    message starts with ``adversary.strategy:`` and is one line.
    """
