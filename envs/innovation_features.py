"""The innovation features: the env's ``innovations`` observation and the input of the
learned isolators that read it.

Features of the whitened innovations of the scheduled new-engine Kalman filter
(:mod:`fdigym.envs.innovations`, the design of ``glr-bank``; the power setting is a known
input, read from the observation's last entry), after a start-up reference of the readings
whose trim is unknown; ready once the reference is learned. Per sample,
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

Every feature is free of physical units and whitened by the env's noise (the filter is
designed for at least the default noise of ``GE21-v0``), and starts from zero after the
reference; every row is computed at once by the compiled kernel
:func:`innovation_features_step`.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from fdigym._jit import compiled
from fdigym.envs.config import DEFAULT_NOISE, EnvConfig
from fdigym.envs.innovations import nearest_node, scheduled_filters, stacked_design, whiten_sample
from fdigym.envs.reference import REFERENCE_TIME, StartupReference
from fdigym.isolation import readings_with_operating_point

#: Time constants (s) of the weighted means of the innovation features.
TIME_CONSTANTS = (0.1, 0.3, 1.0, 3.0, 10.0)
#: Periods (s) at which the innovations are demodulated (geometric, ratio sqrt 2), and the
#: time constant (s) of the demodulated means: a sine's signature is a sine of its period.
SINE_PERIODS = (1.0, 1.4, 2.0, 2.8, 4.0)
DEMODULATION_TIME_CONSTANT = 2.0
#: Samples of exact repetition at which the stale-reading feature saturates.
STALE_CAP = 10
#: Entries per sample (module docstring).
INNOVATION_FEATURES = 3 + 9 * len(TIME_CONSTANTS) + 6 * len(SINE_PERIODS) + 6 + 1


@compiled(allocates=True)
def innovation_features_step(
    rows,
    v,
    node,
    count,
    ref,
    q,
    means,
    moments,
    demodulated,
    last,
    run,
    Aq,
    By,
    Bu,
    Cq,
    Du,
    W,
    referenced,
    reference_steps,
    alphas,
    gains,
    noisy,
    omegas,
    demod_alpha,
    demod_gain,
    out,
    ready,
):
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
    operating point ``(n, 7)``, for the loop, sample time and noise of a validated
    :class:`~fdigym.envs.config.EnvConfig` (``None``: the env's defaults). The env's
    ``innovations`` observation mode is this stream's output."""

    features = INNOVATION_FEATURES

    def __init__(self, config: EnvConfig | None = None):
        self.config = EnvConfig() if config is None else config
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
            for state in (
                self._count,
                self._ref,
                self._q,
                self._means,
                self._moments,
                self._demodulated,
                self._run,
            ):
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
