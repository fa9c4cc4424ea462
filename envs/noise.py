"""The engine's noise: the standard deviations of its white noises (:class:`NoiseConfig`) and
each episode's noise stream (:func:`noise_key`), whose counter-based deviates
(:mod:`fdigym.envs.deviates`) are a pure function of the key."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fdigym.checks import real
from fdigym.envs import kernel


@dataclass(frozen=True)
class NoiseConfig:
    """Standard deviations of the white Gaussian noises, per unit (all zero: the paper).

    Parameters
    ----------
    sensor : float or sequence of 3 floats
        Noise on the sensed outputs ``y`` (N2, N25, PS3), per sample.
    servo : float or sequence of 3 floats
        Noise on the actuator servo-sensor readings ``u_d`` (WF36, STP48, A8), per sample.
    process : float or sequence of 2 floats
        Disturbance on the rotor torque balances, as a spectral density: the state
        increment over a step of ``dt`` seconds has standard deviation ``process * sqrt(dt)``.
    """

    sensor: float | Sequence[float] = 0.0
    servo: float | Sequence[float] = 0.0
    process: float | Sequence[float] = 0.0

    def __post_init__(self) -> None:
        for name, size in (("sensor", 3), ("servo", 3), ("process", 2)):
            given = getattr(self, name)
            values = list(given) if isinstance(given, (list, tuple, np.ndarray)) else [given]
            if len(values) not in (1, size):
                raise ValueError(f"noise {name}={given!r} must be one number or {size} numbers")
            stds = [real(f"noise {name}", v, low=0.0) for v in values]
            object.__setattr__(self, name, tuple(stds * (size // len(stds))))

    def kernel_config(self, dt: float, substeps: int) -> np.ndarray:
        """The float configuration vector of the kernel (:mod:`fdigym.envs.kernel`, ``C_*``)
        with the sample time and these noises (process noise per RK4 substep); the reward
        entries are zero."""
        cfg = np.zeros(kernel.N_CONFIG)
        cfg[kernel.C_DT] = dt
        cfg[kernel.C_SENSOR_STD : kernel.C_SENSOR_STD + 3] = self.sensor
        cfg[kernel.C_SERVO_STD : kernel.C_SERVO_STD + 3] = self.servo
        cfg[kernel.C_PROCESS_STD : kernel.C_PROCESS_STD + 2] = np.asarray(self.process) * np.sqrt(
            dt / substeps
        )
        cfg[kernel.C_NOISY_READINGS] = any(self.sensor) or any(self.servo)
        return cfg

    @property
    def is_zero(self) -> bool:
        """True when every noise is off (the paper's conditions)."""
        return not any(any(getattr(self, name)) for name in ("sensor", "servo", "process"))


def noise_key(seed: int) -> np.uint64:
    """The noise stream of an episode with ``seed`` (a non-negative integer): its counter-based
    deviates (:func:`fdigym.envs.deviates.normal_pair`) are a pure function of this key."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed={seed!r} must be a non-negative integer")
    return np.random.SeedSequence([int(seed), _NOISE_STREAM]).generate_state(1, np.uint64)[0]


_NOISE_STREAM = 0x6E6F697365  # "noise": keeps noise keys apart from other uses of a seed
