"""The one validator: documented parameter fields, and the checks of every number.

Every parameter the user can set carries its unit, its meaning and its valid range, so that the
config loader, ``cdmtool config show`` and the error messages all read from one place. Values
that are not dataclass fields (a rate, a load, an array of displacements) go through
:func:`check_number` and :func:`check_finite`, so that every message has the same form.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from cdmtool.errors import InputError

_META = "cdmtool"


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """What a parameter means and which values it accepts."""

    unit: str
    doc: str
    minimum: float | None = None
    #: the minimum itself is not allowed (``> minimum`` instead of ``>= minimum``)
    exclusive: bool = False
    maximum: float | None = None
    choices: tuple[str, ...] | None = None
    #: a tuple parameter's required length (``None``: any length ≥ 1)
    length: int | None = None
    #: a tuple parameter may also be empty (``[]``: "not given, derived from other keys")
    empty: bool = False


def param(
    default: Any,
    unit: str,
    doc: str,
    *,
    minimum: float | None = None,
    exclusive: bool = False,
    maximum: float | None = None,
    choices: tuple[str, ...] | None = None,
    length: int | None = None,
    empty: bool = False,
) -> Any:
    """A dataclass field with its unit, meaning and valid range attached."""
    spec = ParamSpec(unit, doc, minimum, exclusive, maximum, choices, length, empty)
    return dataclasses.field(default=default, metadata={_META: spec})


def positive(default: Any, unit: str, doc: str, **kw: Any) -> Any:
    """A parameter that must be finite and > 0."""
    return param(default, unit, doc, minimum=0.0, exclusive=True, **kw)


def spec_of(f: dataclasses.Field) -> ParamSpec | None:
    return f.metadata.get(_META)


def iter_params(obj: Any, prefix: str = "") -> Iterator[tuple[str, Any, ParamSpec | None]]:
    """Every leaf parameter of a (nested) parameter dataclass as (dotted name, value, spec)."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        name = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            yield from iter_params(value, name + ".")
        else:
            yield name, value, spec_of(f)


def _fmt(x: float, unit: str) -> str:
    return f"{x:g} {unit}" if unit else f"{x:g}"


def _check_number(name: str, x: Any, spec: ParamSpec) -> None:
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        raise InputError(f"{name} must be a number (got {x!r})")
    if not math.isfinite(x):
        raise InputError(f"{name} must be finite (got {x})")
    lo, hi = spec.minimum, spec.maximum
    if lo is not None and (x <= lo if spec.exclusive else x < lo):
        op = ">" if spec.exclusive else "≥"
        raise InputError(f"{name} must be {op} {_fmt(lo, spec.unit)} (got {x:g})")
    if hi is not None and x > hi:
        raise InputError(f"{name} must be ≤ {_fmt(hi, spec.unit)} (got {x:g})")


def check_value(name: str, value: Any, spec: ParamSpec | None) -> None:
    """Raise :class:`InputError` naming ``name`` if ``value`` is not allowed by ``spec``."""
    if spec is None:
        return
    if spec.choices is not None:
        if value not in spec.choices:
            raise InputError(f"{name} must be one of {', '.join(spec.choices)} (got {value!r})")
        return
    if isinstance(value, tuple):
        if not value and spec.empty:
            return
        if spec.length is not None and len(value) != spec.length:
            raise InputError(f"{name} must have {spec.length} values (got {len(value)})")
        if not value:
            raise InputError(f"{name} must not be empty")
        for i, x in enumerate(value):
            _check_number(f"{name}[{i}]", x, spec)
        return
    if isinstance(value, (str, bool)):
        return
    _check_number(name, value, spec)


def check_params(obj: Any, prefix: str = "") -> None:
    """Validate every parameter of a (nested) parameter dataclass."""
    for name, value, spec in iter_params(obj, prefix):
        check_value(name, value, spec)


def check_number(name: str, value: Any, unit: str = "", *, minimum: float | None = None,
                 exclusive: bool = False, maximum: float | None = None) -> float:
    """``value`` as a float if it is a finite real number within the bounds, else
    :class:`InputError` naming ``name`` (``exclusive``: the minimum itself is refused)."""
    _check_number(name, value, ParamSpec(unit, "", minimum, exclusive, maximum))
    return float(value)


def check_positive(name: str, value: Any, unit: str = "") -> float:
    """A finite number > 0 (see :func:`check_number`)."""
    return check_number(name, value, unit, minimum=0.0, exclusive=True)


def check_nonnegative(name: str, value: Any, unit: str = "") -> float:
    """A finite number ≥ 0 (see :func:`check_number`)."""
    return check_number(name, value, unit, minimum=0.0)


def check_integer(name: str, value: Any, *, minimum: int | None = None) -> int:
    """An integer (not a bool) ≥ ``minimum``, else :class:`InputError` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise InputError(f"{name} must be an integer (got {value!r})")
    if minimum is not None and value < minimum:
        raise InputError(f"{name} must be an integer ≥ {minimum} (got {value})")
    return int(value)


def check_finite(values: Any, describe: Callable[[tuple[int, ...]], str]) -> np.ndarray:
    """``values`` as a float array whose every element is finite, else :class:`InputError`
    naming the first bad element with ``describe(index)`` (e.g. "displacement of cable 03")."""
    a = np.asarray(values, dtype=float)
    bad = ~np.isfinite(a)
    if bad.any():
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        raise InputError(f"{describe(index)} must be finite (got {a[index]})")
    return a
