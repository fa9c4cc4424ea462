"""The causal references on the board: ``causal-limit`` and ``causal-limit@profile``, decision
rules that read the readings as they come, as an isolator does, but know the fault's time
profile; scored with the entries' rule.

Both know what :mod:`fdigym.benchmarks.limit`'s rules know of an episode (its operating point
and engine age, the shape, ramp time and period of its first fault) but not the onset or the
component; ``causal-limit`` also knows the amplitude (magnitude, drift rate, a stuck
actuator's position), ``causal-limit@profile`` does not. In a fault-free episode each tests a
decoy profile drawn from the suite's faults by the episode's seed (:func:`limit.decoy_fault`).

Each runs one window-limited test per component on the whitened innovations ``e_k`` of the
steady-state Kalman filter of the episode's operating point and age. For a fault on ``c``
starting at sample ``tau``, the innovations gain the fault's signature ``r_c(k - tau)``:

* ``causal-limit`` (amplitude known): ``r_c`` is the fault simulated on the nonlinear engine
  the suite runs (noise free) and filtered; the log-likelihood ratio of onset ``tau`` against no
  fault is ``L_c(tau, t) = sum_k r_c(k - tau) . e_k - |r_c(k - tau)|^2 / 2`` (Lai's
  window-limited CUSUM);
* ``causal-limit@profile`` (amplitude unknown): ``u_c`` is the linearized signature of the unit
  profile and the amplitude is maximized out, ``L_c(tau, t) = S^2 / (2 E)`` with
  ``S = sum_k u_c(k - tau) . e_k`` and ``E = sum_k |u_c(k - tau)|^2`` (the window-limited GLR).

``G_c(t) = max(0, max L_c(tau, t))`` over the onsets ``tau`` within the suite's deadline
before ``t`` (a later onset's evidence cannot count). The rule declares at the first sample
where the largest ``G_c`` exceeds the threshold and leads the runner-up by the isolation
margin, the component that leads. The threshold is the level the largest ``G_c`` of
fault-free engines passes at the suite's false-alarm target (its task's specification),
calibrated on its calibration engines of the suite's configuration (the margin only delays a
declaration, so it keeps the rate); the margins are chosen on ``standard/dev``
(:func:`margin_table`, ``python -m fdigym.benchmarks.causal_limit``).

A stuck or dead sensor whose configuration's noise is not zero loses its noise: two equal
consecutive readings (at the dead value, for a dead sensor) prove it, and both rules declare
it there.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from fdigym._jit import compiled
from fdigym.benchmarks.limit import (
    AMPLITUDE,
    decoy_fault,
    decoy_pool,
    episode_design,
    finite,
    hypothesis_fault,
    limits_code_digest,
    unit_profile,
)
from fdigym.benchmarks.scoring import column_metrics, declaration_columns
from fdigym.benchmarks.snr import REPLACING
from fdigym.benchmarks.suites import Suite, builtin_suite
from fdigym.envs.config import EnvConfig
from fdigym.envs.core import Episode
from fdigym.envs.ge21 import ACTUATORS, COMPONENTS
from fdigym.envs.ge21_env import simulate_observations
from fdigym.envs.innovations import fault_free_readings, signatures, whitened_innovations
from fdigym.envs.task import Task
from fdigym.faults import DEAD_VALUE, Fault
from fdigym.isolation import LOG_LIKELIHOOD_CEILING, calibrated
from fdigym.metrics import last_sample_within

#: The known-amplitude and the profile-known rule.
KNOWN, PROFILE = "causal-limit", "causal-limit@profile"
CAUSAL_LIMITS = (KNOWN, PROFILE)
#: Each rule's isolation margin (nats by which the leading test passes the runner-up), the
#: best of :data:`MARGINS` on ``standard/dev`` (:func:`margin_table`).
MARGIN = {KNOWN: 5.0, PROFILE: 3.0}
#: The margins :func:`margin_table` compares.
MARGINS = (0.0, 1.0, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0, 6.0, 8.0)
#: Episodes simulated per batch at most.
CHUNK = 128
#: Memory a batch's statistics may use, in bytes (long episodes get smaller batches).
MEMORY_BYTES = 2**30
#: The sample at which a template's fault starts (the engine at rest before it).
TEMPLATE_ONSET_S = 1.0
#: The noise of the templates' simulations (none: the readings' noise is the likelihood's).
NO_NOISE = {"sensor": 0.0, "servo": 0.0, "process": 0.0}


@dataclass
class Evidence:
    """A batch of episodes as the causal rules see them: each rule's statistics ``G``
    ``(episodes, 6, samples)`` and the sample at which a noisy sensor's readings prove it
    stuck or dead (``proof``, ``(episodes, 6)``, -1 where never)."""

    statistics: dict[str, np.ndarray]
    proof: np.ndarray


def causal_bounds(
    suite: Suite, progress: Callable[[int], None] | None = None, margins: dict | None = None
) -> dict:
    """The suite's ``causal-limit`` and ``causal-limit@profile`` entries of ``results.json``
    (``"status": "bound"``): metrics from per-episode records scored as an isolator's, per
    episode the ``statistic`` at the declaration (the episode's peak where none), and the
    ``threshold`` and ``margin`` each rule used."""
    config = replace(suite.config, obs_mode="raw")
    margins = MARGIN if margins is None else margins
    thresholds = causal_thresholds(suite)
    found: dict[str, tuple[list, list, list, list]] = {n: ([], [], [], []) for n in CAUSAL_LIMITS}
    batch = batch_size(config)
    for start in range(0, len(suite.episodes), batch):
        part = suite.episodes[start : start + batch]
        evidence = gather(suite, config, part)
        for name in CAUSAL_LIMITS:
            columns = found[name]
            for column, values in zip(
                columns, decide(evidence, name, thresholds[name], margins[name]), strict=True
            ):
                column += values
        if progress is not None:
            progress(len(part))
    entries = {}
    for name in CAUSAL_LIMITS:
        declares, component, sample, statistic = found[name]
        columns = declaration_columns(suite, config, declares, component, sample)
        entries[name] = {
            "status": "bound",
            "name": name,
            "metrics": column_metrics(suite, columns, float("nan")),
            "episodes": {**columns, "statistic": [finite(g) for g in statistic]},
            "threshold": float(thresholds[name]),
            "margin": float(margins[name]),
        }
    return entries


def decide(
    evidence: Evidence, name: str, threshold: float, margin: float
) -> tuple[list[bool], list[str], list[int], list[float]]:
    """Per episode of ``evidence``, whether rule ``name`` declares, the component, the sample
    and its statistic there (the episode's peak where it never declares)."""
    g = evidence.statistics[name]
    n, m, samples = g.shape
    proven = (
        np.arange(samples)[None, None, :]
        >= np.where(evidence.proof < 0, samples, evidence.proof)[:, :, None]
    )
    g = np.where(proven, np.inf, g)
    ordered = np.sort(g, axis=1)
    top, second = ordered[:, -1], ordered[:, -2]
    with np.errstate(invalid="ignore"):
        lead = np.where(np.isinf(top), np.inf, top - second)
    ready = (top > threshold) & (lead >= margin)
    declares = ready.any(axis=1)
    sample = np.where(declares, ready.argmax(axis=1), samples - 1)
    rows = np.arange(n)
    component = np.argmax(g[rows, :, sample], axis=1)
    statistic = np.where(declares, top[rows, sample], np.max(np.where(np.isinf(g), 0, g), (1, 2)))
    return (
        declares.tolist(),
        [COMPONENTS[c] for c in component],
        sample.tolist(),
        statistic.tolist(),
    )


def causal_thresholds(suite: Suite) -> dict[str, float]:
    """Each rule's level of the largest ``G_c`` that fault-free engines of the suite's
    configuration pass at the rate of its false-alarm specification, each engine tested on a
    decoy profile of ``suite``'s faults."""

    def peaks(config: EnvConfig, engines: Sequence[Episode]) -> dict[str, np.ndarray]:
        evidence = gather(suite, config, engines)
        return {n: np.max(evidence.statistics[n], axis=(1, 2)) for n in CAUSAL_LIMITS}

    return fault_free_levels(suite, CAUSAL_LIMITS, peaks, limits_code_digest(__name__))


def fault_free_levels(
    suite: Suite,
    names: Sequence[str],
    peaks: Callable[[EnvConfig, Sequence[Episode]], dict[str, np.ndarray]],
    code: str,
) -> dict[str, float]:
    """Each rule of ``names``: the level its peak statistic on fault-free engines of the
    suite's configuration passes at the rate of its false-alarm specification, on its
    calibration engines in batches (``peaks(config, engines)``: each rule's peak per
    engine), cached under the configuration, the deadline, the specification, the suite's
    decoy profiles and ``code`` (the digest of the code that computes them)."""
    task, spec = suite.task, suite.task.false_alarms

    def calibrate() -> list[float]:
        config = replace(task.config, obs_mode="raw")
        quiet = Task(task.fault_free_kwargs()).config
        found: dict[str, list[float]] = {n: [] for n in names}
        seeds, options = spec.calibration_engines()
        engines = [Episode.resolve(quiet, s, o) for s, o in zip(seeds, options, strict=True)]
        batch = batch_size(config)
        for start in range(0, len(engines), batch):
            for name, values in peaks(config, engines[start : start + batch]).items():
                found[name] += values.tolist()
        return [float(spec.threshold(np.array(found[n]))) for n in names]

    pool = [f.to_dict() for f in decoy_pool(suite)]
    key = [list(names), task.env_kwargs, task.deadline_s, spec.key(), pool, code]
    levels = calibrated(key, calibrate, bounds=(0.0, LOG_LIKELIHOOD_CEILING))
    return dict(zip(names, (float(x) for x in levels), strict=True))


def batch_size(config: EnvConfig) -> int:
    """Episodes per batch: :data:`CHUNK`, fewer where their statistics (both rules', every
    component's, every sample's) would pass :data:`MEMORY_BYTES`."""
    per_episode = (config.max_steps + 1) * len(COMPONENTS) * len(CAUSAL_LIMITS) * 8
    return max(1, min(CHUNK, MEMORY_BYTES // per_episode))


def gather(suite: Suite, config: EnvConfig, episodes: Sequence[Episode]) -> Evidence:
    """The episodes' readings (as the entries see them, the whole episode) and each rule's
    statistics on them."""
    dt = config.dt
    window = last_sample_within(0.0, suite.deadline_s, dt) + 1
    readings = simulate_observations(
        len(episodes),
        seed=[e.seed for e in episodes],
        options=[e.options for e in episodes],
        **{**suite.env_kwargs, "obs_mode": "raw"},
    ).astype(float)
    profiles = [e.faults[0] if e.faults else decoy_fault(suite, e.seed) for e in episodes]
    known = known_templates(episodes, profiles, config, suite.env_kwargs, window)
    samples = readings.shape[1]
    statistics = {n: np.zeros((len(episodes), len(COMPONENTS), samples)) for n in CAUSAL_LIMITS}
    proof = np.full((len(episodes), len(COMPONENTS)), -1, dtype=np.int64)
    for i, (e, fault) in enumerate(zip(episodes, profiles, strict=True)):
        design = episode_design(e.operating_point, e.deterioration, config)
        trim = fault_free_readings(e.operating_point, e.deterioration, config.loop)
        eps = whitened_innovations(design, readings[i] - trim)
        start = round(TEMPLATE_ONSET_S / dt)
        unit = signatures(design, unit_profile(_at(fault, start * dt), start + window, dt))
        unit = unit[:, start:]
        if fault.shape == "dead":  # no amplitude to leave unknown
            unit = known[i]
        scan(known[i], eps, True, statistics[KNOWN][i])
        scan(unit, eps, False, statistics[PROFILE][i])
        if fault.shape in REPLACING:
            proof[i] = proofs(readings[i], fault.shape, config)
    return Evidence(statistics, proof)


def _at(fault: Fault, onset: float) -> Fault:
    return replace(fault, onset=onset)


def proofs(readings: np.ndarray, shape: str, config: EnvConfig) -> np.ndarray:
    """Per component, the first sample at which a noisy sensor's readings prove it ``shape``
    (two equal consecutive readings, at the dead value for ``dead``); -1 elsewhere."""
    out = np.full(len(COMPONENTS), -1, dtype=np.int64)
    for j in range(len(COMPONENTS) - len(ACTUATORS)):
        if config.noise.sensor[j] <= 0.0:
            continue
        y = readings[:, j]
        held = y[1:] == y[:-1]
        if shape == "dead":
            held &= y[1:] == DEAD_VALUE
        if held.any():
            out[len(ACTUATORS) + j] = int(np.argmax(held)) + 1
    return out


def known_templates(
    episodes: Sequence[Episode],
    profiles: Sequence[Fault],
    config: EnvConfig,
    env_kwargs: dict,
    window: int,
) -> np.ndarray:
    """Per episode, every component's whitened innovations ``(6, window, 3)`` of its fault
    profile at its amplitude, simulated noise free from rest on the nonlinear engine."""
    dt = config.dt
    start = round(TEMPLATE_ONSET_S / dt)
    hypotheses = []
    for fault in profiles:
        key = AMPLITUDE.get(fault.shape, "value" if fault.shape == "stuck" else None)
        amplitude = None if key is None else getattr(fault, key)
        for name in COMPONENTS:
            hypotheses.append(hypothesis_fault(_at(fault, start * dt), name, amplitude))
    options = [
        {**e.options, "faults": [h.to_dict()]}
        for e, h in zip([e for e in episodes for _ in COMPONENTS], hypotheses, strict=True)
    ]
    sims = simulate_observations(
        len(hypotheses),
        seed=0,
        steps=min(start + window - 1, config.max_steps),
        options=options,
        **{**env_kwargs, "obs_mode": "raw", "noise": NO_NOISE},
    ).astype(float)
    out = np.zeros((len(episodes), len(COMPONENTS), window, 3))
    for i, e in enumerate(episodes):
        design = episode_design(e.operating_point, e.deterioration, config)
        trim = fault_free_readings(e.operating_point, e.deterioration, config.loop)
        for c in range(len(COMPONENTS)):
            eps = whitened_innovations(design, sims[i * len(COMPONENTS) + c] - trim)[start:]
            out[i, c, : len(eps)] = eps
    return out


@compiled(allocates=True)
def scan(templates: np.ndarray, eps: np.ndarray, known: bool, out: np.ndarray) -> None:
    """``out[c, t] = max(0, max_tau L_c(tau, t))`` over onsets within the templates' window
    (module docstring): ``templates`` ``(6, window, 3)``, ``eps`` ``(samples, 3)``."""
    components, window, channels = templates.shape
    samples = eps.shape[0]
    energy = np.zeros(window)
    for c in range(components):
        total = 0.0
        for j in range(window):
            for q in range(channels):
                total += templates[c, j, q] * templates[c, j, q]
            energy[j] = total
        for t in range(samples):
            out[c, t] = 0.0
        for tau in range(samples):
            s = 0.0
            for j in range(min(window, samples - tau)):
                k = tau + j
                for q in range(channels):
                    s += templates[c, j, q] * eps[k, q]
                if known:
                    value = s - 0.5 * energy[j]
                elif energy[j] > 0.0:
                    value = s * s / (2.0 * energy[j])
                else:
                    value = 0.0
                if value > out[c, k]:
                    out[c, k] = value


def margin_table(suite: Suite | None = None, margins: Sequence[float] = MARGINS) -> dict:
    """Each rule's score on ``suite`` (``standard/dev`` by default) for every isolation
    margin of ``margins``: ``{rule: {margin: score}}``, the evidence computed once."""
    suite = builtin_suite("standard/dev") if suite is None else suite
    config = replace(suite.config, obs_mode="raw")
    thresholds = causal_thresholds(suite)
    batch = batch_size(config)
    batches = [
        gather(suite, config, suite.episodes[s : s + batch])
        for s in range(0, len(suite.episodes), batch)
    ]
    table: dict[str, dict[float, float]] = {}
    for name in CAUSAL_LIMITS:
        table[name] = {}
        for m in margins:
            declares, component, sample = [], [], []
            for evidence in batches:
                d, c, k, _ = decide(evidence, name, thresholds[name], m)
                declares += d
                component += c
                sample += k
            columns = declaration_columns(suite, config, declares, component, sample)
            table[name][m] = column_metrics(suite, columns, float("nan"))["score"]
    return table


def main(argv: Sequence[str] | None = None) -> None:
    """Print :func:`margin_table` on ``standard/dev`` (or ``--suite``)."""
    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--suite", default="standard/dev")
    args = parser.parse_args(argv)
    table = margin_table(builtin_suite(args.suite))
    for name, scores in table.items():
        best = max(scores, key=lambda m: (scores[m], -m))
        cells = ", ".join(f"{m:g}: {s:.4f}" for m, s in scores.items())
        print(f"{name} on {args.suite}: {cells}; best margin {best:g}")


if __name__ == "__main__":
    main()
