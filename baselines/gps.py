"""The paper's three GPS isolators, batch first: ``gps-direction`` (steady-state GPV direction,
Sec. 6.2), ``gps-subspace`` (N2/N25 by projection on their planes, Sec. 6.1 and 6.3.2) and
``gps-voting`` (the parity-relation voting scheme of Sec. 5.4.1).

Each consumes the env's ``raw`` observation ``[y; u_d]`` and runs its own residual filter (the
OP9 design of :mod:`fdigym.envs.gps_design`), smooths it with a first-order low-pass, detects
when its statistic stays above a threshold for ``persistence`` samples, and isolates by its
own logic. Thresholds come from :func:`fdigym.isolation.threshold_for_false_alarm_rate` on
fault-free episodes of the env configuration the isolator is used with (``env_kwargs``), for
the stated ``false_alarm_rate`` per fault-free episode, unless ``threshold`` is given.
"""

from __future__ import annotations

import json
from typing import Any, ClassVar

import control
import numpy as np

from fdigym.envs import gps_design
from fdigym.envs.ge21_env import EnvConfig, simulate_observations
from fdigym.isolation import KEEP_WATCHING, threshold_for_false_alarm_rate
from fdigym.parity import line_angles, plane_angles
from fdigym.residuals import DiscreteFilterBank
from fdigym.voting import decode

#: Seed of the fault-free calibration episodes (outside every suite's seed range).
CALIBRATION_SEED = 2_000_000_007
#: Smallest threshold: the paper's fault-free GPV is of order 1e-5 (Tables 6.2/6.3).
THRESHOLD_FLOOR = 1e-4

_THRESHOLD_CACHE: dict[str, Any] = {}


class ParityIsolator:
    """Shared machinery of the GPS isolators (not used directly).

    Parameters
    ----------
    threshold : float or array or None
        Detection threshold(s) on the statistic; ``None`` calibrates on fault-free episodes
        of ``env_kwargs`` at the first :meth:`reset`.
    false_alarm_rate : float
        Target fraction of fault-free episodes with a declaration (calibration).
    smoothing_time : float
        Time constant (s) of the low-pass on the residual.
    persistence : int
        Consecutive samples above threshold that make a detection.
    settle_time : float
        Window (s) of the isolation logic's steadiness test.
    env_kwargs : dict or None
        The env configuration the isolator watches (``fdigym/GE21-v0`` kwargs): its ``dt``
        sets the filter's sample time, and calibration runs on it.
    calibration_episodes : int
        Fault-free episodes used for calibration.
    """

    name: ClassVar[str] = ""
    obs_mode: ClassVar[str] = "raw"

    def __init__(
        self,
        *,
        threshold: float | np.ndarray | None = None,
        false_alarm_rate: float = 0.01,
        smoothing_time: float = 0.1,
        persistence: int = 5,
        settle_time: float = 0.2,
        env_kwargs: dict | None = None,
        calibration_episodes: int = 300,
    ):
        self.env_kwargs = dict(env_kwargs or {})
        self.dt = EnvConfig.from_kwargs(**self.env_kwargs).dt
        if smoothing_time < 0 or settle_time < self.dt:
            raise ValueError(
                f"smoothing_time={smoothing_time!r} must be >= 0 and settle_time="
                f"{settle_time!r} >= dt={self.dt}"
            )
        if int(persistence) < 1:
            raise ValueError(f"persistence={persistence!r} must be >= 1")
        self.false_alarm_rate = float(false_alarm_rate)
        self.alpha = float(np.exp(-self.dt / smoothing_time)) if smoothing_time > 0 else 0.0
        self.persistence = int(persistence)
        self.window = max(int(round(settle_time / self.dt)), 1)
        self.calibration_episodes = int(calibration_episodes)
        self.threshold = None if threshold is None else np.asarray(threshold, dtype=float)
        self._system = self.residual_system()

    # -- to be provided by each isolator -------------------------------------------------
    def residual_system(self) -> control.StateSpace:
        """The continuous-time residual generator (inputs ``[y; u_d]``)."""
        raise NotImplementedError

    def statistic(self, residual: np.ndarray) -> np.ndarray:
        """Detection statistic of the smoothed residual, ``(n,)`` or ``(n, k)``."""
        raise NotImplementedError

    def decide(self, residual: np.ndarray, detected: np.ndarray) -> np.ndarray:
        """Actions from the smoothed residual, every sample (0 where not ``detected``)."""
        raise NotImplementedError

    def restart_logic(self, rows: np.ndarray) -> None:
        """Clear the isolation logic's memory of ``rows``."""

    # -- shared --------------------------------------------------------------------------
    def reset(self, n_envs: int, seed: int | None = None) -> None:
        """Start ``n_envs`` rows (calibrating the threshold first if it is not set)."""
        if self.threshold is None:
            self.threshold = self.calibrate()
        self._start(int(n_envs))

    def _start(self, n: int) -> None:
        self.n = n
        self._bank = DiscreteFilterBank(self._system, self.dt, n)
        self._smooth = np.zeros((n, self._system.noutputs))
        self._above = np.zeros((n,) + np.shape(self.threshold), dtype=np.int64)
        self._age = np.zeros(n, dtype=np.int64)
        self._fresh = np.ones(n, dtype=bool)
        self._allocate_logic(n)

    def _allocate_logic(self, n: int) -> None:
        """Allocate the isolation logic's per-row memory."""

    def _filter(self, obs: np.ndarray, restart: np.ndarray) -> np.ndarray:
        v = np.asarray(obs, dtype=float)
        if restart.any():
            rows = np.flatnonzero(restart)
            self._bank.reset(v[rows], rows)
            self._smooth[rows] = self._bank.output(v[rows], rows)
            self._above[rows] = 0
            self._age[rows] = 0
            self.restart_logic(rows)
        residual = self._bank.step(v)
        self._smooth = self.alpha * self._smooth + (1.0 - self.alpha) * residual
        self._age += 1
        return self._smooth

    def act(self, obs: np.ndarray, done: np.ndarray) -> np.ndarray:
        """Actions ``(n,)`` for raw observations ``(n, 6)``; ``done`` rows restart."""
        restart = np.asarray(done, dtype=bool) | self._fresh
        self._fresh[:] = False
        smooth = self._filter(obs, restart)
        stat = self.statistic(smooth)
        self._above = np.where(stat > self.threshold, self._above + 1, 0)
        detected = self._above >= self.persistence
        if detected.ndim > 1:
            detected = detected.any(axis=1)
        return self.decide(smooth, detected)

    def calibrate(self) -> np.ndarray | float:
        """Threshold for the false-alarm target on fault-free episodes of ``env_kwargs``."""
        kwargs = {**self.env_kwargs, "obs_mode": "raw",
                  "fault_distribution": {"probability": 0.0}}  # fmt: skip
        key = json.dumps([type(self).__name__, self.alpha, self.persistence,
                          self.false_alarm_rate, self.calibration_episodes, kwargs],
                         sort_keys=True, default=str)  # fmt: skip
        if key not in _THRESHOLD_CACHE:
            obs = simulate_observations(self.calibration_episodes, seed=CALIBRATION_SEED,
                                        **kwargs)  # fmt: skip
            n, steps = obs.shape[:2]
            self._start(n)
            stats = []
            restart = np.ones(n, dtype=bool)
            for k in range(steps):
                stats.append(self.statistic(self._filter(obs[:, k], restart)))
                restart = np.zeros(n, dtype=bool)
            _THRESHOLD_CACHE[key] = threshold_for_false_alarm_rate(
                np.stack(stats, axis=1),
                self.false_alarm_rate / self._alarm_tests,
                self.persistence,
                floor=THRESHOLD_FLOOR,
            )
        return np.asarray(_THRESHOLD_CACHE[key])

    #: Number of statistics whose alarms add up (a union bound splits the target).
    _alarm_tests = 1


class GPSDirection(ParityIsolator):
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

    def residual_system(self) -> control.StateSpace:
        return gps_design.gpv_filter()

    def statistic(self, residual: np.ndarray) -> np.ndarray:
        return np.linalg.norm(residual, axis=1)

    def _allocate_logic(self, n: int) -> None:
        self._history = np.zeros((n, self.window, 3))

    def decide(self, residual: np.ndarray, detected: np.ndarray) -> np.ndarray:
        self._history[np.arange(self.n), self._age % self.window] = residual
        spread = np.abs(self._history - residual[:, None, :]).max(axis=(1, 2))
        steady = (spread <= self.settle_tolerance * np.linalg.norm(residual, axis=1)) & (
            self._age >= self.window
        )
        nearest = np.argmin(line_angles(residual, gps_design.REFERENCE_DIRECTIONS), axis=1)
        return np.where(detected & steady, nearest + 1, KEEP_WATCHING)


class GPSSubspace(ParityIsolator):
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
        for name, value in (("line_tolerance", line_tolerance),
                            ("plane_tolerance", plane_tolerance)):  # fmt: skip
            if not 0.0 < value < 90.0:
                raise ValueError(f"{name}={value!r} must be in (0, 90) degrees")
        self.line_tolerance = np.radians(line_tolerance)
        self.plane_tolerance = np.radians(plane_tolerance)
        self.isolation_margin = float(isolation_margin)
        super().__init__(**kwargs)

    def residual_system(self) -> control.StateSpace:
        return gps_design.gpv_filter()

    def statistic(self, residual: np.ndarray) -> np.ndarray:
        return np.linalg.norm(residual, axis=1)

    def _allocate_logic(self, n: int) -> None:
        self._candidate = np.full(n, -1, dtype=np.int64)
        self._run = np.zeros(n, dtype=np.int64)

    def restart_logic(self, rows: np.ndarray) -> None:
        self._candidate[rows] = -1
        self._run[rows] = 0

    def candidates(self, residual: np.ndarray) -> np.ndarray:
        """Candidate component index per row (-1: none) by lines first, then planes."""
        lines = line_angles(residual, gps_design.REFERENCE_DIRECTIONS)
        planes = plane_angles(residual, gps_design.SENSOR_PLANES)
        nearest_line, nearest_plane = np.argmin(lines, axis=1), np.argmin(planes, axis=1)
        rows = np.arange(len(residual))
        on_line = lines[rows, nearest_line] <= self.line_tolerance
        on_plane = planes[rows, nearest_plane] <= self.plane_tolerance
        return np.where(on_line, nearest_line, np.where(on_plane, 3 + nearest_plane, -1))

    def decide(self, residual: np.ndarray, detected: np.ndarray) -> np.ndarray:
        candidate = self.candidates(residual)
        strong = detected & (self.statistic(residual) >= self.isolation_margin * self.threshold)
        strong &= candidate >= 0
        same = strong & (candidate == self._candidate)
        self._run = np.where(same, self._run + 1, np.where(strong, 1, 0))
        self._candidate = np.where(strong, candidate, -1)
        return np.where(strong & (self._run >= self.window), candidate + 1, KEEP_WATCHING)


class GPSVoting(ParityIsolator):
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

    def decide(self, residual: np.ndarray, detected: np.ndarray) -> np.ndarray:
        violated = self._above >= self.persistence
        named = decode(gps_design.VOTING_STRUCTURE, violated)
        same = (named == self._pattern).all(axis=1) & named.any(axis=1)
        self._run = np.where(same, self._run + 1, np.where(named.any(axis=1), 1, 0))
        self._pattern = named
        # Of a named double failure, declare the component whose relations are most violated.
        excess = np.abs(residual) / self.threshold
        score = np.where(named, excess @ gps_design.VOTING_STRUCTURE, -np.inf)
        return np.where(
            detected & (self._run >= self.window), np.argmax(score, axis=1) + 1, KEEP_WATCHING
        )
