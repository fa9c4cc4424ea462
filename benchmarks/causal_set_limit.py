"""The multi-fault track's causal references, ``causal-set-limit`` and
``causal-set-limit@profile``: the rules of :mod:`fdigym.benchmarks.causal_limit` over sets of
faults, reading the readings as they come, scored with the track's rule
(:func:`fdigym.metrics.set_metrics`).

Both know each fault's time profile (shape, ramp time, period), in the order of their onsets,
but neither the onsets nor the components; ``causal-set-limit`` also knows each amplitude
(magnitude, drift rate, a stuck actuator's position), ``causal-set-limit@profile`` does not.
In a fault-free episode each tests a decoy profile drawn from the suite's faults by the
episode's seed (:func:`~fdigym.benchmarks.limit.decoy_fault`), as the single-fault ones do.
Each runs its single-fault rule's window-limited tests on the whitened innovations of the
episode's steady-state Kalman filter in two stages:

1. one test per component and per profile it knows, the component's statistic the largest of
   its profiles'; it declares at the first sample where the largest statistic passes the
   threshold and leads the runner-up component's by the isolation margin: the component that
   leads, the profile it leads with, and the onset that maximizes that test at that sample;
2. in an episode of two faults, the other profile is tested on the other five components
   from the next sample on, with the same threshold and margin, beside the declared fault from
   its estimated onset on: its template (simulated on the nonlinear engine) taken out of the
   innovations; for ``@profile``, its template simulated at the amplitude its unit signature
   fits at the declaration, scaled jointly with the second's unit signature
   (:func:`pair_scan`: the GLR of the pair against the first fault alone).

A stuck or dead sensor whose reading has noise is proven by two equal consecutive readings
(as in :mod:`~fdigym.benchmarks.causal_limit`) and declared there, in the stage that tests its
profile. Each rule's threshold is the level its largest statistic on fault-free engines of the
suite's configuration passes at the suite's false-alarm target, on its
calibration engines; the margins are chosen on ``multi/dev`` (:func:`margin_table`,
``python -m fdigym.benchmarks.causal_set_limit``).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from fdigym._jit import compiled
from fdigym.benchmarks.causal_limit import (
    TEMPLATE_ONSET_S,
    Evidence,
    batch_size,
    decide,
    fault_free_levels,
    known_templates,
    proofs,
    scan,
)
from fdigym.benchmarks.limit import (
    AMPLITUDE,
    decoy_fault,
    episode_design,
    hypothesis_fault,
    limits_code_digest,
    unit_profile,
)
from fdigym.benchmarks.snr import REPLACING
from fdigym.benchmarks.suites import Suite, builtin_suite
from fdigym.envs.config import EnvConfig
from fdigym.envs.core import Episode
from fdigym.envs.ge21 import ACTUATORS, COMPONENTS
from fdigym.envs.ge21_env import simulate_observations
from fdigym.envs.innovations import fault_free_readings, signatures, whitened_innovations
from fdigym.faults import Fault
from fdigym.metrics import last_sample_within, set_metrics

#: The known-amplitude and the profile-known rule; the first is the track's frontier.
CAUSAL_SET_LIMIT, CAUSAL_SET_PROFILE = "causal-set-limit", "causal-set-limit@profile"
CAUSAL_SET_LIMITS = (CAUSAL_SET_LIMIT, CAUSAL_SET_PROFILE)
#: Each rule's isolation margin (nats by which the leading test passes the runner-up), the
#: best of :data:`MARGINS` on ``multi/dev`` (:func:`margin_table`).
MARGIN = {CAUSAL_SET_LIMIT: 6.0, CAUSAL_SET_PROFILE: 3.0}
#: The margins :func:`margin_table` compares.
MARGINS = (2.0, 3.0, 4.0, 5.0, 6.0, 8.0)


def causal_set_bound(
    suite: Suite,
    name: str = CAUSAL_SET_LIMIT,
    progress: Callable[[int], None] | None = None,
    margin: float | None = None,
) -> dict:
    """Rule ``name``'s entry of ``multi_results.json`` for ``suite`` (``"status":
    "bound"``): its declaration times, metrics scored as an entry's, and the ``threshold``
    and ``margin`` it used."""
    begin = time.perf_counter()
    config = replace(suite.config, obs_mode="raw")
    margin = MARGIN[name] if margin is None else margin
    threshold = causal_set_thresholds(suite, [name])[name]
    samples = []
    for part in _batches(suite, config):
        found = _Batch.of(suite, config, part, name)
        samples.append(found.declarations([threshold], [margin])[0][0])
        if progress is not None:
            progress(len(part))
    declared_at = np.concatenate(samples) * config.dt
    declared = np.where(np.isnan(declared_at), None, np.round(declared_at, 6))
    return {
        "status": "bound",
        "name": name,
        "declared_at": declared.tolist(),
        "metrics": _metrics(suite, config, declared_at),
        "threshold": float(threshold),
        "margin": float(margin),
        "wall_s": time.perf_counter() - begin,
    }


def causal_set_thresholds(suite: Suite, names: Sequence[str]) -> dict[str, float]:
    """Each rule of ``names``: the level of its largest statistic that fault-free engines of
    the suite's configuration pass at the rate of its false-alarm specification,
    each engine tested on a decoy profile of ``suite``'s faults (each rule's bound runs as a
    task of its own and calibrates only its own rule)."""

    def peaks(config: EnvConfig, engines: Sequence[Episode]) -> dict[str, np.ndarray]:
        found = {}
        for name in names:
            stage = _Batch.of(suite, config, engines, name).first_stage()
            found[name] = np.max(stage.evidence.statistics[name], axis=(1, 2))
        return found

    code = limits_code_digest(__name__, "fdigym.benchmarks.causal_limit")
    return fault_free_levels(suite, tuple(names), peaks, code)


@dataclass
class _Stage:
    """Stage 1's view of a batch: its evidence for :func:`causal_limit.decide`, and per
    episode and component the profile whose test is the component's statistic."""

    evidence: Evidence
    leader: np.ndarray


@dataclass
class _Batch:
    """A batch of episodes as rule ``name`` sees them: the profiles it knows of each
    (:func:`_profiles`), the readings and their whitened innovations ``(episodes, samples,
    3)``, and per profile (by onset) every component's signature of it from its onset to the
    end of the episode ``(episodes, 6, length, 3)``; the second profile's only for the pairs
    (zeros elsewhere)."""

    name: str
    config: EnvConfig
    env_kwargs: dict
    window: int
    episodes: Sequence[Episode]
    profiles: list[list[Fault]]
    readings: np.ndarray
    trims: list[np.ndarray]
    eps: np.ndarray
    templates: list[np.ndarray]

    @classmethod
    def of(cls, suite: Suite, config: EnvConfig, episodes: Sequence[Episode], name: str) -> _Batch:
        """The batch of ``episodes`` of ``suite`` for rule ``name``."""
        profiles = [_profiles(suite, e) for e in episodes]
        readings = simulate_observations(
            len(episodes),
            seed=[e.seed for e in episodes],
            options=[e.options for e in episodes],
            **{**suite.env_kwargs, "obs_mode": "raw"},
        ).astype(float)
        eps, trims = [], []
        for e, y in zip(episodes, readings, strict=True):
            design = episode_design(e.operating_point, e.deterioration, config)
            trims.append(fault_free_readings(e.operating_point, e.deterioration, config.loop))
            eps.append(whitened_innovations(design, y - trims[-1]))
        templates = [_signatures(suite, config, episodes, [p[0] for p in profiles], name)]
        second = [i for i, p in enumerate(profiles) if len(p) > 1]
        if second:  # only the pairs have a second profile to simulate
            templates.append(np.zeros_like(templates[0]))
            faults = [profiles[i][1] for i in second]
            picked = [episodes[i] for i in second]
            templates[1][second] = _signatures(suite, config, picked, faults, name)
        window = last_sample_within(0.0, suite.deadline_s, config.dt) + 1
        return cls(
            name,
            config,
            suite.env_kwargs,
            window,
            episodes,
            profiles,
            readings,
            trims,
            np.array(eps),
            templates,
        )

    @property
    def known(self) -> bool:
        """Whether the rule knows the amplitudes."""
        return self.name == CAUSAL_SET_LIMIT

    def first_stage(self) -> _Stage:
        """Stage 1: each component's statistic the largest over the profiles each episode
        knows, and where a noisy sensor's readings prove one of them."""
        n, samples = len(self.profiles), self.eps.shape[1]
        g = np.full((n, len(COMPONENTS), samples), -np.inf)
        leader = np.zeros((n, len(COMPONENTS)), dtype=np.int64)
        proof = np.full((n, len(COMPONENTS)), -1, dtype=np.int64)
        out = np.zeros((len(COMPONENTS), samples))
        for i, known in enumerate(self.profiles):
            for k, fault in enumerate(known):
                tests = np.ascontiguousarray(self.templates[k][i][:, : self.window])
                scan(tests, self.eps[i], self.known, out)
                better = out.max(axis=1) > g[i].max(axis=1)
                leader[i] = np.where(better, k, leader[i])
                g[i] = np.maximum(g[i], out)
                if fault.shape in REPLACING:
                    found = proofs(self.readings[i], fault.shape, self.config)
                    earlier = (found >= 0) & ((proof[i] < 0) | (found < proof[i]))
                    proof[i] = np.where(earlier, found, proof[i])
                    leader[i] = np.where(earlier, k, leader[i])
        return _Stage(Evidence({self.name: g}, proof), leader)

    def declarations(
        self, thresholds: Sequence[float], margins: Sequence[float]
    ) -> list[list[np.ndarray]]:
        """Per threshold and margin, the sample of each episode's declaration of each
        component ``(episodes, 6)`` (NaN: never declared); stage 1's evidence computed once."""
        first = self.first_stage()
        table = []
        for threshold in thresholds:
            row = []
            for margin in margins:
                at = np.full((len(self.profiles), len(COMPONENTS)), np.nan)
                declares, component, sample, _ = decide(
                    first.evidence, self.name, threshold, margin
                )
                pairs = []
                for i, known in enumerate(self.profiles):
                    if declares[i]:
                        c1 = COMPONENTS.index(component[i])
                        at[i, c1] = sample[i]
                        if len(known) == 2:
                            pairs.append((i, c1, sample[i], int(first.leader[i, c1])))
                for (i, c1, t1, k1), placed in zip(pairs, self.placed(pairs), strict=True):
                    found = decide(
                        self.second_stage(i, c1, t1, k1, placed), self.name, threshold, margin
                    )
                    if found[0][0]:
                        at[i, COMPONENTS.index(found[1][0])] = found[2][0]
                row.append(at)
            table.append(row)
        return table

    def placed(self, pairs: Sequence[tuple[int, int, int, int]]) -> list[np.ndarray]:
        """For each declared first fault ``(episode, component, sample, profile)`` of a pair,
        its signature from the onset estimated at the declaration ``(samples, 3)``: its
        template, or for ``@profile`` its template simulated on the nonlinear engine at the
        amplitude the unit signature fits there (the linearized signature where the profile
        has no amplitude to fit: a dead sensor, a stuck sensor)."""
        out, refit = [], []
        for n, (i, c1, t1, k1) in enumerate(pairs):
            eps, template = self.eps[i], self.templates[k1][i][c1]
            tau = onset_estimate(np.ascontiguousarray(template[: self.window]), eps, t1, self.known)
            placed = np.zeros_like(eps)
            span = min(len(template), len(eps) - tau)
            placed[tau : tau + span] = template[:span]
            out.append(placed)
            fault = self.profiles[i][k1]
            fitted = fault.shape in AMPLITUDE or (fault.shape == "stuck" and c1 < len(ACTUATORS))
            if not self.known and fitted:
                r = template[: t1 - tau + 1]
                energy = float(np.sum(r * r))
                size = float(np.sum(r * eps[tau : t1 + 1])) / energy if energy > 0.0 else 0.0
                if fault.shape == "stuck":  # the held position: the trim plus the fitted step
                    size += float(self.trims[i][len(ACTUATORS) + c1])
                refit.append((n, tau, hypothesis_fault(fault, fault.component, size)))
        if refit:
            episodes = [self.episodes[pairs[n][0]] for n, _, _ in refit]
            faults = [f for _, _, f in refit]
            length = self.templates[0].shape[2]
            sims = known_templates(episodes, faults, self.config, self.env_kwargs, length)
            for (n, tau, _), sim in zip(refit, sims, strict=True):
                span = min(length, len(out[n]) - tau)
                out[n][:] = 0.0
                out[n][tau : tau + span] = sim[pairs[n][1]][:span]
        return out

    def second_stage(self, i: int, c1: int, t1: int, k1: int, placed: np.ndarray) -> Evidence:
        """Stage 2 of episode ``i``: the fault of profile ``k1`` declared on ``c1`` at sample
        ``t1`` (its ``placed`` signature) taken out of the innovations, or for ``@profile``
        fitted jointly, and the other profile tested on the other components from sample
        ``t1 + 1`` on (one episode's evidence)."""
        eps = self.eps[i]
        out = np.zeros((len(COMPONENTS), len(eps)))
        other = np.ascontiguousarray(self.templates[1 - k1][i][:, : self.window])
        if self.known:
            scan(other, eps - placed, True, out)
        else:
            pair_scan(placed, other, eps, out)
        out[:, : t1 + 1] = 0.0
        out[c1] = -np.inf
        proof = np.full(len(COMPONENTS), -1, dtype=np.int64)
        fault = self.profiles[i][1 - k1]
        if fault.shape in REPLACING:
            proof = proofs(self.readings[i], fault.shape, self.config)
            proof = np.where(proof >= 0, np.maximum(proof, t1 + 1), -1)
            proof[c1] = -1
        return Evidence({self.name: out[None]}, proof[None])


def _batches(suite: Suite, config: EnvConfig) -> list[list[Episode]]:
    batch = batch_size(config)
    return [suite.episodes[s : s + batch] for s in range(0, len(suite.episodes), batch)]


def _profiles(suite: Suite, episode: Episode) -> list[Fault]:
    """The profiles the rules know of ``episode``: its faults by onset, else a decoy."""
    if episode.faults:
        return sorted(episode.faults, key=lambda f: f.onset)
    return [decoy_fault(suite, episode.seed)]


def _signatures(
    suite: Suite,
    config: EnvConfig,
    episodes: Sequence[Episode],
    faults: Sequence[Fault],
    name: str,
) -> np.ndarray:
    """Every component's signature of each episode's fault profile from its onset to the end
    of the episode ``(episodes, 6, length, 3)``: simulated on the nonlinear engine at its
    amplitude for ``causal-set-limit``, linearized at unit amplitude for ``@profile`` (a dead
    sensor's, which has no amplitude, simulated)."""
    dt = config.dt
    start = round(TEMPLATE_ONSET_S / dt)
    length = config.max_steps + 1 - start
    if name == CAUSAL_SET_LIMIT:
        return known_templates(episodes, faults, config, suite.env_kwargs, length)
    out = np.zeros((len(episodes), len(COMPONENTS), length, 3))
    dead = [k for k, f in enumerate(faults) if f.shape == "dead"]
    if dead:
        picked = [episodes[k] for k in dead]
        known = known_templates(picked, [faults[k] for k in dead], config, suite.env_kwargs, length)
        out[dead] = known
    for k, (e, fault) in enumerate(zip(episodes, faults, strict=True)):
        if fault.shape != "dead":
            design = episode_design(e.operating_point, e.deterioration, config)
            unit = unit_profile(replace(fault, onset=start * dt), start + length, dt)
            out[k] = signatures(design, unit)[:, start:]
    return out


@compiled(allocates=False)
def onset_estimate(template: np.ndarray, eps: np.ndarray, t: int, known: bool) -> int:
    """The onset ``tau`` within the template's window before sample ``t`` that maximizes the
    test's statistic at ``t``: ``L = S - E / 2`` with the amplitude known, ``S^2 / (2 E)``
    without, where ``S = sum_k r(k - tau) . e_k`` and ``E = sum_k |r(k - tau)|^2``
    (``template`` ``(window, 3)``, ``eps`` ``(samples, 3)``)."""
    window, channels = template.shape
    best, best_tau = -np.inf, t
    for tau in range(max(0, t - window + 1), t + 1):
        s, e = 0.0, 0.0
        for j in range(t - tau + 1):
            for q in range(channels):
                s += template[j, q] * eps[tau + j, q]
                e += template[j, q] * template[j, q]
        if known:
            value = s - 0.5 * e
        else:
            value = s * s / (2.0 * e) if e > 0.0 else 0.0
        if value > best:
            best, best_tau = value, tau
    return best_tau


@compiled(allocates=True)
def pair_scan(first: np.ndarray, templates: np.ndarray, eps: np.ndarray, out: np.ndarray) -> None:
    """``out[c, t]``: the window-limited GLR of a second fault on ``c`` beside the first,
    both amplitudes unknown: the largest over onsets ``tau`` within the templates' window of
    ``(F(tau, t) - S_1(t)^2 / E_1(t)) / 2``, where ``F`` is the energy of the joint
    least-squares fit of the first fault's placed signature ``first`` ``(samples, 3)`` and
    component ``c``'s unit signature from ``tau`` (``templates`` ``(6, window, 3)``) to the
    innovations up to ``t``, and ``S_1^2 / E_1`` that of the first alone."""
    components, window, channels = templates.shape
    samples = eps.shape[0]
    s1 = np.zeros(samples)
    e1 = np.zeros(samples)
    a, b = 0.0, 0.0
    for k in range(samples):
        for q in range(channels):
            a += first[k, q] * eps[k, q]
            b += first[k, q] * first[k, q]
        s1[k], e1[k] = a, b
    for c in range(components):
        for t in range(samples):
            out[c, t] = 0.0
        for tau in range(samples):
            s2, e2, e12 = 0.0, 0.0, 0.0
            for j in range(min(window, samples - tau)):
                k = tau + j
                for q in range(channels):
                    u = templates[c, j, q]
                    s2 += u * eps[k, q]
                    e2 += u * u
                    e12 += u * first[k, q]
                alone = s1[k] * s1[k] / e1[k] if e1[k] > 0.0 else 0.0
                det = e1[k] * e2 - e12 * e12
                if det > 1e-12 * max(e1[k] * e2, 1e-300):
                    fit = (e2 * s1[k] * s1[k] - 2.0 * e12 * s1[k] * s2 + e1[k] * s2 * s2) / det
                else:
                    fit = alone
                value = 0.5 * (fit - alone)
                if value > out[c, k]:
                    out[c, k] = value


def _metrics(suite: Suite, config: EnvConfig, declared_at: np.ndarray) -> dict:
    return set_metrics(
        [e.faults for e in suite.episodes],
        declared_at,
        deadline_s=suite.deadline_s,
        sample_s=config.dt,
        horizon_s=config.episode_seconds,
    )


def margin_table(suite: Suite | None = None, margins: Sequence[float] = MARGINS) -> dict:
    """Each rule's score on ``suite`` (``multi/dev`` by default) for every isolation margin
    of ``margins``: ``{rule: {margin: score}}``, the evidence of stage 1 computed once."""
    suite = builtin_suite("multi/dev") if suite is None else suite
    config = replace(suite.config, obs_mode="raw")
    table = {}
    for name in CAUSAL_SET_LIMITS:
        thresholds = causal_set_thresholds(suite, [name])
        found = [
            _Batch.of(suite, config, part, name).declarations([thresholds[name]], margins)[0]
            for part in _batches(suite, config)
        ]
        table[name] = {
            m: _metrics(suite, config, np.concatenate([f[k] for f in found]) * config.dt)["score"]
            for k, m in enumerate(margins)
        }
    return table


def main(argv: Sequence[str] | None = None) -> None:
    """Print :func:`margin_table` on ``multi/dev`` (or ``--suite``)."""
    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--suite", default="multi/dev")
    args = parser.parse_args(argv)
    for name, scores in margin_table(builtin_suite(args.suite)).items():
        best = max(scores, key=lambda m: (scores[m], -m))
        cells = ", ".join(f"{m:g}: {s:.4f}" for m, s in scores.items())
        print(f"{name} on {args.suite}: {cells}; best margin {best:g}")


if __name__ == "__main__":
    main()
