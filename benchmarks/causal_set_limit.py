"""The multi-fault track's causal reference, ``causal-set-limit``: ``causal-limit``'s rule
(:mod:`fdigym.benchmarks.causal_limit`) over sets of faults, reading the readings as they
come, scored with the track's rule (:func:`fdigym.metrics.set_metrics`).

It knows each fault's time profile and amplitude (shape, ramp time, period, magnitude, drift
rate, a stuck actuator's position), in the order of their onsets, but neither the onsets nor
the components; in a fault-free episode it tests a decoy profile drawn from the suite's faults
by the episode's seed (:func:`~fdigym.benchmarks.limit.decoy_fault`), as ``causal-limit``
does. It runs ``causal-limit``'s window-limited CUSUM tests on the whitened innovations of the
episode's steady-state Kalman filter in two stages:

1. one test per component and per profile it knows, the component's statistic the largest of
   its profiles'; it declares at the first sample where the largest statistic passes the
   threshold and leads the runner-up component's by the isolation margin, the component that
   leads, the profile it leads with, and the onset that maximizes that test's log-likelihood
   ratio at that sample;
2. in an episode of two faults, that fault's template (simulated on the nonlinear engine from
   the estimated onset on) is taken out of the innovations, and the other profile is tested on
   the other five components from the next sample on, with the same threshold and margin.

A stuck or dead sensor whose reading has noise is proven by two equal consecutive readings
(:func:`~fdigym.benchmarks.causal_limit._proofs`) and declared there, in the stage that tests
its profile. The threshold is the level the largest statistic of fault-free engines of the
suite's configuration passes at :data:`fdigym.isolation.FALSE_ALARMS`' target, on its
calibration engines (as ``causal-limit``'s); the margin is chosen on ``multi/dev``
(:func:`margin_table`, ``python -m fdigym.benchmarks.causal_set_limit``).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from fdigym._jit import compiled
from fdigym.benchmarks.causal_limit import (
    KNOWN,
    TEMPLATE_ONSET_S,
    Evidence,
    _known_templates,
    _proofs,
    batch_size,
    decide,
    scan,
)
from fdigym.benchmarks.limit import decoy_fault, decoy_pool, episode_design, limits_code_digest
from fdigym.benchmarks.snr import REPLACING
from fdigym.benchmarks.suites import Suite, builtin_suite
from fdigym.envs.config import EnvConfig
from fdigym.envs.core import Episode
from fdigym.envs.ge21 import COMPONENTS
from fdigym.envs.ge21_env import simulate_observations
from fdigym.envs.innovations import fault_free_readings, whitened_innovations
from fdigym.faults import Fault
from fdigym.isolation import FALSE_ALARMS, LOG_LIKELIHOOD_CEILING, calibrated
from fdigym.metrics import last_sample_within, set_metrics

#: The track's causal reference, as its results and board name it.
CAUSAL_SET_LIMIT = "causal-set-limit"
#: The isolation margin (nats by which the leading test passes the runner-up), the best of
#: :data:`MARGINS` on ``multi/dev`` (:func:`margin_table`).
MARGIN = 6.0
#: The margins :func:`margin_table` compares.
MARGINS = (2.0, 3.0, 4.0, 5.0, 6.0, 8.0)


def causal_set_bound(
    suite: Suite, progress: Callable[[int], None] | None = None, margin: float = MARGIN
) -> dict:
    """The suite's ``causal-set-limit`` entry of ``multi_results.json`` (``"status":
    "bound"``): its declaration times, metrics scored as an entry's, and the ``threshold``
    and ``margin`` it used."""
    begin = time.perf_counter()
    config = EnvConfig.from_kwargs(**{**suite.env_kwargs, "obs_mode": "raw"})
    threshold = causal_set_threshold(suite)
    samples = []
    for part in _batches(suite, config):
        samples.append(_declarations(suite, config, part, threshold, margin))
        if progress is not None:
            progress(len(part))
    declared_at = np.concatenate(samples) * config.dt
    metrics = _metrics(suite, config, declared_at)
    declared = np.where(np.isnan(declared_at), None, np.round(declared_at, 6))
    return {
        "status": "bound",
        "name": CAUSAL_SET_LIMIT,
        "declared_at": declared.tolist(),
        "metrics": metrics,
        "threshold": float(threshold),
        "margin": float(margin),
        "wall_s": time.perf_counter() - begin,
    }


def causal_set_threshold(suite: Suite) -> float:
    """The level of the largest statistic that fault-free engines of the suite's
    configuration pass at the rate :data:`fdigym.isolation.FALSE_ALARMS` states, each engine
    tested on a decoy profile of ``suite``'s faults."""
    env_kwargs = suite.env_kwargs

    def calibrate() -> float:
        config = EnvConfig.from_kwargs(**{**env_kwargs, "obs_mode": "raw"})
        quiet = EnvConfig.from_kwargs(**FALSE_ALARMS.fault_free_kwargs(env_kwargs))
        seeds, options = FALSE_ALARMS.calibration_engines()
        engines = [Episode.resolve(quiet, s, o) for s, o in zip(seeds, options, strict=True)]
        peaks: list[float] = []
        batch = batch_size(config)
        for start in range(0, len(engines), batch):
            part = engines[start : start + batch]
            profiles = [[decoy_fault(suite, e.seed)] for e in part]
            stage = _first_stage(suite, config, part, profiles)
            peaks += np.max(stage.evidence.statistics[KNOWN], axis=(1, 2)).tolist()
        return float(FALSE_ALARMS.threshold(np.array(peaks)))

    pool = [f.to_dict() for f in decoy_pool(suite)]
    key = [
        CAUSAL_SET_LIMIT,
        env_kwargs,
        suite.deadline_s,
        FALSE_ALARMS.key(),
        pool,
        limits_code_digest(__name__, "fdigym.benchmarks.causal_limit"),
    ]
    return float(calibrated(key, calibrate, bounds=(0.0, LOG_LIKELIHOOD_CEILING)))


@dataclass
class _Stage:
    """Stage 1's view of a batch: its evidence for :func:`causal_limit.decide`, and per
    episode and component the profile whose test is the component's statistic."""

    evidence: Evidence
    leader: np.ndarray


def _batches(suite: Suite, config: EnvConfig) -> list[list[Episode]]:
    batch = batch_size(config)
    return [suite.episodes[s : s + batch] for s in range(0, len(suite.episodes), batch)]


def _profiles(suite: Suite, episode: Episode) -> list[Fault]:
    """The profiles the rule knows of ``episode``: its faults by onset, else a decoy."""
    if episode.faults:
        return sorted(episode.faults, key=lambda f: f.onset)
    return [decoy_fault(suite, episode.seed)]


def _innovations(
    suite: Suite, config: EnvConfig, episodes: Sequence[Episode]
) -> tuple[np.ndarray, np.ndarray]:
    """The episodes' readings (as the entries see them, the whole episode) whitened by each
    episode's steady-state Kalman filter ``(episodes, samples, 3)``, and the readings."""
    readings = simulate_observations(
        len(episodes),
        seed=[e.seed for e in episodes],
        options=[e.options for e in episodes],
        **{**suite.env_kwargs, "obs_mode": "raw"},
    ).astype(float)
    eps = []
    for i, e in enumerate(episodes):
        design = episode_design(e.operating_point, e.deterioration, config)
        trim = fault_free_readings(e.operating_point, e.deterioration, config.loop)
        eps.append(whitened_innovations(design, readings[i] - trim))
    return np.array(eps), readings


def _templates(
    suite: Suite, config: EnvConfig, episodes: Sequence[Episode], profiles: Sequence[Fault]
) -> np.ndarray:
    """Every component's template of each episode's profile, from its onset to the end of the
    episode ``(episodes, 6, length, 3)``."""
    length = config.max_steps + 1 - round(TEMPLATE_ONSET_S / config.dt)
    return _known_templates(episodes, profiles, config, suite.env_kwargs, length)


def _first_stage(
    suite: Suite,
    config: EnvConfig,
    episodes: Sequence[Episode],
    profiles: Sequence[Sequence[Fault]],
    innovations: tuple[np.ndarray, np.ndarray] | None = None,
    templates: Sequence[np.ndarray] | None = None,
) -> _Stage:
    """Stage 1 on a batch: each component's statistic the largest over the profiles each
    episode knows (``profiles``), and where a noisy sensor's readings prove one of them."""
    eps, readings = innovations or _innovations(suite, config, episodes)
    window = last_sample_within(0.0, suite.deadline_s, config.dt) + 1
    n, samples = len(episodes), eps.shape[1]
    g = np.full((n, len(COMPONENTS), samples), -np.inf)
    leader = np.zeros((n, len(COMPONENTS)), dtype=np.int64)
    proof = np.full((n, len(COMPONENTS)), -1, dtype=np.int64)
    depth = max(len(p) for p in profiles)
    if templates is None:
        templates = [
            _templates(suite, config, episodes, [p[min(k, len(p) - 1)] for p in profiles])
            for k in range(depth)
        ]
    out = np.zeros((len(COMPONENTS), samples))
    for i, known in enumerate(profiles):
        for k, fault in enumerate(known):
            scan(np.ascontiguousarray(templates[k][i][:, :window]), eps[i], True, out)
            peak = out.max(axis=1)
            better = peak > g[i].max(axis=1)
            leader[i] = np.where(better, k, leader[i])
            g[i] = np.maximum(g[i], out)
            if fault.shape in REPLACING:
                found = _proofs(readings[i], fault.shape, config)
                earlier = (found >= 0) & ((proof[i] < 0) | (found < proof[i]))
                proof[i] = np.where(earlier, found, proof[i])
                leader[i] = np.where(earlier, k, leader[i])
    return _Stage(Evidence({KNOWN: g}, proof), leader)


def _declarations(
    suite: Suite,
    config: EnvConfig,
    episodes: Sequence[Episode],
    threshold: float,
    margin: float,
) -> np.ndarray:
    """Per episode and component, the sample of its declaration (NaN: never declared)."""
    return _decide_all(suite, config, episodes, [threshold], [margin])[0][0]


def _decide_all(
    suite: Suite,
    config: EnvConfig,
    episodes: Sequence[Episode],
    thresholds: Sequence[float],
    margins: Sequence[float],
) -> list[list[np.ndarray]]:
    """The declaration samples ``(episodes, 6)`` for every threshold and margin (the
    evidence of stage 1 computed once)."""
    profiles = [_profiles(suite, e) for e in episodes]
    eps, readings = _innovations(suite, config, episodes)
    depth = max(len(p) for p in profiles)
    templates = [
        _templates(suite, config, episodes, [p[min(k, len(p) - 1)] for p in profiles])
        for k in range(depth)
    ]
    first = _first_stage(suite, config, episodes, profiles, (eps, readings), templates)
    window = last_sample_within(0.0, suite.deadline_s, config.dt) + 1
    table = []
    for threshold in thresholds:
        row = []
        for margin in margins:
            at = np.full((len(episodes), len(COMPONENTS)), np.nan)
            declares, component, sample, _ = decide(first.evidence, KNOWN, threshold, margin)
            for i, known in enumerate(profiles):
                if not declares[i]:
                    continue
                c1, t1 = COMPONENTS.index(component[i]), sample[i]
                at[i, c1] = t1
                if len(known) < 2:
                    continue
                k1 = int(first.leader[i, c1])
                template = templates[k1][i][c1]
                second = _second_stage(
                    eps[i],
                    readings[i],
                    template,
                    t1,
                    window,
                    config,
                    known[1 - k1],
                    templates[1 - k1][i],
                    c1,
                )
                declared = decide(second, KNOWN, threshold, margin)
                if declared[0][0]:
                    at[i, COMPONENTS.index(declared[1][0])] = declared[2][0]
            row.append(at)
        table.append(row)
    return table


def _second_stage(
    eps: np.ndarray,
    readings: np.ndarray,
    template: np.ndarray,
    t1: int,
    window: int,
    config: EnvConfig,
    fault: Fault,
    templates: np.ndarray,
    c1: int,
) -> Evidence:
    """Stage 2 of one episode: the first declared fault's template taken out of the
    innovations from its estimated onset, the other profile tested on the other components
    from sample ``t1 + 1`` on (one episode's evidence)."""
    tau = onset_estimate(np.ascontiguousarray(template[:window]), eps, t1)
    rest = eps.copy()
    span = min(len(template), len(eps) - tau)
    rest[tau : tau + span] -= template[:span]
    out = np.zeros((len(COMPONENTS), len(eps)))
    scan(np.ascontiguousarray(templates[:, :window]), rest, True, out)
    out[:, : t1 + 1] = 0.0
    out[c1] = -np.inf
    proof = np.full(len(COMPONENTS), -1, dtype=np.int64)
    if fault.shape in REPLACING:
        proof = _proofs(readings, fault.shape, config)
        proof = np.where(proof >= 0, np.maximum(proof, t1 + 1), -1)
        proof[c1] = -1
    return Evidence({KNOWN: out[None]}, proof[None])


@compiled(allocates=False)
def onset_estimate(template: np.ndarray, eps: np.ndarray, t: int) -> int:
    """The onset ``tau`` within the template's window before sample ``t`` that maximizes
    ``L(tau, t) = sum_k r(k - tau) . e_k - |r(k - tau)|^2 / 2`` (``template`` ``(window, 3)``,
    ``eps`` ``(samples, 3)``)."""
    window, channels = template.shape
    best, best_tau = -np.inf, t
    for tau in range(max(0, t - window + 1), t + 1):
        value = 0.0
        for j in range(t - tau + 1):
            for q in range(channels):
                value += template[j, q] * (eps[tau + j, q] - 0.5 * template[j, q])
        if value > best:
            best, best_tau = value, tau
    return best_tau


def _metrics(suite: Suite, config: EnvConfig, declared_at: np.ndarray) -> dict:
    return set_metrics(
        [e.faults for e in suite.episodes],
        declared_at,
        deadline_s=suite.deadline_s,
        sample_s=config.dt,
        horizon_s=config.episode_seconds,
    )


def margin_table(suite: Suite | None = None, margins: Sequence[float] = MARGINS) -> dict:
    """The rule's score on ``suite`` (``multi/dev`` by default) for every isolation margin
    of ``margins``: ``{margin: score}``, the evidence of stage 1 computed once."""
    suite = builtin_suite("multi/dev") if suite is None else suite
    config = EnvConfig.from_kwargs(**{**suite.env_kwargs, "obs_mode": "raw"})
    threshold = causal_set_threshold(suite)
    found = [
        _decide_all(suite, config, part, [threshold], margins)[0]
        for part in _batches(suite, config)
    ]
    return {
        m: _metrics(suite, config, np.concatenate([f[k] for f in found]) * config.dt)["score"]
        for k, m in enumerate(margins)
    }


def main(argv: Sequence[str] | None = None) -> None:
    """Print :func:`margin_table` on ``multi/dev`` (or ``--suite``)."""
    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--suite", default="multi/dev")
    args = parser.parse_args(argv)
    scores = margin_table(builtin_suite(args.suite))
    best = max(scores, key=lambda m: (scores[m], -m))
    cells = ", ".join(f"{m:g}: {s:.4f}" for m, s in scores.items())
    print(f"{CAUSAL_SET_LIMIT} on {args.suite}: {cells}; best margin {best:g}")


if __name__ == "__main__":
    main()
