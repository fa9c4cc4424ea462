"""The genie reference on the board: ``limit``, a decision rule that knows more than any
isolator, scored with the entries' rule, and each episode's isolation SNR.

It knows the episode's operating point and engine age, and the time profile of its fault:
shape, onset, ramp time, period (of the first fault where an episode has several). It does
not know the faulty component or the amplitude (magnitude, drift rate, a stuck actuator's
position). It declares once, at the last sample within the suite's deadline of onset (the
entries' last chance), from the readings up to that sample:

* For every component ``c``, the hypothesis "the fault of this profile acts on ``c``" is
  simulated on the nonlinear engine the suite runs (its loop, regulator, saturations and
  the episode's age; noise free) and compared with the episode's readings through the
  whitened innovations of a steady-state Kalman filter at the episode's operating point and
  age (:mod:`fdigym.envs.innovations`): ``J_c(a) = sum |eps(readings) - eps(simulated(c, a))|^2``
  over the samples from onset. The amplitude is maximized out: a Gauss-Newton search on the
  simulations, started at the linear least-squares amplitude. ``J_c`` is twice the negative
  log-likelihood of ``c`` up to a constant, so ``argmin_c J_c`` is the maximum-likelihood
  component (equal priors).
* A stuck or dead sensor is what it is: its reading is replaced and loses its noise. Where
  the configuration's noise on that sensor is not zero, the hypothesis holds exactly when the
  reading stays constant from onset (at the dead value, for a dead sensor), and it then
  outweighs every hypothesis under which the reading is noisy; otherwise it is excluded.

``limit`` never declares in a fault-free episode (it knows there is no fault), so it is
correct on every fault-free episode and on every faulty one whose maximum-likelihood
component is right: it bounds every entry in expectation, but no causal isolator can reach
it (the onset is what it knows most). Its records keep, per episode, the likelihood ratio
``G = J_none - min_c J_c`` against no fault and the log posterior odds of its choice against
the true component. The causal references are :mod:`fdigym.benchmarks.causal_limit`'s.

Each episode's isolation SNR is :func:`fdigym.benchmarks.snr.isolation_snr`.
"""

from __future__ import annotations

import hashlib
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from fdigym import __version__
from fdigym.benchmarks.scoring import column_metrics, declaration_columns
from fdigym.benchmarks.snr import REPLACING, isolation_snr
from fdigym.benchmarks.suites import Suite
from fdigym.envs.config import EnvConfig
from fdigym.envs.core import Episode
from fdigym.envs.episodes import standard_options
from fdigym.envs.ge21 import ACTUATORS, COMPONENTS
from fdigym.envs.ge21_env import simulate_observations
from fdigym.envs.innovations import (
    InnovationFilter,
    fault_free_readings,
    innovation_filter,
    signatures,
    whitened_innovations,
)
from fdigym.faults import DEAD_VALUE, Fault
from fdigym.metrics import last_sample_within

#: The genie reference.
LIMIT = "limit"
#: Episodes decided per batch at most (memory stays bounded for any suite size).
CHUNK = 128
#: Memory the limits may use, in bytes: the batch size is chosen to fit, and an episode too
#: long to fit alone is refused.
MEMORY_BYTES = 2 * 2**30
#: Bytes per sample of an episode of a batch (its readings, its six components' simulations
#: and their innovations).
SAMPLE_BYTES = 1024
#: Gauss-Newton steps of the amplitude search, and the relative finite-difference step.
NEWTON_STEPS, DIFFERENCE = 4, 0.05
#: A search stops where its step is below this fraction of the amplitude (the linear
#: regime, where the linear least-squares amplitude is the answer already).
TOLERANCE = 1e-3
#: Largest amplitude searched, per unit (readings saturate at 1 per unit).
AMPLITUDE_LIMIT = 2.0
#: The amplitude parameter of each shape with one (stuck: the held position, actuators only).
AMPLITUDE = {"bias": "magnitude", "ramp": "magnitude", "sine": "magnitude", "drift": "rate"}
#: The noise of the hypotheses' simulations (none: the readings' noise is the likelihood's).
NO_NOISE = {"sensor": 0.0, "servo": 0.0, "process": 0.0}


@dataclass
class LimitEpisode:
    """One episode as the limits see it: its profile, window, design and innovations."""

    episode: Episode
    fault: Fault  # the profile: the first fault, or a decoy in a fault-free episode
    faulty: bool
    first: int  # first sample at or after onset
    last: int  # last sample within the deadline (the declaration's)
    design: InnovationFilter
    trim: np.ndarray
    eps: np.ndarray  # whitened innovations of the readings, samples first..last
    readings: np.ndarray
    unit: np.ndarray  # linearized signatures (6, samples first..last, 3) of the unit profile


def limit_bounds(suite: Suite, progress: Callable[[int], None] | None = None) -> dict:
    """The suite's ``limit`` entry of ``results.json`` (``"status": "bound"``): metrics from
    per-episode records scored as an isolator's, and per episode the likelihood ratio
    ``statistic``, the ``log_odds`` of its choice against the true component and the
    isolation ``snr``."""
    config = replace(suite.config, obs_mode="raw")
    batch = _batch_size(config.max_steps + 1)  # refused before any array is made
    prior = AmplitudePrior.of(suite)
    component, statistic, log_odds, snr, last = [], [], [], [], []
    for start in range(0, len(suite.episodes), batch):
        part = list(range(start, min(start + batch, len(suite.episodes))))
        episodes = _observe(suite, config, [suite.episodes[k] for k in part])
        best, g, odds = _decide(episodes, config, suite.env_kwargs, prior)
        component += best
        statistic += g
        log_odds += odds
        snr += [
            isolation_snr(e.episode.faults[0], e.design, e.unit, e.first, e.last, config.dt)
            if e.faulty
            else None
            for e in episodes
        ]
        last += [e.last for e in episodes]
        if progress is not None:
            progress(len(part))
    faulty = [bool(e.faults) for e in suite.episodes]
    columns = declaration_columns(suite, config, faulty, component, last)
    return {
        "status": "bound",
        "name": LIMIT,
        "metrics": column_metrics(suite, columns, float("nan")),
        "episodes": {
            **columns,
            "statistic": [finite(g) for g in statistic],
            "log_odds": [finite(x) if f else None for x, f in zip(log_odds, faulty, strict=True)],
            "snr": snr,
        },
    }


def finite(x: float) -> float:
    """``x`` within JSON's numbers (a decisive hypothesis's infinite ratio as 1e300)."""
    return float(np.nan_to_num(x, nan=0.0, posinf=1e300, neginf=-1e300))


def limits_code_digest(*modules: str) -> str:
    """SHA-256 of the code a reference's calibration runs (the engine, its faults, the filter,
    this module and ``modules``), so that a cached threshold is never one of other code."""
    names = (
        *modules,
        __name__,
        "fdigym.envs.innovations",
        "fdigym.faults",
        "fdigym.envs.kernel",
        "fdigym.envs.ge21",
    )
    text = "".join(Path(sys.modules[n].__file__).read_text() for n in names)
    return hashlib.sha256((__version__ + text).encode()).hexdigest()


def decoy_fault(suite: Suite, seed: int) -> Fault:
    """The profile a reference tests in a fault-free episode of seed ``seed``: the first
    fault of one of ``suite``'s faulty episodes, drawn by the seed (a fault of the standard
    generator for a suite without faults)."""
    pool = decoy_pool(suite)
    rng = np.random.default_rng([int(seed), 7])
    if pool:
        return pool[int(rng.integers(len(pool)))]
    return Fault.from_dict(
        standard_options(int(seed), int(rng.integers(6)))["faults"][0], COMPONENTS
    )


def decoy_pool(suite: Suite) -> list[Fault]:
    return [e.faults[0] for e in suite.episodes if e.faults]


def _observe(suite: Suite, config: EnvConfig, episodes: Sequence[Episode]) -> list[LimitEpisode]:
    """The episodes' readings (as the entries see them) and what the limits know of each."""
    dt = config.dt
    profiles = []
    for e in episodes:
        fault = e.faults[0] if e.faults else decoy_fault(suite, e.seed)
        onset = min(fault.onset, config.episode_seconds - dt)
        first = int(np.ceil(onset / dt - 1e-9))
        last = min(last_sample_within(onset, suite.deadline_s, dt), config.max_steps)
        profiles.append((replace(fault, onset=onset), first, last))
    steps = max(p[2] for p in profiles)
    obs = simulate_observations(
        len(episodes),
        seed=[e.seed for e in episodes],
        steps=steps,
        options=[e.options for e in episodes],
        **{**suite.env_kwargs, "obs_mode": "raw"},
    ).astype(float)
    out = []
    for e, (fault, first, last), readings in zip(episodes, profiles, obs, strict=True):
        op, age = e.operating_point, e.deterioration
        design = episode_design(op, age, config)
        trim = fault_free_readings(op, age, config.loop)
        eps = whitened_innovations(design, readings[: last + 1] - trim)[first:]
        unit = signatures(design, unit_profile(fault, last + 1, dt))[:, first:]
        out.append(
            LimitEpisode(
                e,
                fault,
                bool(e.faults),
                first,
                last,
                design,
                trim,
                eps,
                readings[: last + 1],
                unit,
            )
        )
    return out


_DESIGNS: dict[tuple, InnovationFilter] = {}


def episode_design(op: float, age: float, config: EnvConfig) -> InnovationFilter:
    """The steady-state Kalman filter of an episode's operating point and age under
    ``config`` (its loop, sample time and noise), cached."""
    noise = config.noise
    key = (op, age, config.loop, config.dt, noise.sensor, noise.servo, noise.process)
    if key not in _DESIGNS:
        if len(_DESIGNS) > 4096:
            _DESIGNS.clear()
        _DESIGNS[key] = innovation_filter(op, age, config)
    return _DESIGNS[key]


def _decide(
    episodes: Sequence[LimitEpisode],
    config: EnvConfig,
    env_kwargs: dict,
    prior: AmplitudePrior,
) -> tuple[list[str], list[float], list[float]]:
    """Per episode, the most probable component, the likelihood ratio ``G`` and the log
    posterior odds of that component against the true one (0 where it is the true one)."""
    n, m = len(episodes), len(COMPONENTS)
    cost = np.full((n, m), np.inf)  # J_c at the best amplitude
    log_posterior = np.full((n, m), -np.inf)
    searched = []  # (episode, component) whose amplitude is searched
    fixed = []  # (episode, component, hypothesis fault) without a free parameter
    for i, e in enumerate(episodes):
        shape = e.fault.shape
        for c, name in enumerate(COMPONENTS):
            if shape in REPLACING and name not in ACTUATORS:
                j = c - len(ACTUATORS)
                held = e.readings[e.first :, j]
                if config.noise.sensor[j] > 0.0:
                    constant = bool(np.all(held == held[0]))
                    if shape == "dead":
                        constant = constant and held[0] == DEAD_VALUE
                    cost[i, c] = -np.inf if constant else np.inf
                    log_posterior[i, c] = np.inf if constant else -np.inf
                    continue
                value = DEAD_VALUE if shape == "dead" else float(held[0])
                fixed.append((i, c, hypothesis_fault(e.fault, name, value)))
            elif shape == "dead":
                fixed.append((i, c, hypothesis_fault(e.fault, name, None)))
            else:
                searched.append((i, c))
    if fixed:
        sims = simulated_innovations(episodes, [(i, [f]) for i, _, f in fixed], config, env_kwargs)
        for (i, c, _), eps in zip(fixed, sims, strict=True):
            cost[i, c] = float(np.sum((episodes[i].eps - eps) ** 2))
            log_posterior[i, c] = -0.5 * cost[i, c]
    if searched:
        least, amplitude, curvature = _search(episodes, searched, config, env_kwargs)
        for (i, c), j, a, k in zip(searched, least, amplitude, curvature, strict=True):
            cost[i, c] = j
            # Laplace's approximation of the likelihood integrated over the amplitude prior.
            log_posterior[i, c] = (
                -0.5 * j
                + prior.log_density(COMPONENTS[c], episodes[i].fault.shape, a)
                - 0.5 * np.log(max(k, 1e-300))
            )
    none = np.array([float(np.sum(e.eps**2)) for e in episodes])
    best = np.argmax(log_posterior, axis=1)
    g = none - np.min(cost, axis=1)
    odds = []
    for i, e in enumerate(episodes):
        true = COMPONENTS.index(e.fault.component) if e.faulty else best[i]
        with np.errstate(invalid="ignore"):
            gap = log_posterior[i, best[i]] - log_posterior[i, true]
        odds.append(0.0 if true == best[i] else float(gap))
    return [COMPONENTS[b] for b in best], [float(x) for x in g], odds


@dataclass(frozen=True)
class AmplitudePrior:
    """The amplitudes of a suite's faults per ``(component, shape)`` (a stuck actuator's
    held position), as a density: a Gaussian kernel density of ``log |a|`` (bandwidth by
    Silverman's rule), times the frequency of the sign. Where a suite has no fault of that
    component and shape, its faults of that shape on any component; where it has none of the
    shape, a flat prior (the amplitude maximized out)."""

    samples: dict[tuple[str, str], np.ndarray]

    @classmethod
    def of(cls, suite: Suite) -> AmplitudePrior:
        found: dict[tuple[str, str], list[float]] = {}
        for e in suite.episodes:
            for f in e.faults:
                key = AMPLITUDE.get(f.shape, "value" if f.shape == "stuck" else None)
                amplitude = None if key is None else getattr(f, key)
                if amplitude is not None and amplitude != 0:
                    for where in ((f.component, f.shape), ("*", f.shape)):
                        found.setdefault(where, []).append(float(amplitude))
        return cls({k: np.array(v) for k, v in found.items()})

    def log_density(self, component: str, shape: str, a: float) -> float:
        """``log p(a)`` of an amplitude of ``shape`` on ``component``."""
        values = self.samples.get((component, shape), self.samples.get(("*", shape)))
        if values is None:
            return 0.0
        if a == 0.0:
            return -np.inf
        logs = np.log(np.abs(values))
        width = max(1.06 * float(np.std(logs)) * len(logs) ** -0.2, 0.05)
        same = float(np.sum(np.sign(values) == np.sign(a)))
        sign = (same + 1.0) / (len(values) + 2.0)
        z = (np.log(abs(a)) - logs) / width
        kernel = float(np.mean(np.exp(-0.5 * z * z))) / (width * np.sqrt(2 * np.pi))
        return float(np.log(max(sign * kernel / abs(a), 1e-300)))


def hypothesis_fault(fault: Fault, component: str, amplitude: float | None) -> Fault:
    """The fault of ``fault``'s profile on ``component`` with ``amplitude`` (its shape's
    parameter; a stuck actuator's held position)."""
    key = AMPLITUDE.get(fault.shape, "value" if fault.shape == "stuck" else None)
    profile = Fault(
        component, fault.shape, fault.onset, ramp_time=fault.ramp_time, period=fault.period
    )
    return profile if key is None else replace(profile, **{key: amplitude})


def _search(
    episodes: Sequence[LimitEpisode],
    rows: Sequence[tuple[int, int]],
    config: EnvConfig,
    env_kwargs: dict,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The least ``J_c(a)`` over the amplitude of each ``(episode, component)`` row, with the
    amplitude and the Gauss-Newton curvature ``|dE/da|^2`` where it is reached: Gauss-Newton
    on the simulated innovations from the linear least-squares amplitude, the best amplitude
    evaluated kept (so a step that does not improve is never taken)."""
    a = np.array([_linear_amplitude(episodes[i], c) for i, c in rows])
    best = np.full(len(rows), np.inf)
    best_a, best_gain = a.copy(), np.ones(len(rows))
    going = np.arange(len(rows))  # rows whose search has not converged
    for step in range(NEWTON_STEPS):
        x = a[going]
        h = DIFFERENCE * np.maximum(np.abs(x), 1e-4)
        # The first step's slope is the linearized signature; later ones are differences.
        points = (x,) if step == 0 else (x, x + h)
        hyps = [
            (i, [hypothesis_fault(episodes[i].fault, COMPONENTS[c], float(v))])
            for p in points
            for (i, c), v in zip([rows[r] for r in going], p, strict=True)
        ]
        sims = simulated_innovations(episodes, hyps, config, env_kwargs)
        at = sims[: len(going)]
        residual = [episodes[rows[r][0]].eps - s for r, s in zip(going, at, strict=True)]
        cost = np.array([float(np.sum(r * r)) for r in residual])
        if step == 0:
            slope = [episodes[rows[r][0]].unit[rows[r][1]] for r in going]
        else:
            slope = [(s1 - s0) / d for s0, s1, d in zip(at, sims[len(going) :], h, strict=True)]
        gain = np.array([float(np.sum(d * d)) for d in slope])
        move = np.array([float(np.sum(d * r)) for d, r in zip(slope, residual, strict=True)])
        better = cost < best[going]
        best[going] = np.where(better, cost, best[going])
        best_a[going] = np.where(better, x, best_a[going])
        best_gain[going] = np.where(better, gain, best_gain[going])
        change = np.where(gain > 0, move / np.where(gain > 0, gain, 1.0), 0.0)
        a[going] = np.clip(x + change, -AMPLITUDE_LIMIT, AMPLITUDE_LIMIT)
        # Converged where the step is below the finite difference's resolution.
        going = going[np.abs(change) > TOLERANCE * h / DIFFERENCE]
        if going.size == 0:
            break
    return best, best_a, best_gain


def _linear_amplitude(e: LimitEpisode, c: int) -> float:
    """The amplitude of the linearized model's least-squares fit of ``c`` to the innovations
    (a stuck actuator: its trim position plus the fitted step)."""
    w = e.unit[c]
    energy = float(np.sum(w * w))
    a = float(np.sum(w * e.eps)) / energy if energy > 0 else 0.0
    if e.fault.shape == "stuck":
        a += float(e.trim[len(ACTUATORS) + c])  # readings: sensors, then actuator commands
    return float(np.clip(a, -AMPLITUDE_LIMIT, AMPLITUDE_LIMIT))


def unit_profile(fault: Fault, samples: int, dt: float) -> np.ndarray:
    """The fault's signal of amplitude 1 at each sample (a unit step for stuck and dead)."""
    t = np.arange(samples) * dt
    if fault.shape in REPLACING:
        return (t >= fault.onset).astype(float)
    return hypothesis_fault(fault, fault.component, 1.0).apply(t, np.zeros(samples))


def simulated_innovations(
    episodes: Sequence[LimitEpisode],
    hypotheses: Sequence[tuple[int, Sequence[Fault]]],
    config: EnvConfig,
    env_kwargs: dict,
) -> list[np.ndarray]:
    """Whitened innovations, samples first..last of its episode, of each noise-free simulated
    ``(episode, faults)``."""
    steps = max(episodes[i].last for i, _ in hypotheses)
    sims = simulate_observations(
        len(hypotheses),
        seed=0,
        steps=steps,
        options=[{**episodes[i].episode.options, "faults": list(f)} for i, f in hypotheses],
        **{**env_kwargs, "obs_mode": "raw", "noise": NO_NOISE},
    )
    out = []
    for (i, _), sim in zip(hypotheses, sims, strict=True):
        e = episodes[i]
        readings = sim[: e.last + 1].astype(float) - e.trim
        out.append(whitened_innovations(e.design, readings)[e.first :])
    return out


def _batch_size(samples: int) -> int:
    """Episodes per batch of ``samples`` samples each within :data:`MEMORY_BYTES`, or
    ``ValueError`` when one episode alone does not fit."""
    per_episode = samples * SAMPLE_BYTES * len(COMPONENTS) * 2
    if per_episode > MEMORY_BYTES:
        raise ValueError(
            f"the limits need about {per_episode / 2**30:.1f} GiB for one episode of {samples} "
            f"samples, more than their {MEMORY_BYTES / 2**30:g} GiB: use shorter episodes, or "
            "skip the limits (fdigym bench --no-bounds)"
        )
    return max(1, min(CHUNK, MEMORY_BYTES // per_episode))
