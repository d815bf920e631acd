"""Registries of named classes whose dataclass fields are their parameters.

The update rules (:mod:`cpih_net.sim.rules`) and the Byzantine strategies
(:mod:`cpih_net.sim.adversaries`) are frozen dataclasses: a class is one rule or strategy, its
fields are the parameters a scenario may give it. A class registers itself under its name when
it is defined (``class WmsrRule(Rule, name="wmsr")``), so the scenario loader, the command line
help and the campaigns read the names and the parameters from one place.

Examples
--------
>>> from dataclasses import dataclass
>>> shapes: Registry[object] = Registry("shape")
>>> @dataclass(frozen=True)
... class Square:
...     side: float = 1.0
>>> shapes.add("square", Square)
>>> shapes["square"](side=2.0)
Square(side=2.0)
>>> shapes.check("square", {"side": "wide"}, "shape.params")
Traceback (most recent call last):
...
cpih_net.errors.InvalidInputError: shape.params.side: must be a number, got 'wide'
>>> shapes.check("circle", {}, "shape.name")
Traceback (most recent call last):
...
cpih_net.errors.InvalidInputError: shape.name: unknown shape 'circle' (choose from 'square')
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import numpy as np

from cpih_net.errors import InvalidInputError

__all__ = ["Entry", "Parameter", "Registry", "check_value", "describe_type"]

T = TypeVar("T")


@dataclass(frozen=True)
class Parameter:
    """One parameter of a registered class: a dataclass field taken by its constructor.

    Attributes
    ----------
    name : str
    annotation : object
        The field's type (resolved).
    default : object
        The default value (``dataclasses.MISSING`` when the parameter is required).
    """

    name: str
    annotation: Any
    default: Any

    @property
    def required(self) -> bool:
        """Whether the parameter has no default."""
        return self.default is dataclasses.MISSING

    def describe(self) -> str:
        """``name: type = default`` on one line."""
        text = f"{self.name}: {describe_type(self.annotation)}"
        if not self.required:
            text += f" = {self.default!r}"
        return text


@dataclass(frozen=True)
class Entry(Generic[T]):
    """A registered name: a class and the parameters fixed for this name (its *preset*).

    Calling the entry builds an instance: ``entry(**params)`` is ``cls(**preset, **params)``.
    """

    name: str
    cls: type[T]
    preset: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def __call__(self, **params: Any) -> T:
        return self.cls(**self.preset, **params)

    @property
    def parameters(self) -> dict[str, Parameter]:
        """The parameters a user may give, by name (the preset ones excluded).

        A field's ``metadata["annotation"]`` overrides its type here (a ``Literal`` of the
        accepted names for a field typed ``str``, say).
        """
        if not dataclasses.is_dataclass(self.cls):
            return {}
        hints = typing.get_type_hints(self.cls)
        out = {}
        for f in dataclasses.fields(self.cls):
            if f.init and not f.name.startswith("_") and f.name not in self.preset:
                default = f.default
                if f.default_factory is not dataclasses.MISSING:
                    default = f.default_factory()
                tp = f.metadata.get("annotation", hints.get(f.name, Any))
                out[f.name] = Parameter(f.name, tp, default)
        return out

    @property
    def summary(self) -> str:
        """The first line of the class's docstring."""
        doc = (self.cls.__doc__ or "").strip()
        return doc.splitlines()[0].strip() if doc else ""


class Registry(Mapping[str, Entry[T]]):
    """Names to :class:`Entry`, in the order they were added.

    Parameters
    ----------
    kind : str
        What the names name (``"update rule"``, ``"strategy"``), for error messages.
    """

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._entries: dict[str, Entry[T]] = {}

    def add(self, name: str, cls: type[T], preset: Mapping[str, Any] | None = None) -> None:
        """Register ``cls`` under ``name`` (with ``preset`` parameters fixed)."""
        if not name or not name.isidentifier():
            raise TypeError(f"a {self.kind} name must be an identifier, got {name!r}")
        if name in self._entries and self._entries[name].cls is not cls:
            raise TypeError(f"{self.kind} {name!r} is registered twice "
                            f"({self._entries[name].cls.__qualname__} and {cls.__qualname__})")
        self._entries[name] = Entry(name, cls, dict(preset or {}))

    def __getitem__(self, name: str) -> Entry[T]:
        return self._entries[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}, {list(self._entries)})"

    def choices(self) -> str:
        """The names, quoted, comma-separated."""
        return ", ".join(map(repr, self._entries))

    def entry(self, name: str, where: str) -> Entry[T]:
        """The entry of ``name``, or an :class:`InvalidInputError` naming ``where`` and listing
        the names accepted."""
        try:
            return self._entries[name]
        except (KeyError, TypeError):
            raise InvalidInputError(
                f"{where}: unknown {self.kind} {name!r} (choose from {self.choices()})") from None

    def check(self, name: str, params: Mapping[str, Any], where: str) -> Entry[T]:
        """Check that ``name`` is registered and ``params`` are parameters of it, of the
        right types; ``where`` prefixes the message (``where.key`` for a parameter)."""
        entry = self.entry(name, where)
        accepted = entry.parameters
        for key, value in params.items():
            param = accepted.get(key)
            if param is None:
                takes = ", ".join(accepted) if accepted else "no parameters"
                raise InvalidInputError(
                    f"{where}.{key}: {self.kind} {name!r} takes no parameter {key!r} "
                    f"(it takes {takes})")
            check_value(value, param.annotation, f"{where}.{key}")
        return entry

    def help(self, *, indent: str = "  ") -> str:
        """One line per name: the name, its parameters and its docstring summary."""
        lines = []
        for name, entry in self._entries.items():
            params = ", ".join(p.describe() for p in entry.parameters.values())
            lines.append(f"{indent}{name}({params})")
            if entry.summary:
                lines.append(f"{indent}    {entry.summary}")
        return "\n".join(lines)


# --------------------------------------------------------------------------- parameter types


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(
        value, bool | np.bool_)


def describe_type(tp: Any) -> str:
    """A short reader's name of a parameter type.

    Examples
    --------
    >>> describe_type(int | None), describe_type(tuple[float, ...])
    ('integer or none', 'array of numbers')
    """
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(describe_type(a) for a in typing.get_args(tp))
    if origin is typing.Literal:
        return " or ".join(map(repr, typing.get_args(tp)))
    if tp is type(None):
        return "none"
    simple = {bool: "true or false", int: "integer", float: "number", str: "string"}
    if tp in simple:
        return simple[tp]
    if origin in (tuple, list, Sequence) or tp in (tuple, list):
        args = [a for a in typing.get_args(tp) if a is not Ellipsis]
        return f"array of {describe_type(args[0]) if args else 'values'}".replace(
            "of number", "of numbers").replace("of string", "of strings").replace(
            "of integer", "of integers")
    if origin in (Mapping, dict) or tp in (Mapping, dict):
        return "table"
    return "value"


def check_value(value: Any, tp: Any, where: str) -> None:
    """Check ``value`` (parsed TOML or JSON) against the parameter type ``tp``.

    Understood: ``bool``, ``int``, ``float``, ``str``, ``None``, ``Literal``, unions, ``tuple``
    / ``Sequence`` of those, ``Mapping``; any other type accepts every value (the constructor
    checks it).

    Raises
    ------
    InvalidInputError
        ``where: must be ..., got ...``.
    """
    if not _matches(value, tp):
        raise InvalidInputError(f"{where}: must be {_article(describe_type(tp))}, got {value!r}")


def _article(text: str) -> str:
    if text.startswith(("integer", "array")):
        return f"an {text}"
    if text.startswith(("number", "string", "table", "value")):
        return f"a {text}"
    return text


def _matches(value: Any, tp: Any) -> bool:
    origin = typing.get_origin(tp)
    if tp is Any or tp is object:
        return True
    if origin in (typing.Union, types.UnionType):
        return any(_matches(value, a) for a in typing.get_args(tp))
    if origin is typing.Literal:
        return any(value == a and type(value) is type(a) for a in typing.get_args(tp))
    if tp is type(None):
        return value is None
    if tp is bool:
        return isinstance(value, bool | np.bool_)
    if tp is int:
        return isinstance(value, int | np.integer) and not isinstance(value, bool)
    if tp is float:
        return _is_number(value) and math.isfinite(float(value))
    if tp is str:
        return isinstance(value, str)
    if origin in (tuple, list, Sequence) or tp in (tuple, list):
        if isinstance(value, str | bytes | Mapping):
            return False
        if isinstance(value, np.ndarray):
            value = value.tolist()
        if not isinstance(value, Sequence):
            return False
        args = [a for a in typing.get_args(tp) if a is not Ellipsis]
        return not args or all(_matches(v, args[0]) for v in value)
    if origin in (Mapping, dict) or tp in (Mapping, dict):
        return isinstance(value, Mapping)
    return True
