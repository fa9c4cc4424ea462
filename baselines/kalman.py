"""Kalman-filter baselines and the quickest-detection baseline, batch first:

* ``fica``: FICA-style range checks on normalized Kalman innovations (Corley and Spang, 1977);
* ``kalman-bank``: a bank of Kalman filters, one nominal and one per fault hypothesis, with
  weighted sums of squared residuals (WSSR) in the style of NASA's engine diagnostics;
* ``kalman-bank-scheduled``: the same bank designed at the engine's power setting (gain
  scheduling over a grid of operating points) instead of at OP9;
* ``cusum-gpv``: Page's CUSUM on the whitened GPV, detection then isolation by direction.

The filters are designed with filterpy on the OP9 model of Table 3.2 (the scheduled bank: on
the linearization at each grid node), discretized at the env's sample time, with noise
covariances from the env configuration (:func:`noise_covariances`, :func:`plant_noise`).
filterpy's filters are one object per engine, too slow for thousands of engines, so filterpy
designs them (:func:`steady_state_kalman` iterates its predict/update to the steady-state gain
and covariance) and a vectorized NumPy run applies that gain to every engine: the innovation
of a steady-state Kalman filter is a discrete LTI system of ``[y; u_d]``
(:func:`innovation_system`). The tests check both paths give the same estimates.
"""

from __future__ import annotations

from typing import Any, ClassVar

import control
import numpy as np
import scipy.linalg
from filterpy.kalman import KalmanFilter

from fdigym.baselines.common import (
    GPVMagnitudeIsolator,
    ResidualIsolator,
    StableCandidate,
    SteadyDirection,
)
from fdigym.envs import gps_design
from fdigym.envs.ge21 import C_OP9, E_OP9, linear_model_op9
from fdigym.envs.ge21_env import EnvConfig
from fdigym.envs.innovations import grid_nodes, linear_model, nearest_node
from fdigym.envs.reference import REFERENCE_TIME
from fdigym.envs.task import Task
from fdigym.isolation import (
    FIRST_SENSOR_DECLARATION,
    KEEP_WATCHING,
    declare,
    readings_with_operating_point,
)
from fdigym.residuals import ScheduledFilterBank, residual_covariance

#: Noise floors (per unit) so the filters stay well posed in noise-free configurations.
SENSOR_FLOOR, PROCESS_FLOOR, BIAS_WALK = 1e-4, 1e-4, 0.05


def discrete_op9(dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(A_d, B_d)`` of Table 3.2 with a zero-order hold at ``dt``."""
    sysd = linear_model_op9().sample(dt, method="zoh")
    return np.asarray(sysd.A), np.asarray(sysd.B)


def noise_covariances(config: EnvConfig) -> tuple[np.ndarray, np.ndarray, float]:
    """``(Q, R, dt)`` of the OP9 filter model for an env configuration
    (:func:`plant_noise` with Table 3.2's ``B_d`` and ``E``)."""
    Q, R = plant_noise(config, discrete_op9(config.dt)[1], E_OP9)
    return Q, R, config.dt


def plant_noise(config: EnvConfig, Bd: np.ndarray, E: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(Q, R)`` of a discrete plant model ``(B_d, E)`` under the noise of ``config``:
    ``Q = q^2 dt I + B_d diag(servo^2) B_d'`` (rotor disturbance increments and servo-sensor
    noise passed through the plant), ``R = diag(sensor^2) + E diag(servo^2) E'``, with floors.
    """
    sensor = np.maximum(np.asarray(config.noise.sensor), SENSOR_FLOOR)
    servo = np.asarray(config.noise.servo)
    process = np.maximum(np.asarray(config.noise.process), PROCESS_FLOOR)
    Q = np.diag(process**2 * config.dt) + Bd @ np.diag(servo**2) @ Bd.T
    R = np.diag(sensor**2) + E @ np.diag(servo**2) @ E.T
    return Q, R


def steady_state_kalman(
    F: np.ndarray, H: np.ndarray, Q: np.ndarray, R: np.ndarray, iterations: int = 5000
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steady-state gain ``K``, prior covariance ``P`` and innovation covariance ``S`` of
    filterpy's :class:`~filterpy.kalman.KalmanFilter`, by iterating predict/update."""
    kf = KalmanFilter(dim_x=F.shape[0], dim_z=H.shape[0])
    kf.F, kf.H, kf.Q, kf.R = F, H, Q, R
    kf.P = np.eye(F.shape[0]) * 1e-2
    for _ in range(iterations):
        previous = kf.P.copy()
        kf.predict()
        kf.update(np.zeros(H.shape[0]))
        if np.allclose(kf.P, previous, rtol=1e-12, atol=1e-18):
            break
    kf.predict()
    P = kf.P.copy()
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    return K, P, S


def innovation_system(
    F: np.ndarray,
    G: np.ndarray,
    H: np.ndarray,
    D: np.ndarray,
    K: np.ndarray,
    select: np.ndarray,
    dt: float,
) -> control.StateSpace:
    """The innovation ``e = S y - H x_prior - D u`` of a steady-state Kalman filter as a
    discrete system of ``[y; u_d]``: ``x_prior' = F (x_prior + K e) + G u``."""
    A = F @ (np.eye(F.shape[0]) - K @ H)
    B = np.hstack([F @ K @ select, G - F @ K @ D])
    return control.ss(A, B, -H, np.hstack([select, -D]), dt)


class _Filter:
    """One steady-state Kalman filter of the bank: its innovation system and whitening."""

    def __init__(self, F, G, H, D, Q, R, select, dt):
        self.K, self.P, self.S = steady_state_kalman(F, H, Q, R)
        self.system = innovation_system(F, G, H, D, self.K, select, dt)
        self.whiten = np.linalg.cholesky(np.linalg.inv(self.S)).T  # W' W = S^-1
        self.F, self.G, self.H, self.D, self.Q, self.R, self.select = F, G, H, D, Q, R, select


def nominal_filter(config: EnvConfig) -> _Filter:
    """The OP9 Kalman filter on all three sensors."""
    Q, R, dt = noise_covariances(config)
    Ad, Bd = discrete_op9(dt)
    return _Filter(Ad, Bd, C_OP9, E_OP9, Q, R, np.eye(3), dt)


def hypothesis_filters(config: EnvConfig) -> list[_Filter]:
    """The bank's OP9 hypothesis filters, in component order WF36, STP48, A8, N2, N25, PS3
    (:func:`plant_hypothesis_filters` of Table 3.2's model)."""
    Q, R, dt = noise_covariances(config)
    Ad, Bd = discrete_op9(dt)
    return plant_hypothesis_filters(Ad, Bd, C_OP9, E_OP9, Q, R, dt)


def plant_hypothesis_filters(
    F: np.ndarray,
    G: np.ndarray,
    H: np.ndarray,
    D: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    dt: float,
) -> list[_Filter]:
    """The hypothesis filters of a discrete plant ``(F, G, H, D)`` with noise ``(Q, R)``, in
    component order WF36, STP48, A8, N2, N25, PS3.

    Actuator ``i``: the state is augmented with a random-walk bias of that actuator, so the
    filter explains its bias. Sensor ``j``: the filter ignores that sensor.
    """
    n = F.shape[0]
    filters = []
    for i in range(3):
        Fa = np.block([[F, G[:, i : i + 1]], [np.zeros((1, n)), np.ones((1, 1))]])
        Ga = np.vstack([G, np.zeros((1, 3))])
        Ha = np.hstack([H, D[:, i : i + 1]])
        Qa = scipy.linalg.block_diag(Q, [[BIAS_WALK**2 * dt]])
        filters.append(_Filter(Fa, Ga, Ha, D, Qa, R, np.eye(3), dt))
    for j in range(3):
        keep = [k for k in range(3) if k != j]
        select = np.eye(3)[keep]
        filters.append(_Filter(F, G, H[keep], D[keep], Q, R[np.ix_(keep, keep)], select, dt))
    return filters


def scheduled_banks(config: EnvConfig) -> tuple[list[_Filter], ...]:
    """Per node of :func:`fdigym.envs.innovations.grid_nodes`, the nominal and hypothesis filters
    of the new engine linearized there (:func:`fdigym.envs.innovations.linear_model`, in the loop
    of ``config``), at its sample time and noise; the node at OP9 is the OP9 bank."""
    noise = config.noise
    key = (
        config.loop,
        config.dt,
        *(tuple(np.atleast_1d(v)) for v in (noise.sensor, noise.servo, noise.process)),
    )
    if key not in _SCHEDULED_BANKS:
        banks = []
        for op in grid_nodes():
            A, B, H, D = linear_model(float(op), 0.0, config.loop)
            sysd = control.ss(A, B, H, D).sample(config.dt, method="zoh")
            F, G = np.asarray(sysd.A), np.asarray(sysd.B)
            Q, R = plant_noise(config, G, D)
            nominal = _Filter(F, G, H, D, Q, R, np.eye(3), config.dt)
            banks.append([nominal, *plant_hypothesis_filters(F, G, H, D, Q, R, config.dt)])
        _SCHEDULED_BANKS[key] = tuple(banks)
    return _SCHEDULED_BANKS[key]


_SCHEDULED_BANKS: dict[tuple, tuple[list[_Filter], ...]] = {}


def _stack(systems: list[control.StateSpace], dt: float) -> control.StateSpace:
    A = scipy.linalg.block_diag(*[np.asarray(s.A) for s in systems])
    B = np.vstack([np.asarray(s.B) for s in systems])
    C = scipy.linalg.block_diag(*[np.asarray(s.C) for s in systems])
    D = np.vstack([np.asarray(s.D) for s in systems])
    return control.ss(A, B, C, D, dt)


class FICA(ResidualIsolator):
    """``fica``: range checks with persistence on the normalized innovations of one Kalman
    filter (FICA, Corley and Spang 1977, as cited in the paper's Sec. 1.3).

    Each channel's innovation is divided by its standard deviation; a channel fails its range
    check when the largest normalized innovation stays above the threshold for
    ``persistence`` samples, and FICA declares that *sensor*. What FICA cannot do, and the
    benchmark shows: it has no actuator hypothesis (an actuator fault is declared as the
    sensor whose innovation moved most), and a constant sensor bias is largely absorbed into
    the state estimate, so only its onset transient is seen (a small bias can pass unseen).
    """

    name = "fica"

    def __init__(self, **kwargs: Any):
        kwargs.setdefault("smoothing_time", 0.0)
        kwargs.setdefault("reference_time", REFERENCE_TIME)
        kwargs["task"] = Task.of(kwargs.get("task"))
        self.filter = nominal_filter(kwargs["task"].config)
        self._scale = 1.0 / np.sqrt(np.diag(self.filter.S))
        super().__init__(**kwargs)

    def residual_system(self) -> control.StateSpace:
        return self.filter.system

    def statistic(self, residual: np.ndarray) -> np.ndarray:
        return np.abs(residual * self._scale).max(axis=1)

    def decide(self, residual: np.ndarray, detected: np.ndarray) -> np.ndarray:
        channel = np.argmax(np.abs(residual * self._scale), axis=1)
        return np.where(detected, FIRST_SENSOR_DECLARATION + channel, KEEP_WATCHING)


class KalmanBank(ResidualIsolator):
    """``kalman-bank``: one nominal Kalman filter and six hypothesis filters (NASA style).

    Every filter's WSSR (``e' S^-1 e`` per degree of freedom) is low-pass smoothed and has
    its own threshold from fault-free episodes. Detection: the nominal filter's above its
    threshold for ``persistence`` samples. Isolation: the hypothesis whose filter stays
    consistent (its WSSR below its own threshold) and is the most consistent (smallest WSSR
    over threshold), once it has been so for ``settle_time``. When no hypothesis has been
    consistent ``fallback_time`` seconds after detection (a large fault drives the engine
    where the OP9 model is off), the least inconsistent one is declared. Sensor hypotheses
    drop their sensor; actuator hypotheses estimate their actuator's bias as a random walk
    (``BIAS_WALK`` per square-root second).
    """

    name = "kalman-bank"
    detection_column = 0

    def __init__(self, *, fallback_time: float = 2.0, **kwargs: Any):
        kwargs.setdefault("smoothing_time", 0.3)
        kwargs.setdefault("settle_time", 0.6)
        kwargs.setdefault("reference_time", REFERENCE_TIME)
        kwargs["task"] = Task.of(kwargs.get("task"))
        config = kwargs["task"].config
        self.filters = [nominal_filter(config), *hypothesis_filters(config)]
        self._sizes = [f.system.noutputs for f in self.filters]
        self._whiten = scipy.linalg.block_diag(*[f.whiten.T for f in self.filters])
        self._ends = np.cumsum(self._sizes)
        super().__init__(**kwargs)
        if not fallback_time >= 0:
            raise ValueError(f"fallback_time={fallback_time!r} must be >= 0 seconds")
        self.fallback_steps = int(round(fallback_time / self.dt))

    def residual_system(self) -> control.StateSpace:
        return _stack([f.system for f in self.filters], self.filters[0].system.dt)

    def _wssr_per_dof(self, innovations: np.ndarray) -> np.ndarray:
        squares = (innovations @ self._whiten) ** 2
        sums = np.add.reduceat(squares, np.r_[0, self._ends[:-1]], axis=1)
        return sums / np.asarray(self._sizes)

    def _filter(self, obs: np.ndarray, restart: np.ndarray) -> np.ndarray:
        # Smooth the WSSR, not the innovations: a persistent inconsistency is the evidence.
        v = np.asarray(obs, dtype=float)
        if restart.any():
            rows = np.flatnonzero(restart)
            self._bank.reset(v[rows], rows)
            self._smooth[rows] = 1.0
            self._above[rows] = 0
            self._age[rows] = 0
            self.restart_logic(rows)
        wssr = self._wssr_per_dof(self._bank.step(v))
        self._smooth = self.alpha * self._smooth + (1.0 - self.alpha) * wssr
        self._age += 1
        return self._smooth

    def _start(self, n: int) -> None:
        super()._start(n)
        self._smooth = np.ones((n, len(self.filters)))

    def statistic(self, residual: np.ndarray) -> np.ndarray:
        return residual

    def _allocate_logic(self, n: int) -> None:
        self._stable = StableCandidate(n, self.window)

    def restart_logic(self, rows: np.ndarray) -> None:
        self._stable.restart(rows)

    def decide(self, residual: np.ndarray, detected: np.ndarray) -> np.ndarray:
        ratio = residual[:, 1:] / self.threshold[1:]
        best = np.argmin(ratio, axis=1)
        long_detected = self._above[:, 0] >= self.persistence + self.fallback_steps
        consistent = (ratio[np.arange(len(best)), best] < 1.0) | long_detected
        stable = self._stable.update(best, detected & consistent)
        return np.where(stable, declare(best), KEEP_WATCHING)


class ScheduledKalmanBank(KalmanBank):
    """``kalman-bank-scheduled``: ``kalman-bank`` with its seven filters designed at the
    engine's power setting instead of at OP9: the nearest node of a grid every 0.25 over
    OP 1-9 (:func:`scheduled_banks`, a new engine's linearization in the watched loop, as
    ``glr-bank``); thresholds, smoothing and isolation logic as ``kalman-bank``'s. The power
    setting is a known controller input: the isolator asks the env for
    ``observe_operating_point`` and reads it from the observation's last entry.
    """

    #: The board's one line on this entry.
    description = (
        "kalman-bank with its seven filters designed at the engine's power setting instead "
        "of at OP9"
    )

    name = "kalman-bank-scheduled"
    observe_operating_point: ClassVar[bool] = True

    def __init__(self, **kwargs: Any):
        kwargs["task"] = Task.of(kwargs.get("task"))
        config = kwargs["task"].config
        # Whitened outputs (W e, W' W = S^-1): each node has its own innovation covariance.
        self._node_systems = [
            _stack([_whitened(f) for f in bank], config.dt) for bank in scheduled_banks(config)
        ]
        super().__init__(**kwargs)
        self._whiten = np.eye(self._whiten.shape[0])

    def _start(self, n: int) -> None:
        super()._start(n)
        self._bank = ScheduledFilterBank(self._node_systems, self.dt, n)

    def _observe(self, obs: np.ndarray, restart: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        obs = readings_with_operating_point(obs, self.name)
        if restart.any():
            rows = np.flatnonzero(restart)
            self._bank.set_nodes(rows, nearest_node(obs[rows, 6]))
        return super()._observe(obs[:, :6], restart)


def _whitened(f: _Filter) -> control.StateSpace:
    s = f.system
    return control.ss(s.A, s.B, f.whiten @ np.asarray(s.C), f.whiten @ np.asarray(s.D), s.dt)


class CusumGPV(GPVMagnitudeIsolator):
    """``cusum-gpv``: Page's CUSUM on the whitened GPV, the quickest-detection baseline.

    The GPV is whitened with its stationary covariance under the env's noise
    (:func:`fdigym.residuals.residual_covariance`). For each of the six steady-state
    reference directions ``d_j`` (whitened, unit length) and each sign, the CUSUM
    ``g <- max(0, g + mu (+-d_j' z) - mu^2 / 2)`` tests a mean shift of ``mu`` whitened units
    along that direction, on the low-pass smoothed GPV. Detection: the largest ``g`` above
    the threshold (``persistence`` 1). Isolation by direction: the steady-state direction
    logic of ``gps-direction`` (:class:`~fdigym.baselines.common.SteadyDirection`) on the
    smoothed GPV. The CUSUM that fired first is not a good isolator: a sensor fault's GPV
    starts along ``E_d`` before it settles on its line, and whitening brings some lines
    close. Page's CUSUM is first-order optimal for a known shift in white noise (Lorden); the
    GPV is filtered, hence colored, so the threshold is calibrated on fault-free episodes
    rather than set from ``e^h``.
    """

    name = "cusum-gpv"

    def __init__(self, *, shift: float = 1.0, settle_tolerance: float = 0.05, **kwargs: Any):
        if not shift > 0:
            raise ValueError(f"shift={shift!r} must be > 0 (whitened units)")
        self.shift = float(shift)
        self.settle_tolerance = float(settle_tolerance)
        kwargs.setdefault("persistence", 1)
        kwargs.setdefault("reference_time", REFERENCE_TIME)
        kwargs["task"] = Task.of(kwargs.get("task"))
        config = kwargs["task"].config
        noise = config.noise
        std = np.maximum(np.r_[noise.sensor, noise.servo], SENSOR_FLOOR)
        covariance = residual_covariance(
            gps_design.gpv_filter(),
            config.dt,
            std,
            linear_model_op9(),
            np.maximum(noise.process, PROCESS_FLOOR),
        )
        self._whiten = np.linalg.cholesky(np.linalg.inv(covariance))  # z = r @ W, W W' = S^-1
        directions = self._whiten.T @ gps_design.REFERENCE_DIRECTIONS
        self._directions = directions / np.linalg.norm(directions, axis=0)
        super().__init__(**kwargs)

    def _allocate_logic(self, n: int) -> None:
        self._g = np.zeros((n, 12))
        self._logic = SteadyDirection(n, self.window, self.settle_tolerance)

    def restart_logic(self, rows: np.ndarray) -> None:
        self._g[rows] = 0.0

    def statistic(self, residual: np.ndarray) -> np.ndarray:
        projection = (residual @ self._whiten) @ self._directions
        increments = self.shift * np.hstack([projection, -projection]) - 0.5 * self.shift**2
        self._g = np.maximum(self._g + increments, 0.0)
        return self._g.max(axis=1)

    def decide(self, residual: np.ndarray, detected: np.ndarray) -> np.ndarray:
        return self._logic.decide(residual, detected, self._age)
