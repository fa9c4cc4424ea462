"""Fault signal models of the paper's Sec. 4, as validated value objects and batched schedules.

A fault is one dict, the same everywhere (env options, suites, datasets)::

    {"component": "A8", "shape": "ramp", "magnitude": -0.05, "onset": 1.0, "ramp_time": 1.0}

Times are in seconds, values in per-unit deviation from the trim. Actuator faults act on the
actuator output, ``u = u_d + a(t)`` (4.1); sensor faults on the reading, ``y = y_d + s(t)``
(4.2). Additive shapes (``bias``, ``ramp``, ``sine``, ``drift``) add a signal; ``stuck`` and
``dead`` replace the true value (``stuck`` holds it at ``value``, by default the true value at
onset; ``dead`` reads absolute zero, -1.0 in deviation units).

This module is plant-agnostic: the plant says which component names exist and in which order
its channels lie. :class:`FaultSchedule` compiles the faults of many engines into flat arrays so
that one call applies every fault of every engine at once.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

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


def _number(d: Mapping, key: str, *, positive: bool = False) -> float:
    value = d[key]
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"fault {key}={value!r} is not a number")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"fault {key}={value!r} must be finite")
    if positive and value <= 0.0:
        raise ValueError(f"fault {key}={value!r} must be > 0")
    return value


@dataclass(frozen=True)
class Fault:
    """One fault of one component, built from the fault dict of the design notes.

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
        if component not in components:
            raise ValueError(f"fault component {component!r} is not one of {list(components)}")
        if shape not in SHAPE_PARAMETERS:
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
        if onset < 0.0:
            raise ValueError(f"fault onset={onset!r} must be >= 0")
        params = {
            key: _number(d, key, positive=key in ("ramp_time", "period"))
            for key in (*required, *SHAPE_OPTIONAL.get(shape, ()))
            if key in d
        }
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
        schedule = FaultSchedule(t.size, [self.component])
        schedule.set(np.arange(t.size), [[self]] * t.size)
        if self.shape == "stuck" and self.value is None:
            on = np.flatnonzero(t.ravel() >= self.onset)
            if on.size:
                schedule.held[:] = true_value[on[np.argmin(t.ravel()[on])]]
        return schedule.apply(t.ravel(), true_value.reshape(-1, 1)).reshape(t.shape)


def parse_faults(faults: object, components: Sequence[str]) -> list[Fault]:
    """Validate a list of fault dicts (``[]`` is fault-free) into :class:`Fault` objects."""
    if isinstance(faults, (str, bytes, Mapping)) or not isinstance(faults, Iterable):
        raise ValueError(f"faults must be a list of fault dicts, got {faults!r}")
    return [f if isinstance(f, Fault) else Fault.from_dict(f, components) for f in faults]


class FaultSchedule:
    """The faults of a batch of engines, in fixed slots, for vectorized application.

    Each engine has ``slots`` fault slots (grown when an engine gets more faults), so that
    resetting some engines rewrites their rows only, and one :meth:`apply` call evaluates
    every fault of every engine without a Python loop over engines.

    Parameters
    ----------
    n_engines : int
        Number of engines in the batch.
    channels : sequence of str
        The component names of the columns that :meth:`apply` receives. Faults on other
        components are ignored, so a plant can keep one schedule for its actuators and one
        for its sensors.
    """

    def __init__(self, n_engines: int, channels: Sequence[str], slots: int = 1):
        self.n_engines = int(n_engines)
        self.channels = tuple(channels)
        self._index = {name: k for k, name in enumerate(self.channels)}
        self._allocate(max(int(slots), 1))

    def _allocate(self, slots: int) -> None:
        n = self.n_engines
        old = self.__dict__.get("shape")
        fields = {
            "shape": (np.intp, -1),
            "channel": (np.intp, 0),
            "onset": (float, np.inf),
            "magnitude": (float, 0.0),
            "ramp_time": (float, 1.0),
            "period": (float, 1.0),
            "rate": (float, 0.0),
            "value": (float, np.nan),
            "held": (float, np.nan),
        }
        for name, (dtype, fill) in fields.items():
            array = np.full((n, slots), fill, dtype=dtype)
            if old is not None:
                array[:, : old.shape[1]] = getattr(self, name)
            setattr(self, name, array)
        self.slots = slots

    def set(self, engines: Sequence[int] | np.ndarray, faults: Sequence[Sequence[Fault]]) -> None:
        """Give engine ``engines[k]`` the faults ``faults[k]`` (replacing its old ones)."""
        engines = np.asarray(engines, dtype=np.intp).reshape(-1)
        if len(engines) != len(faults):
            raise ValueError(f"{len(engines)} engines but {len(faults)} fault lists")
        mine = [[f for f in fs if f.component in self._index] for fs in faults]
        widest = max((len(fs) for fs in mine), default=0)
        if widest > self.slots:
            self._allocate(widest)
        self.shape[engines] = -1
        self.onset[engines] = np.inf
        for i, fs in zip(engines, mine, strict=True):
            for k, f in enumerate(fs):
                self.shape[i, k] = _SHAPE_CODE[f.shape]
                self.channel[i, k] = self._index[f.component]
                self.onset[i, k] = f.onset
                self.magnitude[i, k] = f.magnitude or 0.0
                self.ramp_time[i, k] = f.ramp_time or 1.0
                self.period[i, k] = f.period or 1.0
                self.rate[i, k] = f.rate or 0.0
                self.value[i, k] = np.nan if f.value is None else f.value
        self.restart(engines)

    def restart(self, engines: Sequence[int] | np.ndarray | None = None) -> None:
        """Forget held stuck values of ``engines`` (all by default), as at episode start."""
        rows = slice(None) if engines is None else np.asarray(engines, dtype=np.intp)
        held = self.value[rows].copy()
        held[self.shape[rows] == _SHAPE_CODE["dead"]] = DEAD_VALUE
        self.held[rows] = held

    def active(self, t: np.ndarray) -> np.ndarray:
        """Boolean ``(n_engines, n_channels)``: which channels have a fault active at ``t``."""
        out = np.zeros((self.n_engines, len(self.channels)), dtype=bool)
        on = (self.shape >= 0) & (np.asarray(t, dtype=float)[:, None] >= self.onset)
        rows = np.arange(self.n_engines)
        for k in range(self.slots):
            out[rows[on[:, k]], self.channel[on[:, k], k]] = True
        return out

    def apply(self, t: np.ndarray, true_values: np.ndarray) -> np.ndarray:
        """Faulty values ``(n_engines, n_channels)`` at per-engine times ``t`` (seconds).

        Additive faults on one channel sum; a replacing fault (stuck, dead) overrides the
        channel's value, additive faults included. A stuck fault without ``value`` holds the
        true value of the first call at or after its onset.
        """
        tau = np.asarray(t, dtype=float)[:, None] - self.onset
        rows, slots = np.nonzero((self.shape >= 0) & (tau >= 0.0))
        if not len(rows):
            return true_values
        # Only the active faults are evaluated: in a large batch most slots are idle.
        tau = tau[rows, slots]
        shape = self.shape[rows, slots]
        magnitude = self.magnitude[rows, slots]
        signal = np.where(shape == _SHAPE_CODE["bias"], magnitude, 0.0)
        for code, values in (
            (_SHAPE_CODE["ramp"], lambda m: magnitude[m] * np.minimum(
                tau[m] / self.ramp_time[rows[m], slots[m]], 1.0)),
            (_SHAPE_CODE["sine"], lambda m: magnitude[m] * np.sin(
                2.0 * np.pi * tau[m] / self.period[rows[m], slots[m]])),
            (_SHAPE_CODE["drift"], lambda m: self.rate[rows[m], slots[m]] * tau[m]),
        ):  # fmt: skip
            m = shape == code
            if m.any():
                signal[m] = values(m)
        channel = self.channel[rows, slots]
        replacing = (shape == _SHAPE_CODE["stuck"]) | (shape == _SHAPE_CODE["dead"])
        out = np.array(true_values, dtype=float, copy=True)
        add = ~replacing
        if self.slots == 1:  # one fault per engine: (row, channel) pairs are unique
            out[rows[add], channel[add]] += signal[add]
        else:
            np.add.at(out, (rows[add], channel[add]), signal[add])
        if replacing.any():
            r, k, c = rows[replacing], slots[replacing], channel[replacing]
            unset = np.isnan(self.held[r, k])
            self.held[r[unset], k[unset]] = true_values[r[unset], c[unset]]
            out[r, c] = self.held[r, k]
        return out
