"""Shared machinery of the fixed isolators: a residual generator run on the batch, smoothing,
persistence-based detection, restarts of finished rows, and threshold calibration on fault-free
episodes of the env configuration the isolator watches.

Thresholds are calibrated by the task's false-alarm specification
(:class:`fdigym.isolation.FalseAlarmSpec`: its rate per fault-free episode, episodes, seeds,
engine ages and estimator) on fault-free episodes of the task's env configuration, unless
``threshold`` is given.
"""

from __future__ import annotations

from typing import ClassVar

import control
import numpy as np

from fdigym.baselines import CALIBRATION_CODE
from fdigym.envs import gps_design
from fdigym.envs.ge21_env import simulate_observations
from fdigym.envs.reference import StartupReference
from fdigym.envs.task import Task
from fdigym.isolation import (
    KEEP_WATCHING,
    Family,
    calibrated,
    declare,
    persistent_level,
)
from fdigym.residuals import DiscreteFilterBank

#: Smallest threshold: the paper's fault-free GPV is of order 1e-5 (Tables 6.2/6.3).
THRESHOLD_FLOOR = 1e-4
#: Largest threshold: the residual statistics are per-unit deviations, their norms and angles
#: (radians), which the sensors' saturation ranges keep far below it.
THRESHOLD_CEILING = 1e3


class ResidualIsolator:
    """Base of the fixed isolators (not used directly): subclasses give the residual generator,
    the statistic and the isolation logic.

    Parameters
    ----------
    threshold : float or array or None
        Detection threshold(s) on the statistic; ``None`` calibrates on fault-free episodes
        of the task at the first :meth:`reset`.
    smoothing_time : float
        Time constant (s) of the low-pass on the residual.
    persistence : int
        Consecutive samples above threshold that make a detection.
    settle_time : float
        Window (s) of the isolation logic's steadiness test.
    task : Task, dict or None
        What the isolator watches (:class:`~fdigym.envs.task.Task`, or ``fdigym/GE21-v0``
        kwargs): the configuration's ``dt`` sets the filter's sample time, and calibration
        runs on it for the task's false-alarm target.
    reference_time : float or None
        Seconds of each episode's start-up reference
        (:class:`~fdigym.envs.reference.StartupReference`), during which nothing is
        declared; ``None`` runs on the readings as they come (the paper).
    """

    name: ClassVar[str] = ""
    obs_mode: ClassVar[str] = "raw"
    family: ClassVar[Family] = Family.MODEL_BASED
    #: The class whose calibrated threshold this one's is (one with the same statistic and
    #: detection rule); by default its own.
    calibrated_as: ClassVar[str] = ""

    def __init__(
        self,
        *,
        threshold: float | np.ndarray | None = None,
        smoothing_time: float = 0.1,
        persistence: int = 5,
        settle_time: float = 0.2,
        task: Task | dict | None = None,
        reference_time: float | None = None,
    ):
        self.task = Task.of(task)
        config = self.task.config
        self.dt = config.dt
        self.reference_steps = StartupReference.steps_for(reference_time, self.dt)
        self._referenced = StartupReference.unknown_trims(config.loop)
        if smoothing_time < 0 or settle_time < self.dt:
            raise ValueError(
                f"smoothing_time={smoothing_time!r} must be >= 0 and settle_time="
                f"{settle_time!r} >= dt={self.dt}"
            )
        if int(persistence) < 1:
            raise ValueError(f"persistence={persistence!r} must be >= 1")
        self.alpha = float(np.exp(-self.dt / smoothing_time)) if smoothing_time > 0 else 0.0
        self.persistence = int(persistence)
        self.window = max(int(round(settle_time / self.dt)), 1)
        self.threshold = None if threshold is None else np.asarray(threshold, dtype=float)
        self._system = self.residual_system()

    # -- to be provided by each isolator -------------------------------------------------
    def residual_system(self) -> control.StateSpace:
        """The residual generator (inputs ``[y; u_d]``): continuous time, or discrete time at
        the env's sample time."""
        raise NotImplementedError

    def statistic(self, residual: np.ndarray) -> np.ndarray:
        """Detection statistic of the smoothed residual, ``(n,)`` or ``(n, k)``; called once
        per sample (it may keep state, restarted by :meth:`restart_logic`)."""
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
        self._reference = (
            StartupReference(n, self.reference_steps, self._referenced)
            if self.reference_steps
            else None
        )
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

    def _observe(self, obs: np.ndarray, restart: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The smoothed residual and the statistic of this sample (``-inf`` while a row
        learns its start-up reference; the filter starts once the reference is known)."""
        v = np.asarray(obs, dtype=float)
        learning = None
        if self._reference is not None:
            v, learning, restart = self._reference.update(v, restart)
        smooth = self._filter(v, restart)
        stat = self.statistic(smooth)
        if learning is not None and learning.any():
            stat = np.where(learning.reshape((-1,) + (1,) * (np.ndim(stat) - 1)), -np.inf, stat)
        return smooth, stat

    def act(self, obs: np.ndarray, done: np.ndarray) -> np.ndarray:
        """Actions ``(n,)`` for raw observations ``(n, 6)``; ``done`` rows restart."""
        restart = np.asarray(done, dtype=bool) | self._fresh
        self._fresh[:] = False
        smooth, stat = self._observe(obs, restart)
        self._above = np.where(stat > self.threshold, self._above + 1, 0)
        detected = self._above >= self.persistence
        if detected.ndim > 1:
            columns = (
                detected if self.detection_column is None else detected[:, [self.detection_column]]
            )
            detected = columns.any(axis=1)
        return self.decide(smooth, detected)

    def calibrate(self) -> np.ndarray | float:
        """Threshold for the task's false-alarm target on fault-free episodes of its env."""
        kwargs = self.task.calibration_kwargs(self)
        spec = self.task.false_alarms
        key = [
            self.calibrated_as or type(self).__name__,
            self.alpha,
            self.persistence,
            self.reference_steps,
            kwargs,
            spec.key(),
        ]

        def peaks_threshold() -> np.ndarray | float:
            seeds, options = spec.calibration_engines()
            obs = simulate_observations(len(seeds), seed=seeds, options=options, **kwargs)
            n, steps = obs.shape[:2]
            self._start(n)
            stats = []
            restart = np.ones(n, dtype=bool)
            for k in range(steps):
                stats.append(self._observe(obs[:, k], restart)[1])
                restart = np.zeros(n, dtype=bool)
            peaks = persistent_level(np.stack(stats, axis=1), self.persistence)
            return spec.threshold(peaks, floor=THRESHOLD_FLOOR, tests=self._alarm_tests)

        return np.asarray(
            calibrated(key, peaks_threshold, CALIBRATION_CODE, (THRESHOLD_FLOOR, THRESHOLD_CEILING))
        )

    #: Number of statistics whose alarms add up (a union bound splits the target).
    _alarm_tests = 1
    #: With several statistic columns, the one that detects (None: any column).
    detection_column: int | None = None


class SteadyDirection:
    """The steady-state direction logic of Sec. 6.2, for isolators built on the GE-21 GPV:
    once the GPV is steady (over ``window`` samples no sample differs from the current one by
    more than ``tolerance |p|``: "logic to determine when the GPV has achieved steady
    state"), declare the component whose steady-state reference line is nearest."""

    def __init__(self, n: int, window: int, tolerance: float):
        self.window, self.tolerance = window, tolerance
        self.history = np.zeros((n, window, 3))

    def decide(self, gpv: np.ndarray, detected: np.ndarray, age: np.ndarray) -> np.ndarray:
        """Actions for the GPV ``(n, 3)`` of rows that have seen ``age`` samples."""
        self.history[np.arange(len(gpv)), age % self.window] = gpv
        spread = np.abs(self.history - gpv[:, None, :]).max(axis=(1, 2))
        steady = (spread <= self.tolerance * np.linalg.norm(gpv, axis=1)) & (age >= self.window)
        nearest = np.argmin(gps_design.REFERENCE_LINES.angles(gpv), axis=1)
        return np.where(detected & steady, declare(nearest), KEEP_WATCHING)


class StableCandidate:
    """Declares a candidate once it has been the same for ``window`` consecutive samples."""

    def __init__(self, n: int, window: int):
        self.window = window
        self.candidate = np.full(n, -1, dtype=np.int64)
        self.run = np.zeros(n, dtype=np.int64)

    def restart(self, rows: np.ndarray) -> None:
        """Forget the candidates of ``rows``."""
        self.candidate[rows] = -1
        self.run[rows] = 0

    def update(self, candidate: np.ndarray, eligible: np.ndarray) -> np.ndarray:
        """Record this sample's ``candidate`` where ``eligible``; True where it is stable."""
        same = eligible & (candidate == self.candidate)
        self.run = np.where(same, self.run + 1, np.where(eligible, 1, 0))
        self.candidate = np.where(eligible, candidate, -1)
        return eligible & (self.run >= self.window)


class GPVMagnitudeIsolator(ResidualIsolator):
    """Base of the isolators that run the GE-21 GPV filter and detect on its magnitude."""

    def residual_system(self) -> control.StateSpace:
        return gps_design.gpv_filter()

    def statistic(self, residual: np.ndarray) -> np.ndarray:
        return np.linalg.norm(residual, axis=1)
