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
* :class:`InnovationStream`: features of the whitened innovations of the scheduled new-engine
  Kalman filter (:mod:`fdigym.innovations`, the design of ``glr-bank``; the power setting is a
  known input, read from the observation's last entry), after a start-up reference of the
  readings whose trim is unknown; ready once the reference is learned. Per sample,
  :data:`INNOVATION_FEATURES` entries:

  - the whitened innovation ``eps`` (3);
  - its exponentially weighted means with time constants :data:`TIME_CONSTANTS` (0.1, 0.3,
    1, 3 and 10 s), each divided by its fault-free deviation so that it is a z-score (3 per
    scale): matched filters of mean shifts of every duration;
  - the weighted means of ``eps_i eps_j - delta_ij`` over the same scales (6 per scale):
    the energy and direction of zero-mean signatures (sines);
  - the innovations demodulated at the periods :data:`SINE_PERIODS` (1 to 4 s): weighted
    means over 2 s of ``eps cos(w t)`` and ``eps sin(w t)`` as z-scores (6 per period), the
    matched filters of a sine fault of unknown phase, which a plain mean averages away;
  - per reading, how many samples in a row it has repeated exactly, capped at 10 and divided
    by 10 (6): a held (stuck) reading, which moves no mean (0 for readings the env does not
    make noisy, which repeat at rest);
  - the operating point (1), also while the reference is being learned (the rest is 0).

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
padded copies either. Both streams work on every row at once (the compiled kernel
:func:`innovation_features_step` for the innovations).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from fdigym._jit import compiled
from fdigym.baselines.common import StartupReference
from fdigym.baselines.glr import GLRBank
from fdigym.envs.config import DEFAULT_NOISE, EnvConfig
from fdigym.innovations import nearest_node, scheduled_filters, stacked_design, whiten_sample
from fdigym.isolation import FIRST_SENSOR_DECLARATION, readings_with_operating_point

#: Time constants (s) of the weighted means of the innovation features.
TIME_CONSTANTS = (0.1, 0.3, 1.0, 3.0, 10.0)
#: Periods (s) at which the innovations are demodulated (geometric, ratio sqrt 2), and the
#: time constant (s) of the demodulated means: a sine's signature is a sine of its period.
SINE_PERIODS = (1.0, 1.4, 2.0, 2.8, 4.0)
DEMODULATION_TIME_CONSTANT = 2.0
#: Samples of exact repetition at which the stale-reading feature saturates.
STALE_CAP = 10
#: Start-up reference (s) of the innovation stream: suites keep fault onsets at 1 s or later.
REFERENCE_TIME = 0.8
INNOVATION_FEATURES = 3 + 9 * len(TIME_CONSTANTS) + 6 * len(SINE_PERIODS) + 6 + 1
#: The GLR bank behind :class:`GLRStream`: ``glr-bank``'s 5 s candidate windows with onsets
#: every 0.2 s instead of 0.1 s (half the cost; on 700 validation episodes its own decisions
#: reached balanced accuracy 0.974 against 0.976; 3 s windows: 0.966); its step, 2 s ramp,
#: drift and three sine profiles.
GLR_FEATURE_BANK = {"window": 5.0, "onset_stride": 0.2}
GLR_PROFILES = 6
GLR_FEATURES = 6 * GLR_PROFILES + 3 + 1


def noise_gain(obs_mode: str, env_kwargs: dict | None = None) -> np.ndarray:
    """Per entry of an ``obs_mode`` observation, the ratio of the training noise (the default
    of ``GE21-v0``) to the env's: sensor noise for the sensed outputs and the GPV entries
    ``p1 p2 p3 |p|``, servo noise for the actuator readings, at most 1 (a quieter env is not
    amplified); 1 for the GPV's angles, whose law under noise does not depend on its level."""
    noise = EnvConfig.from_kwargs(**dict(env_kwargs or {})).noise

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


def referenced_readings(obs_mode: str, env_kwargs: dict | None = None) -> np.ndarray:
    """Which entries of an ``obs_mode`` observation a :class:`WindowStream` reads against its
    start-up reference: the readings whose trim is unknown in the env's loop
    (:meth:`~fdigym.baselines.common.StartupReference.unknown_trims`), never the GPV's
    entries (a residual, zero at any trim)."""
    loop = EnvConfig.from_kwargs(**dict(env_kwargs or {})).loop
    raw = StartupReference.unknown_trims(loop)
    return {"raw": raw, "gpv": np.zeros(12, bool), "both": np.r_[raw, np.zeros(12, bool)]}[obs_mode]


class WindowStream:
    """Rolling windows ``(n, window, obs_dim)`` of each row's observations times ``gain``
    (a new episode's window starts filled with its first observation and is not ready until
    full).

    With ``referenced`` entries (a mask over the observation) and ``reference_steps`` above
    0, those entries are read as deviations from the row's start-up reference
    (:class:`~fdigym.baselines.common.StartupReference`: their mean over the episode's first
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


@compiled(allocates=True)
def innovation_features_step(
    rows, v, node, count, ref, q, means, moments, demodulated, last, run,
    Aq, By, Bu, Cq, Du, W, referenced, reference_steps, alphas, gains, noisy,
    omegas, demod_alpha, demod_gain, out, ready,
):  # fmt: skip
    """One sample of the ``rows`` of :class:`InnovationStream` (see the module docstring for
    the layout of ``out``); ``ready`` is False while the row's reference is being learned."""
    eps = np.empty(3)
    n_scales = alphas.shape[0]
    for i in rows:
        k = count[i]
        count[i] = k + 1
        for j in range(6):
            run[i, j] = run[i, j] + 1 if k > 0 and v[i, j] == last[i, j] else 0
            last[i, j] = v[i, j]
        ready[i] = whiten_sample(
            i, k, v, node[i], ref, q, Aq, By, Bu, Cq, Du, W, referenced, reference_steps, eps
        )
        if not ready[i]:
            out[i] = 0.0
            out[i, out.shape[1] - 1] = v[i, 6]
            continue
        col = 0
        for r in range(3):
            out[i, col] = eps[r]
            col += 1
        for s in range(n_scales):
            a = alphas[s]
            for r in range(3):
                means[i, s, r] += a * (eps[r] - means[i, s, r])
                out[i, col] = means[i, s, r] * gains[s]
                col += 1
        for s in range(n_scales):
            a = alphas[s]
            m = 0
            for r in range(3):
                for c in range(r, 3):
                    x = eps[r] * eps[c] - (1.0 if r == c else 0.0)
                    moments[i, s, m] += a * (x - moments[i, s, m])
                    out[i, col] = moments[i, s, m] * gains[s]
                    col += 1
                    m += 1
        t = k - reference_steps
        for f in range(omegas.shape[0]):
            c, sn = np.cos(omegas[f] * t), np.sin(omegas[f] * t)
            for r in range(3):
                demodulated[i, f, r] += demod_alpha * (eps[r] * c - demodulated[i, f, r])
                demodulated[i, f, 3 + r] += demod_alpha * (eps[r] * sn - demodulated[i, f, 3 + r])
                out[i, col] = demodulated[i, f, r] * demod_gain
                out[i, col + 1] = demodulated[i, f, 3 + r] * demod_gain
                col += 2
        for j in range(6):
            out[i, col] = noisy[j] * min(run[i, j], STALE_CAP) / STALE_CAP
            col += 1
        out[i, col] = v[i, 6]


class InnovationStream:
    """Innovation features ``(n, 1, INNOVATION_FEATURES)`` of raw observations with the
    operating point ``(n, 7)``, for the loop, sample time and noise of ``env_kwargs`` (or of
    a validated :class:`~fdigym.envs.config.EnvConfig`). The env's ``innovations``
    observation mode is this stream's output."""

    features = INNOVATION_FEATURES

    def __init__(self, env_kwargs: dict | EnvConfig | None = None):
        self.config = (
            env_kwargs
            if isinstance(env_kwargs, EnvConfig)
            else EnvConfig.from_kwargs(**dict(env_kwargs or {}))
        )
        noise = self.config.noise
        floored = type(noise)(
            **{k: np.maximum(getattr(noise, k), v).tolist() for k, v in DEFAULT_NOISE.items()}
        )
        design = replace(self.config, noise=floored)
        self._design = stacked_design(scheduled_filters(design))
        self._referenced = StartupReference.unknown_trims(self.config.loop)
        self._reference_steps = StartupReference.steps_for(REFERENCE_TIME, self.config.dt)
        self._alphas = self.config.dt / np.asarray(TIME_CONSTANTS)
        # A unit white sequence's weighted mean has variance alpha / (2 - alpha).
        self._gains = np.sqrt((2.0 - self._alphas) / self._alphas)
        self._omegas = 2 * np.pi * self.config.dt / np.asarray(SINE_PERIODS)
        self._demod_alpha = self.config.dt / DEMODULATION_TIME_CONSTANT
        # eps cos(wt) of a unit white eps has variance 1/2.
        self._demod_gain = float(np.sqrt(2 * (2 - self._demod_alpha) / self._demod_alpha))
        # A noise-free reading repeats at rest: its repetitions say nothing.
        self._noisy = np.r_[
            np.broadcast_to(np.asarray(noise.sensor, dtype=float), 3) > 0,
            np.broadcast_to(np.asarray(noise.servo, dtype=float), 3) > 0,
        ].astype(float)

    def reset(self, n: int) -> None:
        scales = len(TIME_CONSTANTS)
        self._node = np.zeros(n, dtype=np.int64)
        self._count = np.zeros(n, dtype=np.int64)
        self._ref = np.zeros((n, 6))
        self._q = np.zeros((n, 2))
        self._means = np.zeros((n, scales, 3))
        self._moments = np.zeros((n, scales, 6))
        self._demodulated = np.zeros((n, len(SINE_PERIODS), 6))
        self._last = np.zeros((n, 6))
        self._run = np.zeros((n, 6), dtype=np.int64)
        self._out = np.zeros((n, INNOVATION_FEATURES))
        self._ready = np.zeros(n, dtype=np.bool_)
        self._all = np.arange(n)

    def update(
        self, obs: np.ndarray, restart: np.ndarray, rows: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Add a sample to every row, or to ``rows`` only (``restart`` rows begin a new
        episode with it; the other rows' ``obs`` are not read); the features and which rows
        are ready."""
        obs = readings_with_operating_point(obs, "innovation features")
        if restart.any():
            restarted = np.flatnonzero(restart)
            self._node[restarted] = nearest_node(obs[restarted, 6])
            for state in (self._count, self._ref, self._q, self._means, self._moments,
                          self._demodulated, self._run):  # fmt: skip
                state[restarted] = 0
        innovation_features_step(
            self._all if rows is None else np.asarray(rows, dtype=np.int64),
            np.ascontiguousarray(obs),
            self._node,
            self._count,
            self._ref,
            self._q,
            self._means,
            self._moments,
            self._demodulated,
            self._last,
            self._run,
            *self._design,
            self._referenced,
            self._reference_steps,
            self._alphas,
            self._gains,
            self._noisy,
            self._omegas,
            self._demod_alpha,
            self._demod_gain,
            self._out,
            self._ready,
        )
        return self._out[:, None, :].astype(np.float32), self._ready.copy()


class GLRStream:
    """GLR features ``(n, 1, GLR_FEATURES)`` of raw observations with the operating point
    ``(n, 7)`` (module docstring), for the loop, sample time and noise of ``env_kwargs``: the
    statistics of a :class:`~fdigym.baselines.glr.GLRBank` that never declares by itself
    (threshold infinite), designed for that configuration."""

    features = GLR_FEATURES

    def __init__(self, env_kwargs: dict | None = None):
        self.bank = GLRBank(threshold=np.inf, env_kwargs=env_kwargs, **GLR_FEATURE_BANK)
        if self.bank.n_profiles != GLR_PROFILES:
            raise ValueError(
                f"the GLR feature bank has {self.bank.n_profiles} fault profiles; the "
                f"features' layout (GLR_PROFILES) has {GLR_PROFILES}"
            )

    def reset(self, n: int) -> None:
        self.bank.reset(n)
        self._out = np.zeros((n, GLR_FEATURES), dtype=np.float32)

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
