"""Config checks, written one way for every config dataclass.

Each frozen config calls :func:`validate` from its ``__post_init__`` with a
table of rules, one per field that has a range::

    RULES = {"payload_mass": POSITIVE, "restitution_payload": between(0, 1, open=True)}

    def __post_init__(self):
        validate(self, RULES)

:func:`validate` first checks every field's value against its annotation (an
``int`` field takes an integer, a ``float`` field a finite number, a tuple
field that many such numbers, ``bool`` true or false, ``str`` text), then the
rules.  A failure is a ``ValueError`` that names the field and its value:
``payload_mass=inf must be a finite number``, ``num_envs='four' must be an
integer``.  Rules across fields (``h_min <= h0 <= h_max``) use :func:`require`.

Types are checked here and not only where TOML and flags are parsed, so a
config built in a notebook (``SceneConfig(payload_mass=float("inf"))``) is
refused the same way; without this, ``inf`` ended every step in
``event/nan`` and training exited 0.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import typing
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

_BOOLS = (bool, np.bool_)  # a bool is an int to Python, never to a config

Rule = tuple[Callable[[Any], bool], str]
"""A predicate on a field's value and what the value must be when it fails."""

POSITIVE: Rule = (lambda v: v > 0, "must be positive")
NON_NEGATIVE: Rule = (lambda v: v >= 0, "must be >= 0")


def at_least(n) -> Rule:
    return (lambda v: v >= n, f"must be at least {n}")


def between(lo, hi, *, open: bool = False) -> Rule:  # noqa: A002 - reads as prose
    """``[lo, hi]``, or ``(lo, hi)`` with ``open=True``."""
    if open:
        return (lambda v: lo < v < hi, f"must lie in ({lo}, {hi})")
    return (lambda v: lo <= v <= hi, f"must lie in [{lo}, {hi}]")


def one_of(options) -> Rule:
    options = tuple(options)
    return (lambda v: v in options, f"must be one of {', '.join(map(str, options))}")


def each(rule: Rule) -> Rule:
    """The rule for every entry of a tuple field."""
    ok, why = rule
    return (
        lambda v: all(ok(x) for x in v),
        f"needs every entry to be {why.removeprefix('must be ')}",
    )


def ordered_pair() -> Rule:
    return (lambda v: v[0] <= v[1], "needs low <= high")


def require(ok: bool, name: str, value: Any, why: str) -> None:
    """A ``ValueError`` naming ``name`` and ``value`` unless ``ok``."""
    if not ok:
        raise ValueError(f"{name}={value!r} {why}")


def fits(typ, value) -> bool:
    """Whether ``value`` is of the annotation ``typ`` (others: not checked)."""
    if typ is bool:
        return isinstance(value, _BOOLS)
    if typ is int:
        return isinstance(value, numbers.Integral) and not isinstance(value, _BOOLS)
    if typ is float:
        return (
            isinstance(value, numbers.Real)
            and not isinstance(value, _BOOLS)
            and math.isfinite(value)
        )
    if typ is str:
        return isinstance(value, str)
    if typing.get_origin(typ) is tuple:
        if not isinstance(value, list | tuple):
            return False
        args = typing.get_args(typ)
        kinds = [args[0]] * len(value) if Ellipsis in args else list(args)
        return len(kinds) == len(value) and all(map(fits, kinds, value))
    return True


def describe(typ) -> str:
    """What a value of annotation ``typ`` is, in words."""
    words = {int: "an integer", float: "a finite number", bool: "true or false", str: "text"}
    if typ in words:
        return words[typ]
    if typing.get_origin(typ) is tuple:
        args = typing.get_args(typ)
        kind = {int: "integers", float: "finite numbers"}.get(args[0], str(args[0]))
        if Ellipsis in args:
            return f"a list of {kind}"
        return f"a list of {len(args)} {kind}"
    return str(typ)


def check_type(name: str, typ, value) -> None:
    """A ``ValueError`` naming the field whose value is not of its annotated type."""
    if not fits(typ, value):
        raise ValueError(f"{name}={value!r} must be {describe(typ)}")


def validate(obj, rules: Mapping[str, Rule] | None = None) -> None:
    """Checks every field of dataclass ``obj`` against its type, then ``rules``."""
    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        typ, value = hints[f.name], getattr(obj, f.name)
        if dataclasses.is_dataclass(typ):
            require(isinstance(value, typ), f.name, value, f"must be a {typ.__name__}")
        else:
            check_type(f.name, typ, value)
    for name, (ok, why) in (rules or {}).items():
        value = getattr(obj, name)
        require(bool(ok(value)), name, value, why)
