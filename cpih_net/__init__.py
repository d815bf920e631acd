"""cpih-net: resilient distributed consensus under state imprecision."""

from cpih_net.errors import (
    CpihError,
    DimensionMismatchError,
    InvalidInputError,
    InvalidRegionError,
    LevelOutOfRangeError,
    NumericalError,
)
from cpih_net.geometry import *  # noqa: F403  (re-exported below through __all__)
from cpih_net.geometry import __all__ as _geometry_all

__version__ = "0.1.0"

__all__ = [
    "CpihError",
    "DimensionMismatchError",
    "InvalidInputError",
    "InvalidRegionError",
    "LevelOutOfRangeError",
    "NumericalError",
    *_geometry_all,
]
