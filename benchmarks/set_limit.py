"""The multi-fault track's limit, ``set-limit``: the decision rule of ``limit``
(:mod:`fdigym.benchmarks.limit`) over sets of faults, scored with the track's rule
(:func:`fdigym.metrics.set_metrics`).

It knows what ``limit`` knows, of every fault of the episode (so how many there are): the
operating point and engine age, and each fault's time profile (shape, onset, ramp time,
period). It knows neither the components nor the amplitudes. It decides once, at the last
sample within the deadline of the last fault's onset, from the readings up to that sample,
and declares each component it names at the last sample within the deadline of the onset of
the fault it assigns it to (the entries' last chance). For the first fault of a staggered pair
it so reads later readings than an isolator may use: it knows more than any isolator, which
keeps it a bound (it is an upper bound, not an achievable rule).

* A hypothesis assigns a distinct component to each fault's profile: 6 for one fault, 30 for a
  pair. It is simulated on the nonlinear engine the suite runs (its loop, regulator,
  saturations and the episode's age; noise free) and compared with the readings through the
  whitened innovations of the episode's steady-state Kalman filter, from the first onset:
  ``J_h(a) = sum |eps(readings) - eps(simulated(h, a))|^2``, with one amplitude per fault that
  has one. The amplitudes are searched by Gauss-Newton on the simulations from the linear
  least-squares fit, and integrated over the suite's amplitude prior by Laplace's
  approximation, as ``limit`` does for one fault.
* A stuck or dead sensor is what it is: where that sensor is noisy, assigning such a fault to it
  holds exactly when its reading stays constant from that fault's onset (at the dead value, for
  a dead sensor); a hypothesis where one fails is excluded, and one with more that hold
  outweighs one with fewer.
* Hypotheses that make the same declarations (a simultaneous pair in either order) are one
  outcome, their posteriors added; the most probable outcome is declared.

In a fault-free episode it knows there is no fault and declares nothing.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from itertools import permutations

import numpy as np
from scipy.special import logsumexp

from fdigym.benchmarks.limit import (
    AMPLITUDE_LIMIT,
    DIFFERENCE,
    NEWTON_STEPS,
    TOLERANCE,
    AmplitudePrior,
    LimitEpisode,
    episode_design,
    finite,
    hypothesis_fault,
    simulated_innovations,
    unit_profile,
)
from fdigym.benchmarks.snr import REPLACING
from fdigym.benchmarks.suites import Suite
from fdigym.envs.config import EnvConfig
from fdigym.envs.core import Episode
from fdigym.envs.ge21 import ACTUATORS, COMPONENTS
from fdigym.envs.ge21_env import simulate_observations
from fdigym.envs.innovations import fault_free_readings, signatures, whitened_innovations
from fdigym.faults import DEAD_VALUE, Fault
from fdigym.metrics import last_sample_within, set_metrics

#: The track's limit, as its results and board name it.
SET_LIMIT = "set-limit"
#: Faulty episodes decided per batch (each holds up to 30 hypotheses' simulations: about
#: 8 MB per episode of 1000 samples).
CHUNK = 24


@dataclass
class SetEpisode(LimitEpisode):
    """A multi-fault episode as the set limit sees it: ``LimitEpisode``'s view of its first
    fault, and every fault's profile (by onset), last sample within the deadline and unit
    signatures ``(6, samples first..last, 3)``."""

    faults: tuple[Fault, ...] = ()
    lasts: tuple[int, ...] = ()
    units: tuple[np.ndarray, ...] = ()


@dataclass(frozen=True)
class _Hypothesis:
    """Components assigned to an episode's faults, those faults with their fixed parameters
    (a held or dead reading), which of them have an amplitude to search, and how many stuck
    or dead noisy sensors it asserts hold."""

    episode: int
    components: tuple[int, ...]
    faults: tuple[Fault, ...]
    free: tuple[int, ...]
    holding: int

    def at(self, amplitudes: Sequence[float]) -> list[Fault]:
        """The faults with ``amplitudes`` given to the free ones."""
        faults = list(self.faults)
        for k, a in zip(self.free, amplitudes, strict=True):
            faults[k] = hypothesis_fault(faults[k], faults[k].component, float(a))
        return faults


def set_limit_bound(suite: Suite, progress: Callable[[int], None] | None = None) -> dict:
    """The suite's ``set-limit`` entry of ``multi_results.json`` (``"status": "bound"``): its
    declaration times, metrics scored as an entry's, and per faulty episode the log posterior
    odds of the outcome it chose against the true one (0 where it chose the true one)."""
    begin = time.perf_counter()
    config = replace(suite.config, obs_mode="raw")
    prior = AmplitudePrior.of(suite)
    n = len(suite.episodes)
    declared_at = np.full((n, len(COMPONENTS)), np.nan)
    log_odds: list[float | None] = [None] * n
    faulty = [k for k, e in enumerate(suite.episodes) if e.faults]
    if progress is not None:
        progress(n - len(faulty))
    for start in range(0, len(faulty), CHUNK):
        part = faulty[start : start + CHUNK]
        episodes = _observe(suite, config, [suite.episodes[k] for k in part])
        decided = _decide(episodes, config, suite.env_kwargs, prior)
        for k, (times, gap) in zip(part, decided, strict=True):
            declared_at[k], log_odds[k] = times, finite(gap)
        if progress is not None:
            progress(len(part))
    metrics = set_metrics(
        [e.faults for e in suite.episodes],
        declared_at,
        deadline_s=suite.deadline_s,
        sample_s=config.dt,
        horizon_s=config.episode_seconds,
    )
    declared = np.where(np.isnan(declared_at), None, np.round(declared_at, 6))
    return {
        "status": "bound",
        "name": SET_LIMIT,
        "declared_at": declared.tolist(),
        "log_odds": log_odds,
        "metrics": metrics,
        "wall_s": time.perf_counter() - begin,
    }


def _observe(suite: Suite, config: EnvConfig, episodes: Sequence[Episode]) -> list[SetEpisode]:
    """The faulty episodes' readings (as the entries see them) and what the limit knows."""
    dt, windows = config.dt, []
    for e in episodes:
        faults = sorted(e.faults, key=lambda f: f.onset)
        faults = [replace(f, onset=min(f.onset, config.episode_seconds - dt)) for f in faults]
        lasts = tuple(
            min(last_sample_within(f.onset, suite.deadline_s, dt), config.max_steps) for f in faults
        )
        windows.append((tuple(faults), int(np.ceil(faults[0].onset / dt - 1e-9)), lasts))
    obs = simulate_observations(
        len(episodes),
        seed=[e.seed for e in episodes],
        steps=max(max(w[2]) for w in windows),
        options=[e.options for e in episodes],
        **{**suite.env_kwargs, "obs_mode": "raw"},
    ).astype(float)
    out = []
    for e, (faults, first, lasts), readings in zip(episodes, windows, obs, strict=True):
        last = max(lasts)
        design = episode_design(e.operating_point, e.deterioration, config)
        trim = fault_free_readings(e.operating_point, e.deterioration, config.loop)
        eps = whitened_innovations(design, readings[: last + 1] - trim)[first:]
        units = tuple(signatures(design, unit_profile(f, last + 1, dt))[:, first:] for f in faults)
        view = (e, faults[0], True, first, last, design, trim, eps, readings[: last + 1])
        out.append(SetEpisode(*view, units[0], faults, lasts, units))
    return out


def _hypotheses(i: int, e: SetEpisode, config: EnvConfig) -> list[_Hypothesis]:
    """Every assignment of distinct components to the episode's faults that is not excluded
    by a noisy sensor's reading."""
    out = []
    for components in permutations(range(len(COMPONENTS)), len(e.faults)):
        faults, free, holding, excluded = [], [], 0, False
        for k, (f, c) in enumerate(zip(e.faults, components, strict=True)):
            name = COMPONENTS[c]
            if f.shape in REPLACING and name not in ACTUATORS:
                j = c - len(ACTUATORS)
                held = e.readings[int(np.ceil(f.onset / config.dt - 1e-9)) :, j]
                value = DEAD_VALUE if f.shape == "dead" else float(held[0])
                if config.noise.sensor[j] > 0.0:
                    if not (np.all(held == held[0]) and held[0] == value):
                        excluded = True
                        break
                    holding += 1
                faults.append(hypothesis_fault(f, name, value))
            elif f.shape == "dead":
                faults.append(hypothesis_fault(f, name, None))
            else:
                faults.append(hypothesis_fault(f, name, 0.0))
                free.append(k)
        if not excluded:
            out.append(_Hypothesis(i, components, tuple(faults), tuple(free), holding))
    return out


def _decide(
    episodes: Sequence[SetEpisode],
    config: EnvConfig,
    env_kwargs: dict,
    prior: AmplitudePrior,
) -> list[tuple[np.ndarray, float]]:
    """Per episode, the declaration time of each component (NaN: not declared) of the most
    probable outcome, and its log posterior odds against the true outcome."""
    hypotheses = [h for i, e in enumerate(episodes) for h in _hypotheses(i, e, config)]
    score = np.full(len(hypotheses), -np.inf)
    for k in sorted({len(h.free) for h in hypotheses}):
        rows = [r for r, h in enumerate(hypotheses) if len(h.free) == k]
        found = _search(episodes, [hypotheses[r] for r in rows], config, env_kwargs)
        for r, j, amplitudes, log_det in zip(rows, *found, strict=True):
            h = hypotheses[r]
            log_prior = sum(
                prior.log_density(COMPONENTS[h.components[f]], h.faults[f].shape, a)
                for f, a in zip(h.free, amplitudes, strict=True)
            )
            # Laplace's approximation of the likelihood integrated over the amplitude prior.
            score[r] = -0.5 * j + log_prior - 0.5 * log_det
    out = []
    rows_of: dict[int, list[int]] = {}
    for r, h in enumerate(hypotheses):
        rows_of.setdefault(h.episode, []).append(r)
    for i, e in enumerate(episodes):
        mine = rows_of[i]
        most = max(hypotheses[r].holding for r in mine)
        outcomes: dict[frozenset, list[float]] = {}
        for r in mine:
            if hypotheses[r].holding == most:
                declared = frozenset(zip(hypotheses[r].components, e.lasts, strict=True))
                outcomes.setdefault(declared, []).append(score[r])
        total = {o: float(logsumexp(v)) for o, v in outcomes.items()}
        best = max(total, key=lambda o: total[o])
        true = frozenset(
            (COMPONENTS.index(f.component), last) for f, last in zip(e.faults, e.lasts, strict=True)
        )
        times = np.full(len(COMPONENTS), np.nan)
        for c, last in best:
            times[c] = last * config.dt
        out.append((times, 0.0 if best == true else total[best] - total.get(true, -np.inf)))
    return out


def _search(
    episodes: Sequence[SetEpisode],
    hypotheses: Sequence[_Hypothesis],
    config: EnvConfig,
    env_kwargs: dict,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For hypotheses with the same number ``k`` of free amplitudes: the least ``J`` over
    them, the amplitudes ``(rows, k)`` where it is reached and the log-determinant of the
    Gauss-Newton curvature there. Gauss-Newton on the simulated innovations (slopes by finite
    differences) from the linear least-squares fit, the best point evaluated kept."""
    k, rows = len(hypotheses[0].free), len(hypotheses)
    x = _linear_starts(episodes, hypotheses, config, env_kwargs)
    best, best_x, best_log_det = np.full(rows, np.inf), x.copy(), np.zeros(rows)
    going = np.arange(rows)  # hypotheses whose search has not converged
    for _ in range(NEWTON_STEPS):
        at, h = x[going], DIFFERENCE * np.maximum(np.abs(x[going]), 1e-4)
        points = [at, *[at + h * np.eye(k)[j] for j in range(k)]]
        g = len(going)
        asked = [
            (hypotheses[r].episode, hypotheses[r].at(p[m]))
            for p in points
            for m, r in enumerate(going)
        ]
        sims = simulated_innovations(episodes, asked, config, env_kwargs)
        residual = [
            episodes[hypotheses[r].episode].eps - s for r, s in zip(going, sims[:g], strict=True)
        ]
        cost = np.array([float(np.sum(v * v)) for v in residual])
        slopes = [[(sims[(j + 1) * g + m] - sims[m]) / h[m, j] for j in range(k)] for m in range(g)]
        gram = np.array([[[np.sum(a * b) for b in s] for a in s] for s in slopes]).reshape(g, k, k)
        move = np.array([[np.sum(a * v) for a in s] for s, v in zip(slopes, residual, strict=True)])
        better = cost < best[going]
        best[going] = np.where(better, cost, best[going])
        best_x[going] = np.where(better[:, None], at, best_x[going])
        log_det = np.maximum(np.linalg.slogdet(gram)[1], np.log(1e-300)) if k else np.zeros(g)
        best_log_det[going] = np.where(better, log_det, best_log_det[going])
        if k == 0:
            break
        change = np.einsum("gij,gj->gi", np.linalg.pinv(gram), move.reshape(g, k))
        x[going] = np.clip(at + change, -AMPLITUDE_LIMIT, AMPLITUDE_LIMIT)
        # Converged where every step is below the finite difference's resolution.
        going = going[np.any(np.abs(change) > TOLERANCE * h / DIFFERENCE, axis=1)]
        if going.size == 0:
            break
    return best, best_x, best_log_det


def _linear_starts(
    episodes: Sequence[SetEpisode],
    hypotheses: Sequence[_Hypothesis],
    config: EnvConfig,
    env_kwargs: dict,
) -> np.ndarray:
    """The free amplitudes ``(rows, k)`` of the linearized model's least-squares fit to the
    innovations that the hypothesis's fixed faults (a held or dead reading) leave unexplained
    (a stuck actuator's: its trim position plus the fitted step)."""
    k = len(hypotheses[0].free)
    out = np.zeros((len(hypotheses), k))
    if k == 0:
        return out
    fixed = [r for r, h in enumerate(hypotheses) if len(h.free) < len(h.faults)]
    asked = [(hypotheses[r].episode, hypotheses[r].at(np.zeros(k))) for r in fixed]
    sims = simulated_innovations(episodes, asked, config, env_kwargs) if asked else []
    explained = dict(zip(fixed, sims, strict=True))
    for r, h in enumerate(hypotheses):
        e = episodes[h.episode]
        w = np.array([e.units[f][h.components[f]].ravel() for f in h.free])
        left = e.eps - explained[r] if r in explained else e.eps
        out[r] = np.linalg.lstsq(w.T, left.ravel(), rcond=None)[0]
        for m, f in enumerate(h.free):
            if h.faults[f].shape == "stuck":
                out[r, m] += float(e.trim[len(ACTUATORS) + h.components[f]])
    return np.clip(out, -AMPLITUDE_LIMIT, AMPLITUDE_LIMIT)
