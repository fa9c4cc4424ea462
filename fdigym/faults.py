"""Fault signal models of the paper's Sec. 4, as validated value objects and batched schedules.

A fault is one dict, the same everywhere (env options, suites, datasets)::

    {"component": "A8", "shape": "ramp", "magnitude": -0.05, "onset": 1.0, "ramp_time": 1.0}

Times are in seconds, values in per-unit deviation from the trim. Actuator faults act on the
actuator output, ``u = u_d + a(t)`` (4.1); sensor faults on the reading, ``y = y_d + s(t)``
(4.2). Additive shapes (``bias``, ``ramp``, ``sine``, ``drift``) add a signal; ``stuck`` and
``dead`` replace the true value (``stuck`` holds it at ``value``, by default the true value at
onset; ``dead`` reads absolute zero, -1.0 in deviation units).

This module is plant-agnostic: the plant says which component names exist and in which order
its channels lie. :class:`FaultSchedule` compiles the faults of many engines into the flat arrays
that the compiled engine kernel reads; :func:`apply_faults3` is the one evaluation of the
shapes, used by that kernel and by :meth:`Fault.apply`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from fdigym._jit import compiled
from fdigym.checks import real

#: Parameters each shape requires (beyond ``component``, ``shape`` and ``onset``).
SHAPE_PARAMETERS: dict[str, tuple[str, ...]] = {
    "bias": ("magnitude",),
    "ramp": ("magnitude", "ramp_time"),
    "sine": ("magnitude", "period"),
    "stuck": (),
    "dead": (),
    "drift": ("rate",),
}
#: Optional parameters per shape.
SHAPE_OPTIONAL: dict[str, tuple[str, ...]] = {"stuck": ("value",)}
SHAPES: tuple[str, ...] = tuple(SHAPE_PARAMETERS)

#: The value a dead component reads: absolute zero, in per-unit deviation from the trim.
DEAD_VALUE = -1.0

_SHAPE_CODE = {name: code for code, name in enumerate(SHAPES)}


#: Bounds of each numeric fault parameter (per unit, seconds, per unit per second): inside
#: them every signal the shapes produce is finite, so the readings stay inside their range.
PARAMETER_BOUNDS: dict[str, tuple[float, float]] = {
    "onset": (0.0, 1e9),
    "magnitude": (-10.0, 10.0),
    "value": (-10.0, 10.0),
    "rate": (-100.0, 100.0),
    "ramp_time": (1e-6, 1e9),
    "period": (1e-3, 1e9),
}


#: Why a fault of size zero is refused, wherever faults are given (one message).
ZERO_SIZE = "a zero-size fault is no fault"
#: The parameters that set a fault's size (zero: no fault).
SIZE_PARAMETERS = ("magnitude", "rate")


def _number(d: Mapping, key: str) -> float:
    low, high = PARAMETER_BOUNDS[key]
    return real(f"fault {key}", d[key], low=low, high=high)


@dataclass(frozen=True)
class Fault:
    """One fault of one component, built from the fault dict of docs/DESIGN.md.

    Parameters
    ----------
    component : str
        Name of the faulty actuator or sensor.
    shape : str
        One of ``bias, ramp, sine, stuck, dead, drift``.
    onset : float
        Time in seconds at which the fault starts (``t >= onset`` is active).
    magnitude, ramp_time, period, value, rate : float or None
        Shape parameters (see :data:`SHAPE_PARAMETERS`); ``None`` where the shape has none.
    """

    component: str
    shape: str
    onset: float
    magnitude: float | None = None
    ramp_time: float | None = None
    period: float | None = None
    value: float | None = None
    rate: float | None = None

    @classmethod
    def from_dict(cls, d: Mapping, components: Sequence[str]) -> Fault:
        """Validate a fault dict against the plant's ``components`` and build the fault.

        Raises
        ------
        ValueError
            For a non-mapping, an unknown key, component or shape, a missing or non-numeric
            parameter, a negative onset or a non-positive ramp time or period. The message
            names the bad value and what is allowed.
        """
        if not isinstance(d, Mapping):
            raise ValueError(f"a fault must be a dict, got {d!r}")
        for key in ("component", "shape", "onset"):
            if key not in d:
                raise ValueError(f"fault {dict(d)!r} is missing {key!r}")
        component, shape = d["component"], d["shape"]
        if not isinstance(component, str) or component not in components:
            raise ValueError(f"fault component {component!r} is not one of {list(components)}")
        if not isinstance(shape, str) or shape not in SHAPE_PARAMETERS:
            raise ValueError(f"fault shape {shape!r} is not one of {list(SHAPES)}")
        required = SHAPE_PARAMETERS[shape]
        allowed = {"component", "shape", "onset", *required, *SHAPE_OPTIONAL.get(shape, ())}
        unknown = sorted(set(d) - allowed)
        if unknown:
            raise ValueError(
                f"fault key(s) {unknown} not allowed for shape {shape!r}; "
                f"allowed: {sorted(allowed)}"
            )
        missing = [key for key in required if key not in d]
        if missing:
            raise ValueError(f"fault shape {shape!r} needs {missing}, got {dict(d)!r}")
        onset = _number(d, "onset")
        params = {
            key: _number(d, key) for key in (*required, *SHAPE_OPTIONAL.get(shape, ())) if key in d
        }
        for key in SIZE_PARAMETERS:
            if params.get(key) == 0.0:
                raise ValueError(f"fault {key}={d[key]!r} of shape {shape!r}: {ZERO_SIZE}")
        return cls(component=str(component), shape=str(shape), onset=onset, **params)

    def to_dict(self) -> dict:
        """The fault dict this fault was built from (only the keys its shape uses)."""
        d = {"component": self.component, "shape": self.shape, "onset": self.onset}
        for key in (*SHAPE_PARAMETERS[self.shape], *SHAPE_OPTIONAL.get(self.shape, ())):
            if getattr(self, key) is not None:
                d[key] = getattr(self, key)
        return d

    def apply(self, t: np.ndarray, true_value: np.ndarray) -> np.ndarray:
        """The faulty value of the component at times ``t`` given its true values there.

        For ``stuck`` without ``value``, the held value is the true value at the earliest
        ``t >= onset``.
        """
        t = np.asarray(t, dtype=float)
        true_value = np.broadcast_to(np.asarray(true_value, dtype=float), t.shape).ravel()
        one = FaultSchedule(1, [self.component])
        one.set([0], [[self]])
        if self.shape == "stuck" and self.value is None:
            on = np.flatnonzero(t.ravel() >= self.onset)
            if on.size:
                one.values[:, :, F_HELD] = true_value[on[np.argmin(t.ravel()[on])]]
        # One engine's fault at every time: its slot repeated, one row per time.
        schedule = FaultSchedule(t.size, [self.component])
        schedule.codes = np.repeat(one.codes, t.size, axis=0)
        schedule.values = np.repeat(one.values, t.size, axis=0)
        return schedule.apply(t.ravel(), true_value.reshape(-1, 1)).reshape(t.shape)


def parse_faults(faults: object, components: Sequence[str]) -> list[Fault]:
    """Validate a list of fault dicts (``[]`` is fault-free) into :class:`Fault` objects:
    each component at most once (two faults on one component are one faulty component, so a
    list naming it twice is refused rather than scored as a pair)."""
    if isinstance(faults, (str, bytes, Mapping)) or not isinstance(faults, Iterable):
        raise ValueError(f"faults must be a list of fault dicts, got {faults!r}")
    parsed = [f if isinstance(f, Fault) else Fault.from_dict(f, components) for f in faults]
    named = [f.component for f in parsed]
    twice = sorted({c for c in named if named.count(c) > 1})
    if twice:
        raise ValueError(
            f"faults name {twice} more than once: two faults on one component are one faulty "
            "component; give each component at most one fault"
        )
    return parsed


#: Integer fields of a fault slot (:attr:`FaultSchedule.codes`).
F_SHAPE, F_CHANNEL = 0, 1
#: Float fields of a fault slot (:attr:`FaultSchedule.values`).
F_ONSET, F_MAGNITUDE, F_RAMP, F_PERIOD, F_RATE, F_VALUE, F_HELD = range(7)
N_FAULT_FLOAT = 7
BIAS, RAMP, SINE, STUCK, DEAD, DRIFT = (_SHAPE_CODE[s] for s in SHAPES)


@compiled(inline="always")
def apply_faults3(codes, values, i, t, first, v0, v1, v2):
    """Faulty values of channels ``first .. first + 2`` of engine ``i`` at time ``t`` given
    their true values: additive faults sum, and a replacing fault (stuck, dead) overrides the
    channel (additive faults included). A stuck fault without ``value`` holds the true value
    of its first evaluation at or after onset (stored in the slot's ``F_HELD``)."""
    add0 = add1 = add2 = 0.0
    held0 = held1 = held2 = math.nan  # NaN: the channel is not replaced
    for k in range(codes.shape[1]):
        shape = codes[i, k, F_SHAPE]
        ch = codes[i, k, F_CHANNEL] - first
        if shape < 0 or ch < 0 or ch > 2:
            continue
        tau = t - values[i, k, F_ONSET]
        if tau < 0.0:
            continue
        if shape == STUCK or shape == DEAD:
            held = values[i, k, F_HELD]
            if math.isnan(held):
                held = v0 if ch == 0 else v1 if ch == 1 else v2
                values[i, k, F_HELD] = held
            if ch == 0:
                held0 = held
            elif ch == 1:
                held1 = held
            else:
                held2 = held
            continue
        if shape == BIAS:
            s = values[i, k, F_MAGNITUDE]
        elif shape == RAMP:
            s = values[i, k, F_MAGNITUDE] * min(tau / values[i, k, F_RAMP], 1.0)
        elif shape == SINE:
            s = values[i, k, F_MAGNITUDE] * math.sin(2.0 * math.pi * tau / values[i, k, F_PERIOD])
        else:
            s = values[i, k, F_RATE] * tau
        if ch == 0:
            add0 += s
        elif ch == 1:
            add1 += s
        else:
            add2 += s
    return (
        v0 + add0 if math.isnan(held0) else held0,
        v1 + add1 if math.isnan(held1) else held1,
        v2 + add2 if math.isnan(held2) else held2,
    )


@compiled(allocates=True)
def _apply_rows(codes, values, t, true_values, out):
    n, m = true_values.shape
    for i in range(n):
        for first in range(0, m, 3):
            v = [true_values[i, j] if j < m else 0.0 for j in range(first, first + 3)]
            a = apply_faults3(codes, values, i, t[i], first, v[0], v[1], v[2])
            for j in range(first, min(first + 3, m)):
                out[i, j] = a[j - first]


class FaultSchedule:
    """The faults of a batch of engines, in fixed slots, in the compiled kernel's layout.

    Each engine has ``slots`` fault slots (grown when an engine gets more faults), so that
    resetting some engines rewrites their rows only. A slot is one row of :attr:`codes`
    (``int64 (n, slots, 2)``: shape code, or -1 for an empty slot, and channel index) and of
    :attr:`values` (``float64 (n, slots, 7)``: onset, magnitude, ramp time, period, rate,
    stuck value and held value). :func:`apply_faults3` evaluates them inside the engine
    kernel; :meth:`apply` does so for arrays of true values.

    Parameters
    ----------
    n_engines : int
        Number of engines in the batch.
    channels : sequence of str
        The component names of the channels, in order. Faults on other components are
        ignored.
    """

    def __init__(self, n_engines: int, channels: Sequence[str], slots: int = 1):
        self.n_engines = int(n_engines)
        self.channels = tuple(channels)
        self._index = {name: k for k, name in enumerate(self.channels)}
        self.codes = np.full((self.n_engines, 0, 2), -1, dtype=np.int64)
        self.values = np.zeros((self.n_engines, 0, N_FAULT_FLOAT))
        self._allocate(max(int(slots), 1))

    @property
    def slots(self) -> int:
        """Fault slots per engine."""
        return self.codes.shape[1]

    def _allocate(self, slots: int) -> None:
        codes = np.full((self.n_engines, slots, 2), -1, dtype=np.int64)
        values = np.zeros((self.n_engines, slots, N_FAULT_FLOAT))
        values[:, :, F_ONSET] = np.inf
        values[:, :, [F_RAMP, F_PERIOD]] = 1.0
        values[:, :, [F_VALUE, F_HELD]] = np.nan
        old = self.codes.shape[1]
        codes[:, :old], values[:, :old] = self.codes, self.values
        self.codes, self.values = codes, values

    def set(self, engines: Sequence[int] | np.ndarray, faults: Sequence[Sequence[Fault]]) -> None:
        """Give engine ``engines[k]`` the faults ``faults[k]`` (replacing its old ones)."""
        engines = np.asarray(engines, dtype=np.intp).reshape(-1)
        if len(engines) != len(faults):
            raise ValueError(f"{len(engines)} engines but {len(faults)} fault lists")
        mine = [[f for f in fs if f.component in self._index] for fs in faults]
        widest = max((len(fs) for fs in mine), default=0)
        if widest > self.slots:
            self._allocate(widest)
        self.codes[engines] = -1
        self.values[engines, :, F_ONSET] = np.inf
        for i, fs in zip(engines, mine, strict=True):
            for k, f in enumerate(fs):
                self.codes[i, k] = (_SHAPE_CODE[f.shape], self._index[f.component])
                self.values[i, k, :F_HELD] = (
                    f.onset,
                    f.magnitude or 0.0,
                    f.ramp_time or 1.0,
                    f.period or 1.0,
                    f.rate or 0.0,
                    np.nan if f.value is None else f.value,
                )
        self.restart(engines)

    def restart(self, engines: Sequence[int] | np.ndarray | None = None) -> None:
        """Forget held stuck values of ``engines`` (all by default), as at episode start."""
        rows = slice(None) if engines is None else np.asarray(engines, dtype=np.intp)
        held = self.values[rows, :, F_VALUE].copy()
        held[self.codes[rows, :, F_SHAPE] == DEAD] = DEAD_VALUE
        self.values[rows, :, F_HELD] = held

    def active(self, t: np.ndarray) -> np.ndarray:
        """Boolean ``(n_engines, n_channels)``: which channels have a fault active at ``t``."""
        out = np.zeros((self.n_engines, len(self.channels)), dtype=bool)
        on = (self.codes[:, :, F_SHAPE] >= 0) & (
            np.asarray(t, dtype=float)[:, None] >= self.values[:, :, F_ONSET]
        )
        rows, slots = np.nonzero(on)
        out[rows, self.codes[rows, slots, F_CHANNEL]] = True
        return out

    def apply(self, t: np.ndarray, true_values: np.ndarray) -> np.ndarray:
        """Faulty values ``(n_engines, n_channels)`` at per-engine times ``t`` (seconds)."""
        true_values = np.ascontiguousarray(true_values, dtype=float)
        out = np.empty_like(true_values)
        _apply_rows(self.codes, self.values, np.asarray(t, dtype=float), true_values, out)
        return out
