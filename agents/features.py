"""What a learned isolator sees at each sample: the streams that turn each row's observations
into a classifier's input, and say when that input is ready for a declaration (the warm-up of
the stopping rule).

* :class:`WindowStream`: the last ``window`` observations of the row; ready once ``window``
  samples of the episode have arrived, so that no declaration comes from a window padded with
  copies of the first observation (such windows carried the threshold in the first wave).
  The readings whose trim is unknown (:func:`referenced_readings`) can be read against the
  row's start-up reference (ready once it is learned too): an aged engine in open loop reads
  off its trim from the first sample, which closed-loop training never shows (before the
  reference, ``cnn-raw``, ``tcn-both`` and ``minirocket-raw`` declared at the first full
  window in every fault-free open-loop episode of an engine aged 0.3-1, and in none of a new
  engine's).
  Entries that grow with the noise (readings, the GPV and its norm) are scaled by
  :func:`noise_gain`, so that a noisier env than the training one reads at the training noise
  (the same signal-to-noise ratio); at the training noise the gain is 1.
* :class:`~fdigym.envs.innovation_features.InnovationStream`, the env's ``innovations``
  observation (its module says what it holds); ready once its reference is learned.

* :class:`GLRStream`: the log-likelihood-ratio statistics of ``glr-bank``'s test (a bank of
  :data:`GLR_FEATURE_BANK`'s sparser onsets, about half its cost: 6.8 against 13.0 us per
  engine-step at 256 rows, one run),
  per component and fault profile: ``log(1 + Lambda_cf)`` (:data:`GLR_PROFILES` per
  component), then the bank's stale-data flag of each sensor (its reading repeated exactly for
  ``flatline_samples`` samples; 3) and the operating point (1); ready once the bank's reference
  is learned.

Every feature is free of physical units, and its fault-free law is the same in every
configuration where the linear model holds (whitened by the env's noise), so that a loop or
noise level the classifier was not trained on does not read as a fault by itself. The filter
is designed for at least the default noise of ``GE21-v0`` (the training noise): a quieter env
(the noise-free ``paper`` suite) gives smaller features, not whitened rounding errors. The
features start from zero after the reference (the fault-free mean), so early samples are not
padded copies either. Every stream works on every row at once.
"""

from __future__ import annotations

import json

import numpy as np

from fdigym.baselines.glr import GLRBank
from fdigym.envs.config import DEFAULT_NOISE, EnvConfig
from fdigym.envs.reference import StartupReference
from fdigym.envs.task import Task
from fdigym.isolation import FIRST_SENSOR_DECLARATION

#: The GLR bank behind :class:`GLRStream`: ``glr-bank``'s 5 s candidate windows with onsets
#: every 0.2 s instead of 0.1 s (half the cost; on 700 validation episodes its own decisions
#: reached balanced accuracy 0.974 against 0.976; 3 s windows: 0.966); its step, 2 s ramp,
#: drift and three sine profiles.
GLR_FEATURE_BANK = {"window": 5.0, "onset_stride": 0.2}
GLR_PROFILES = 6
GLR_FEATURES = 6 * GLR_PROFILES + 3 + 1
#: The name of :class:`GLRStream`'s computation, which isolators reading it declare
#: (``shares_stream``) so that the harness runs them together.
GLR_FEATURES_STREAM = "glr-features"


def noise_gain(obs_mode: str, config: EnvConfig | None = None) -> np.ndarray:
    """Per entry of an ``obs_mode`` observation, the ratio of the training noise (the default
    of ``GE21-v0``) to the env's: sensor noise for the sensed outputs and the GPV entries
    ``p1 p2 p3 |p|``, servo noise for the actuator readings, at most 1 (a quieter env is not
    amplified); 1 for the GPV's angles, whose law under noise does not depend on its level."""
    noise = (config or EnvConfig()).noise

    def ratio(actual: tuple[float, ...], default: float) -> np.ndarray:
        actual_ = np.asarray(actual, dtype=float)
        return np.where(actual_ > default, default / np.maximum(actual_, 1e-300), 1.0)

    sensors, servos = (
        ratio(noise.sensor, DEFAULT_NOISE["sensor"]),
        ratio(noise.servo, DEFAULT_NOISE["servo"]),
    )
    raw = np.r_[sensors, servos]
    gpv = np.r_[np.full(4, sensors.mean()), np.ones(8)]
    return {"raw": raw, "gpv": gpv, "both": np.r_[raw, gpv]}[obs_mode].astype(np.float32)


def referenced_readings(obs_mode: str, config: EnvConfig | None = None) -> np.ndarray:
    """Which entries of an ``obs_mode`` observation a :class:`WindowStream` reads against its
    start-up reference: the readings whose trim is unknown in the env's loop
    (:meth:`~fdigym.envs.reference.StartupReference.unknown_trims`), never the GPV's
    entries (a residual, zero at any trim)."""
    loop = (config or EnvConfig()).loop
    raw = StartupReference.unknown_trims(loop)
    return {"raw": raw, "gpv": np.zeros(12, bool), "both": np.r_[raw, np.zeros(12, bool)]}[obs_mode]


class WindowStream:
    """Rolling windows ``(n, window, obs_dim)`` of each row's observations times ``gain``
    (a new episode's window starts filled with its first observation and is not ready until
    full).

    With ``referenced`` entries (a mask over the observation) and ``reference_steps`` above
    0, those entries are read as deviations from the row's start-up reference
    (:class:`~fdigym.envs.reference.StartupReference`: their mean over the episode's first
    ``reference_steps`` samples, frozen afterwards) and the window is not ready until the
    reference is learned: an aged engine's readings whose trim is unknown (in open loop its
    sensed outputs, which closed loop regulates to their set points) then carry no offset
    the training loop never showed.
    """

    def __init__(
        self,
        window: int,
        features: int,
        gain: np.ndarray | None = None,
        referenced: np.ndarray | None = None,
        reference_steps: int = 0,
    ):
        self.window = int(window)
        self.features = int(features)
        self.gain = (
            np.ones(self.features, np.float32) if gain is None else np.asarray(gain, np.float32)
        )
        self.referenced = (
            np.zeros(self.features, bool) if referenced is None else np.asarray(referenced, bool)
        )
        if self.referenced.shape != (self.features,):
            raise ValueError(
                f"referenced has shape {self.referenced.shape}; expected ({self.features},)"
            )
        self.reference_steps = int(reference_steps) if self.referenced.any() else 0

    def reset(self, n: int) -> None:
        self._buffer = np.zeros((n, self.window, self.features), dtype=np.float32)
        self._count = np.zeros(n, dtype=np.int64)
        self._reference = StartupReference(n, self.reference_steps, self.referenced)

    def update(self, obs: np.ndarray, restart: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Add a sample to every row (``restart`` rows begin a new episode with it); the
        windows and which rows are ready."""
        obs = np.asarray(obs, dtype=np.float32) * self.gain
        self._buffer[:, :-1] = self._buffer[:, 1:]
        self._buffer[:, -1] = obs
        if restart.any():
            self._buffer[restart] = obs[restart, None, :]
            self._count[restart] = 0
        self._count += 1
        ready = self._count >= max(self.window, self.reference_steps)
        if not self.reference_steps:
            return self._buffer, ready
        self._reference.update(obs, restart)
        return self._buffer - self._reference.reference[:, None, :].astype(np.float32), ready


class GLRStream:
    """GLR features ``(n, 1, GLR_FEATURES)`` of raw observations with the operating point
    ``(n, 7)`` (module docstring), for the loop, sample time and noise of ``task``'s env: the
    statistics of a :class:`~fdigym.baselines.glr.GLRBank` that never declares by itself
    (threshold infinite), designed for that configuration."""

    features = GLR_FEATURES

    def __init__(self, task: Task | dict | None = None):
        task = Task.of(task)
        self.bank = GLRBank(threshold=np.inf, task=task, **GLR_FEATURE_BANK)
        #: What the stream computes (:class:`~fdigym.isolation.SharedStream`): isolators
        #: reading GLR features of the same configuration share one computation of them.
        self.key = f"{GLR_FEATURES_STREAM} " + json.dumps(
            {"bank": GLR_FEATURE_BANK, "env": task.env_kwargs}, sort_keys=True, default=str
        )
        if self.bank.n_profiles != GLR_PROFILES:
            raise ValueError(
                f"the GLR feature bank has {self.bank.n_profiles} fault profiles; the "
                f"features' layout (GLR_PROFILES) has {GLR_PROFILES}"
            )

    def reset(self, n: int) -> None:
        self.bank.reset(n)
        self._out = np.zeros((n, GLR_FEATURES), dtype=np.float32)

    def retire(self, rows: np.ndarray) -> None:
        """Rows (mask ``(n,)``) no longer needed: the bank stops computing them."""
        self.bank.retire(rows)

    def ready_after(self, samples: np.ndarray) -> np.ndarray:
        """Rows ready after ``samples`` samples of their episode: the bank's reference is
        learned."""
        return np.asarray(samples) > self.bank.reference_steps

    def update(self, obs: np.ndarray, restart: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Add a sample to every row (``restart`` rows begin a new episode with it); the
        features and which rows are ready."""
        action = self.bank.act(obs, restart)
        n = len(action)
        self._out[:, : 6 * GLR_PROFILES] = np.log1p(self.bank.profile_statistics.reshape(n, -1))
        stale = action[:, None] == FIRST_SENSOR_DECLARATION + np.arange(3)
        self._out[:, 6 * GLR_PROFILES : 6 * GLR_PROFILES + 3] = stale
        self._out[:, -1] = obs[:, 6]
        return self._out[:, None, :].copy(), self.bank.referenced
