"""The paper's three GPS isolators, batch first: ``gps-direction`` (steady-state GPV direction,
Sec. 6.2), ``gps-subspace`` (N2/N25 by projection on their planes, Sec. 6.1 and 6.3.2) and
``gps-voting`` (the parity-relation voting scheme of Sec. 5.4.1).

Each consumes the env's ``raw`` observation ``[y; u_d]`` and runs its own residual filter (the
OP9 design of :mod:`fdigym.envs.gps_design`), smooths it with a first-order low-pass, detects
when its statistic stays above a threshold for ``persistence`` samples, and isolates by its
own logic; thresholds are calibrated as in :mod:`fdigym.baselines.common`.
"""

from __future__ import annotations

from typing import Any

import control
import numpy as np

from fdigym.baselines.common import (
    GPVMagnitudeIsolator,
    ResidualIsolator,
    StableCandidate,
    SteadyDirection,
)
from fdigym.envs import gps_design
from fdigym.isolation import KEEP_WATCHING, declare
from fdigym.voting import decode


class GPSDirection(GPVMagnitudeIsolator):
    """``gps-direction``: the steady-state GPV direction method of Sec. 6.2.

    Detection: the smoothed GPV magnitude ``|p|`` above the threshold. Isolation: once the GPV
    is steady (over ``settle_time`` no sample differs from the current one by more than
    ``settle_tolerance |p|``: "logic to determine when the GPV has achieved steady state"),
    the component whose steady-state reference line (a column of ``B_n`` or ``B_s``) is
    nearest. Sensor faults other than biases on N2 and N25 do not settle on a line, as the
    paper reports (target C7); A8 faults turn away from their line near take-off.
    """

    name = "gps-direction"

    def __init__(self, *, settle_tolerance: float = 0.05, **kwargs: Any):
        self.settle_tolerance = float(settle_tolerance)
        super().__init__(**kwargs)

    def _allocate_logic(self, n: int) -> None:
        self._logic = SteadyDirection(n, self.window, self.settle_tolerance)

    def decide(self, residual: np.ndarray, detected: np.ndarray) -> np.ndarray:
        return self._logic.decide(residual, detected, self._age)


class GPSSubspace(GPVMagnitudeIsolator):
    """``gps-subspace``: the steady-state directions plus the GPV projection of Sec. 6.1 b and
    6.3.2 for N2 and N25.

    Detection as :class:`GPSDirection`. Isolation: when the GPV lies within
    ``line_tolerance`` (degrees) of a steady-state reference line, that line's component;
    otherwise the nearer of the N2 and N25 sensor planes ``span(E_d^i, B_d^i)``, if within
    ``plane_tolerance``. A candidate is declared once it has stayed the candidate for
    ``settle_time`` with ``|p|`` at least ``isolation_margin`` times the threshold. A sensor
    fault of any shape keeps the GPV in its plane, so time-varying N2/N25 faults are isolated.

    Lines come first because the planes are wide: the WF36 line lies 0.5 deg from the N25
    plane (and A8 6 deg, PS3 8 deg from the N2 plane), so nearest-plane-or-line alone calls a
    noisy WF36 fault an N25 fault. The margin matters with noise: sensor noise enters the GPV
    through ``E_d``, whose columns lie in the sensor planes.
    """

    name = "gps-subspace"

    def __init__(
        self,
        *,
        line_tolerance: float = 5.0,
        plane_tolerance: float = 5.0,
        isolation_margin: float = 2.0,
        **kwargs: Any,
    ):
        if isolation_margin < 1.0:
            raise ValueError(f"isolation_margin={isolation_margin!r} must be >= 1")
        for name, value in (
            ("line_tolerance", line_tolerance),
            ("plane_tolerance", plane_tolerance),
        ):
            if not 0.0 < value < 90.0:
                raise ValueError(f"{name}={value!r} must be in (0, 90) degrees")
        self.line_tolerance = np.radians(line_tolerance)
        self.plane_tolerance = np.radians(plane_tolerance)
        self.isolation_margin = float(isolation_margin)
        super().__init__(**kwargs)

    def _allocate_logic(self, n: int) -> None:
        self._stable = StableCandidate(n, self.window)

    def restart_logic(self, rows: np.ndarray) -> None:
        self._stable.restart(rows)

    def candidates(self, residual: np.ndarray) -> np.ndarray:
        """Candidate component index per row (-1: none) by lines first, then planes."""
        lines = gps_design.REFERENCE_LINES.angles(residual)
        planes = gps_design.SENSOR_PLANE_SET.angles(residual)
        nearest_line, nearest_plane = np.argmin(lines, axis=1), np.argmin(planes, axis=1)
        rows = np.arange(len(residual))
        on_line = lines[rows, nearest_line] <= self.line_tolerance
        on_plane = planes[rows, nearest_plane] <= self.plane_tolerance
        return np.where(on_line, nearest_line, np.where(on_plane, 3 + nearest_plane, -1))

    def decide(self, residual: np.ndarray, detected: np.ndarray) -> np.ndarray:
        candidate = self.candidates(residual)
        size = np.linalg.norm(residual, axis=1)
        strong = detected & (size >= self.isolation_margin * self.threshold) & (candidate >= 0)
        return np.where(self._stable.update(candidate, strong), declare(candidate), KEEP_WATCHING)


class GPSVoting(ResidualIsolator):
    """``gps-voting``: the voting scheme of Sec. 5.4.1 on six parity relations.

    Relations ``pbar_1..3`` (5.8, each involves one sensor and every actuator) and
    ``ptilde_1..3`` (5.10 in the diagonal form 5.4.1.2, each involves one actuator and every
    sensor). Each relation has its own threshold (the false-alarm target split over the six);
    a relation is violated when its smoothed magnitude stays above it for ``persistence``
    samples. The voting logic (:func:`fdigym.voting.decode`) names the failed component when
    the pattern of violations has been the same for ``settle_time``; of a named double failure
    it declares the component whose relations exceed their thresholds most. A fault too weak
    in one of its relations (with noise, actuator faults barely move ``pbar_j``) leaves an
    inconsistent pattern and is not declared.
    """

    name = "gps-voting"
    _alarm_tests = 6

    def residual_system(self) -> control.StateSpace:
        return gps_design.voting_relations()

    def statistic(self, residual: np.ndarray) -> np.ndarray:
        return np.abs(residual)

    def _allocate_logic(self, n: int) -> None:
        self._pattern = np.zeros((n, 6), dtype=bool)
        self._run = np.zeros(n, dtype=np.int64)

    def restart_logic(self, rows: np.ndarray) -> None:
        self._pattern[rows] = False
        self._run[rows] = 0

    def named(self, residual: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The components the voting logic names ``(n, 6)`` and how long (samples) that
        pattern has lasted; each named component's excess over its relations' thresholds."""
        violated = self._above >= self.persistence
        named = decode(gps_design.VOTING_STRUCTURE, violated)
        same = (named == self._pattern).all(axis=1) & named.any(axis=1)
        self._run = np.where(same, self._run + 1, np.where(named.any(axis=1), 1, 0))
        self._pattern = named
        excess = np.abs(residual) / self.threshold
        return named, np.where(named, excess @ gps_design.VOTING_STRUCTURE, -np.inf)

    def decide(self, residual: np.ndarray, detected: np.ndarray) -> np.ndarray:
        _, score = self.named(residual)
        # Of a named double failure, declare the component whose relations are most violated.
        return np.where(
            detected & (self._run >= self.window), declare(np.argmax(score, axis=1)), KEEP_WATCHING
        )


class GPSVotingSets(GPSVoting):
    """``gps-voting-sets``: the voting scheme of Sec. 5.4.1 for multiple failures, on
    ``fdigym/GE21Multi-v0``: every component of the set the voting logic names is declared
    (one per sample, the most violated first), once the pattern has been the same for
    ``settle_time``. The six relations name single failures and pairs of actuators or of
    sensors uniquely; a pattern of three or more components (every relation violated, as an
    actuator with a sensor violates them) names no set and declares nothing new.
    Thresholds, smoothing and persistence are those of ``gps-voting``."""

    name = "gps-voting-sets"
    declares_sets = True
    calibrated_as = "GPSVoting"
    #: Most components a named set may hold (the relations name up to two uniquely).
    largest_set = 2

    def _allocate_logic(self, n: int) -> None:
        super()._allocate_logic(n)
        self._declared = np.zeros((n, 6), dtype=bool)

    def restart_logic(self, rows: np.ndarray) -> None:
        super().restart_logic(rows)
        self._declared[rows] = False

    def decide(self, residual: np.ndarray, detected: np.ndarray) -> np.ndarray:
        named, score = self.named(residual)
        pending = named & ~self._declared
        nameable = named.sum(axis=1) <= self.largest_set
        go = detected & (self._run >= self.window) & nameable & pending.any(axis=1)
        component = np.argmax(np.where(pending, score, -np.inf), axis=1)
        self._declared[go, component[go]] = True
        return np.where(go, declare(component), KEEP_WATCHING)
