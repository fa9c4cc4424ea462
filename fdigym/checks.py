"""The checks of numbers and JSON at every boundary (env kwargs and reset options, fault dicts,
suite and results files, the command line): one validator per kind of number, each raising
``ValueError`` with the name, the bad value and what is allowed.

A boolean is never a number here (``True`` is not 1.0), a number is a scalar (``[[5]]`` is
not 5), NaN and infinities are refused wherever a finite value is meant, and an integer must
be integral (``1.5`` is not a seed).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np

#: Nesting depth allowed in JSON read from files (deeper: refused, never a RecursionError).
JSON_MAX_DEPTH = 64
#: Characters of an error message kept in results (a longer one is cut, saying by how much).
MAX_ERROR_CHARS = 2000


def shorten(text: str, limit: int = MAX_ERROR_CHARS) -> str:
    """``text`` cut to ``limit`` characters, saying how many were left out (a hostile value
    quoted in an error stays readable)."""
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... ({len(text) - limit} more characters)"


def _is_real(value: object) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_)
    )


def real(
    name: str,
    value: object,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
) -> float:
    """``value`` as a finite float in ``[low, high]`` (``(low, high]`` with ``low_open``)."""
    bounds = _bounds_text(low, high, low_open)
    if not _is_real(value) or not math.isfinite(float(value)):
        raise ValueError(f"{name}={value!r} must be a finite number{bounds}")
    x = float(value)
    if low is not None and (x <= low if low_open else x < low):
        raise ValueError(f"{name}={value!r} must be a finite number{bounds}")
    if high is not None and x > high:
        raise ValueError(f"{name}={value!r} must be a finite number{bounds}")
    return x


def _bounds_text(low: float | None, high: float | None, low_open: bool) -> str:
    if low is not None and high is not None:
        return f" in {'(' if low_open else '['}{low:g}, {high:g}]"
    if low is not None:
        return f" {'>' if low_open else '>='} {low:g}"
    if high is not None:
        return f" <= {high:g}"
    return ""


def positive_seconds(name: str, value: object) -> float:
    """A duration: a finite number of seconds > 0."""
    if not _is_real(value) or not math.isfinite(float(value)) or float(value) <= 0:
        raise ValueError(f"{name}={value!r} must be a positive, finite number of seconds")
    return float(value)


def integer(name: str, value: object, *, low: int | None = None) -> int:
    """An integral number (an int, or a float with an integral value) ``>= low``."""
    ok = _is_real(value) and math.isfinite(float(value)) and float(value) == int(value)
    if not ok or (low is not None and int(value) < low):
        allowed = "an integer" + (f" >= {low}" if low is not None else "")
        raise ValueError(f"{name}={value!r} must be {allowed}")
    return int(value)


def parse_json(text: str, source: str) -> Any:
    """JSON text as Python values; invalid JSON, a duplicate key, NaN or Infinity, or nesting
    deeper than :data:`JSON_MAX_DEPTH` raise ``ValueError`` naming ``source``."""

    def unique(pairs: list[tuple[str, Any]]) -> dict:
        keys = [k for k, _ in pairs]
        duplicated = sorted({k for k in keys if keys.count(k) > 1})
        if duplicated:
            raise ValueError(f"{source}: duplicate key(s) {duplicated} in one JSON object")
        return dict(pairs)

    def constant(word: str) -> float:
        raise ValueError(f"{source}: {word} is not a JSON number (use a finite value)")

    too_deep = f"{source}: JSON nested deeper than {JSON_MAX_DEPTH} levels"
    try:
        data = json.loads(text, object_pairs_hook=unique, parse_constant=constant)
    except json.JSONDecodeError as err:
        raise ValueError(f"{source}: not valid JSON ({err})") from None
    except RecursionError:  # the decoder's own limit, far deeper than ours
        raise ValueError(too_deep) from None
    if _depth(data) > JSON_MAX_DEPTH:
        raise ValueError(too_deep)
    return data


_CONTAINERS = {dict, list}


def _depth(value: Any) -> int:
    """The deepest nesting of lists and objects in decoded JSON (a walk with a stack: no
    recursion; a list of numbers or strings costs one pass over it)."""
    deepest, stack = 0, [(value, 1)]
    while stack:
        item, depth = stack.pop()
        if not isinstance(item, (dict, list)):
            continue
        deepest = max(deepest, depth)
        children = item.values() if isinstance(item, dict) else item
        if _CONTAINERS & set(map(type, children)):  # one C-level pass over plain columns
            stack += [(c, depth + 1) for c in children if isinstance(c, (dict, list))]
    return deepest


class Range(NamedTuple):
    """The values a numeric setting may take: ``[low, high]`` (``(low, high]`` with
    ``low_open``); None: unbounded on that side."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False


def numeric_fields(settings: object, ranges: Mapping[str, Range] | None = None) -> None:
    """Check every ``int`` and ``float`` field of a dataclass of settings (annotated as
    ``int``, ``float``, ``float | None`` or ``int | None``) with :func:`integer` and
    :func:`real`, inside its ``ranges`` entry where it has one: ``clip_range="big"``,
    ``clip_range=-0.2`` or ``epochs=True`` is refused by name, before it reaches a trainer's
    own assertions."""
    ranges = ranges or {}
    for f in dataclasses.fields(settings):  # type: ignore[arg-type]
        kind = str(f.type).replace(" ", "")
        value = getattr(settings, f.name)
        if value is None and kind.endswith("|None"):
            continue
        allowed = ranges.get(f.name, Range())
        if kind.removesuffix("|None") == "int":
            low = None if allowed.low is None else math.ceil(allowed.low + allowed.low_open)
            integer(f.name, value, low=low)
            if allowed.high is not None and int(value) > allowed.high:
                raise ValueError(f"{f.name}={value!r} must be an integer <= {allowed.high:g}")
        elif kind.removesuffix("|None") == "float":
            real(f.name, value, low=allowed.low, high=allowed.high, low_open=allowed.low_open)
