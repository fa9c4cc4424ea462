"""The physical limit on the board: a ``genie`` bound, and each episode's isolation SNR.

The genie knows what no isolator knows: the fault's time profile (shape, onset, ramp time,
period) and the linearized engine at the episode's operating point and age. It does not know
the faulty component or the amplitude. On the whitened innovations ``eps`` of a steady-state
Kalman filter of that linear model (designed from the env's noise, the same timing as the
kernel: the command of a step moves the state to the next reading), each component ``c``
has a whitened signature ``w_c(t)`` (the innovations a unit fault of that profile on ``c``
causes), and the generalized likelihood ratio with the amplitude maximized out is

    ``lambda_c(T) = (sum_{t <= T} w_c(t) . eps(t))^2 / sum_{t <= T} |w_c(t)|^2``.

Its decision at ``T`` is ``argmax_c lambda_c(T)`` (equal priors): the maximum-likelihood
component given the data up to ``T``. The genie declares its decision at the end of the
episode, with the delay after which the decision no longer changes; it never declares in a
fault-free episode (it knows there is no fault). Its ``score`` and ``ba_vs_deadline`` are
those of its decision at ``onset + deadline``: what deciding then with perfect knowledge of
the profile achieves: no
isolator that knows less can do better to first order, except where the linearization is
off (large faults near take-off, where A8 is nonlinear, and dead or stuck components, whose
effect the genie takes as a step).

The isolation SNR of an episode is ``sqrt(min_{c' != c} |w_c a|^2 - (w_c a . w_c')^2 /
|w_c'|^2)`` over the deadline window after onset, for the true component ``c`` and the
fault's amplitude ``a``: the distance, in noise standard deviations, between the true
hypothesis and its nearest rival.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from fdigym.benchmarks.scoring import suite_metrics
from fdigym.benchmarks.suites import Suite
from fdigym.envs.config import EnvConfig
from fdigym.envs.ge21 import COMPONENTS
from fdigym.envs.ge21_env import simulate_observations
from fdigym.innovations import (
    fault_free_readings,
    innovation_filter,
    signatures,
    whitened_innovations,
)
from fdigym.metrics import Outcome, balanced_accuracy, deadline_grid

#: Episodes simulated per batch at most (memory stays bounded for any suite size).
CHUNK = 512
#: Memory the bound may use, in bytes: the batch size is chosen to fit, and an episode too
#: long to fit alone is refused.
MEMORY_BYTES = 2 * 2**30
#: Bytes per sample of a batch's stored readings, and of the one episode being decided
#: (innovations, both signature sets and the likelihood ratios).
READING_BYTES, DECISION_BYTES = 32, 1024


def fault_profile(fault: dict, t: np.ndarray, unit: bool) -> np.ndarray:
    """The fault's signal at times ``t`` (0 before onset): its shape with amplitude 1 when
    ``unit`` (what the genie knows), else with the fault's own amplitude. Stuck and dead
    components are taken as steps (of -1 for dead, of ``value`` or 0 for stuck)."""
    tau = t - fault["onset"]
    on = tau >= 0
    shape = fault["shape"]
    if shape == "ramp":
        signal = np.minimum(np.maximum(tau, 0.0) / fault["ramp_time"], 1.0)
    elif shape == "sine":
        signal = np.sin(2 * np.pi * tau / fault["period"])
    elif shape == "drift":
        signal = tau.copy()
    else:
        signal = np.ones_like(t)
    if not unit:
        amplitude = {
            "bias": "magnitude",
            "ramp": "magnitude",
            "sine": "magnitude",
            "drift": "rate",
        }.get(shape)
        if amplitude is not None:
            scale = fault[amplitude]
        elif shape == "dead":
            scale = -1.0
        else:
            scale = fault.get("value") or 0.0
        signal = signal * scale
    return np.where(on, signal, 0.0)


def glr_decisions(eps: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``argmax_c lambda_c(T)`` for every ``T``: the maximum-likelihood component ``(T,)``
    (``-1`` while no signature has energy)."""
    numerator = np.cumsum(np.einsum("ctj,tj->ct", w, eps), axis=1) ** 2
    energy = np.cumsum(np.sum(w * w, axis=2), axis=1)
    glr = np.where(energy > 0, numerator / np.where(energy > 0, energy, 1.0), -np.inf)
    decision = np.argmax(glr, axis=0)
    return np.where(np.isfinite(glr.max(axis=0)), decision, -1)


def isolation_snr(w_true: np.ndarray, w_unit: np.ndarray, true: int) -> float:
    """Distance in noise standard deviations between the true hypothesis (signature
    ``w_true``, amplitude included) and its nearest rival's best fit (unit signatures)."""
    e_true = float(np.sum(w_true * w_true))
    gaps = []
    for c in range(len(w_unit)):
        if c == true:
            continue
        energy = float(np.sum(w_unit[c] * w_unit[c]))
        cross = float(np.sum(w_true * w_unit[c]))
        gaps.append(e_true - (cross * cross / energy if energy > 0 else 0.0))
    return float(np.sqrt(max(min(gaps), 0.0)))


def genie_bound(suite: Suite, progress: Callable[[int], None] | None = None) -> dict:
    """The genie's entry of ``results.json`` (``"status": "bound"``): metrics as for an
    isolator (``score`` and ``ba_vs_deadline`` from its decisions at each deadline), and per
    episode the outcome, declaration, delay and isolation SNR."""
    config = EnvConfig.from_kwargs(**{**suite.env_kwargs, "obs_mode": "raw"})
    batch = _batch_size(config.max_steps + 1)  # refused before any array is made
    t = np.arange(config.max_steps + 1) * config.dt
    deadlines = deadline_grid(config.dt, config.episode_seconds, suite.deadline_s)
    episodes = suite.episodes
    records: list[dict] = []
    for start in range(0, len(episodes), batch):
        part = episodes[start : start + batch]
        faulty = [k for k, e in enumerate(part) if (e.get("options") or {}).get("faults")]
        obs = (
            simulate_observations(
                len(faulty),
                seed=[int(part[k]["seed"]) for k in faulty],
                options=[part[k]["options"] for k in faulty],
                **{**suite.env_kwargs, "obs_mode": "raw"},
            )
            if faulty
            else None
        )
        by_row = {k: row for row, k in enumerate(faulty)}
        for k, episode in enumerate(part):
            if k not in by_row:
                records.append(
                    {
                        "outcome": Outcome.CORRECT_REJECTION.label,
                        "declared": None,
                        "delay": None,
                        "t_end": float(t[-1]),
                        "snr": None,
                        "correct_at": [True] * len(deadlines),
                    }
                )
                continue
            records.append(_decide(episode, obs[by_row[k]], t, config, suite.deadline_s, deadlines))
        if progress is not None:
            progress(len(part))
    metrics = suite_metrics(
        suite,
        [r["outcome"] for r in records],
        [r["declared"] for r in records],
        [np.nan if r["delay"] is None else r["delay"] for r in records],
        [r["t_end"] for r in records],
        float("nan"),
    )
    true = [
        [f["component"] for f in (e.get("options") or {}).get("faults") or []] for e in episodes
    ]
    classes = np.array([COMPONENTS.index(c[0]) + 1 if c else 0 for c in true])
    hits = np.array([r.pop("correct_at") for r in records], dtype=bool)  # (episodes, deadlines)
    curve = [[float(d), balanced_accuracy(hits[:, k], classes)] for k, d in enumerate(deadlines)]
    metrics["ba_vs_deadline"] = curve
    metrics["score"] = dict((d, v) for d, v in curve)[float(suite.deadline_s)]
    columns = {
        key: [r[key] for r in records] for key in ("outcome", "declared", "delay", "t_end", "snr")
    }
    return {"status": "bound", "name": "genie", "metrics": metrics, "episodes": columns}


def _batch_size(samples: int) -> int:
    """Episodes per batch of ``samples`` samples each within :data:`MEMORY_BYTES`, or
    ``ValueError`` when one episode alone does not fit."""
    free = MEMORY_BYTES - samples * DECISION_BYTES
    if free < samples * READING_BYTES:
        need = samples * (DECISION_BYTES + READING_BYTES) / 2**30
        raise ValueError(
            f"the genie bound needs about {need:.1f} GiB for one episode of {samples} samples, "
            f"more than its {MEMORY_BYTES / 2**30:g} GiB: use shorter episodes, or skip the "
            "bound (fdigym bench --no-bounds)"
        )
    return max(1, min(CHUNK, free // (samples * READING_BYTES)))


def _decide(
    episode: dict,
    obs: np.ndarray,
    t: np.ndarray,
    config: EnvConfig,
    deadline_s: float,
    deadlines: np.ndarray,
) -> dict:
    options = episode["options"]
    fault = options["faults"][0]
    design = innovation_filter(
        float(options.get("operating_point") or 9.0),
        float(options.get("deterioration") or 0.0),
        config,
    )
    onset = min(f["onset"] for f in options["faults"])
    # The genie knows the engine's age, so its trim readings too (an aged engine's offsets).
    trim = fault_free_readings(
        float(options.get("operating_point") or 9.0),
        float(options.get("deterioration") or 0.0),
        config.loop,
    )
    eps = whitened_innovations(design, obs - trim)
    unit = signatures(design, fault_profile(fault, t, True))
    decision = glr_decisions(eps, unit)
    final = int(decision[-1])
    changed = np.flatnonzero(decision != final)
    settle = t[changed[-1] + 1] if changed.size else t[0]
    component = COMPONENTS[final] if final >= 0 else None
    comps = [f["component"] for f in options["faults"]]
    outcome = (
        Outcome.MISSED
        if component is None
        else Outcome.CORRECT
        if component in comps
        else Outcome.WRONG
    )
    window = (t >= onset) & (t <= onset + deadline_s)
    true = COMPONENTS.index(fault["component"])
    actual = signatures(design, fault_profile(fault, t, False))
    snr = isolation_snr(actual[true][window], unit[:, window], true)
    at = np.minimum(np.searchsorted(t, onset + deadlines - 1e-9), len(t) - 1)
    correct_at = [bool(d >= 0 and COMPONENTS[d] in comps) for d in decision[at]]
    return {
        "correct_at": correct_at,
        "outcome": outcome.label,
        "declared": component,
        "delay": float(max(settle - onset, 0.0)) if component is not None else None,
        "t_end": float(t[-1]),
        "snr": snr,
    }


def episode_snr(columns: dict) -> np.ndarray:
    """The isolation SNR of each episode of a genie entry (NaN for fault-free episodes)."""
    return np.array([np.nan if x is None else x for x in columns["snr"]], dtype=float)
