"""The benchmark's metrics: one definition, used by agents, harness and reports alike.

Per episode the outcome is ``correct`` (the true component declared after onset), ``wrong``
(another component after onset), ``false_alarm`` (a declaration before onset or in a
fault-free episode), ``missed`` (a fault episode never declared) or ``correct_rejection``
(fault-free, never declared). From the outcomes:

* isolation accuracy = correct / fault episodes; recall per component (and ``none``: correct
  rejections / fault-free episodes);
* the 7x7 confusion matrix, rows true (``none`` then the components), columns declared;
  an episode's true class is its declared component when that is one of its faults, else
  its first fault; a declaration before onset (a false alarm) sits in the ``none`` row,
  the state of the engine when it was made, even when it names the component that fails
  later;
* balanced accuracy (the mean recall over the classes present, without a deadline) and
  Cohen's kappa of the confusion matrix;
* ``score``: the balanced accuracy at the suite's deadline ``deadline_s`` (a correct
  declaration counts only within ``deadline_s`` of onset: the leaderboard's primary score),
  and ``ba_vs_deadline``, the ``[deadline_s, balanced accuracy]`` curve from one sample to
  the episode length;
* ``early_false_alarms``: declarations before onset in faulty episodes (a rate over the
  faulty episodes);
* false-alarm rate per fault-free episode and per hour of fault-free operation (the time
  before onset, or before a declaration, summed over every episode);
* missed-detection rate; detection delay (declaration - onset) of correct isolations:
  median and 95th percentile;
* every rate with a 95 % Wilson interval, delays with percentile-bootstrap intervals.
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import IntEnum
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import scipy.stats

if TYPE_CHECKING:
    from fdigym.faults import Fault

CLASSES: tuple[str, ...] = ("none", "WF36", "STP48", "A8", "N2", "N25", "PS3")


class Outcome(IntEnum):
    """An episode's outcome (its name, lower case, is what results files store)."""

    CORRECT = 0
    WRONG = 1
    FALSE_ALARM = 2
    MISSED = 3
    CORRECT_REJECTION = 4

    @property
    def label(self) -> str:
        """The outcome's name as results files and infos spell it (``"false_alarm"``)."""
        return self.name.lower()


OUTCOMES: tuple[str, ...] = tuple(o.label for o in Outcome)
#: Seconds from onset within which a correct declaration counts for ``score``.
DEFAULT_DEADLINE_S = 5.0


def wilson_interval(successes: int, trials: int) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion (scipy's ``binomtest``);
    ``(nan, nan)`` with no trials."""
    if trials <= 0:
        return (float("nan"), float("nan"))
    ci = scipy.stats.binomtest(int(successes), int(trials)).proportion_ci(
        confidence_level=0.95, method="wilson"
    )
    return (float(ci.low), float(ci.high))


def bootstrap_interval(
    values: np.ndarray, statistic, n_resamples: int = 2000, seed: int = 0
) -> tuple[float, float]:
    """95 % percentile-bootstrap interval of ``statistic(values)`` (scipy's ``bootstrap``);
    nan for no values, the value itself for one."""
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return (float("nan"), float("nan"))
    if values.size == 1 or np.all(values == values[0]):
        value = float(statistic(values[None], axis=1)[0])
        return (value, value)
    result = scipy.stats.bootstrap(
        (values,),
        statistic,
        n_resamples=n_resamples,
        confidence_level=0.95,
        method="percentile",
        rng=np.random.default_rng(seed),
    )
    return (float(result.confidence_interval.low), float(result.confidence_interval.high))


def cohen_kappa(confusion: np.ndarray) -> float:
    """Cohen's kappa of a confusion matrix (rows true, columns predicted)."""
    confusion = np.asarray(confusion, dtype=float)
    total = confusion.sum()
    if total == 0:
        return float("nan")
    observed = np.trace(confusion) / total
    expected = (confusion.sum(axis=0) * confusion.sum(axis=1)).sum() / total**2
    return float((observed - expected) / (1 - expected)) if expected < 1 else 1.0


def deadline_grid(sample_s: float, horizon_s: float, deadline_s: float) -> np.ndarray:
    """The deadlines of ``ba_vs_deadline``: 40 log-spaced from one sample to the horizon,
    with the suite's deadline and the horizon themselves."""
    horizon_s = max(horizon_s, deadline_s, sample_s)
    return np.unique(np.r_[np.geomspace(sample_s, horizon_s, 40), deadline_s, horizon_s])


def balanced_accuracy(hits: np.ndarray, classes: np.ndarray) -> float:
    """Mean recall over the classes present: ``hits`` and ``classes`` per episode."""
    recalls = [np.mean(hits[classes == k]) for k in np.unique(classes)]
    return float(np.mean(recalls)) if recalls else float("nan")


def _rate(successes: int, trials: int) -> dict:
    low, high = wilson_interval(successes, trials)
    return {
        "value": successes / trials if trials else float("nan"),
        "ci95": [low, high],
        "count": int(successes),
        "of": int(trials),
    }


def compute_metrics(
    outcome: Sequence[str],
    declared: Sequence[str | None],
    true_components: Sequence[Sequence[str]],
    delay: Sequence[float],
    fault_free_seconds: Sequence[float],
    us_per_engine_step: float = float("nan"),
    *,
    deadline_s: float = DEFAULT_DEADLINE_S,
    sample_s: float = 0.02,
    horizon_s: float | None = None,
) -> dict:
    """All metrics of one isolator on one list of episodes.

    Parameters
    ----------
    outcome, declared : per episode
        Outcome name and declared component (None when nothing was declared).
    true_components : per episode
        The faulty components (empty for a fault-free episode).
    delay : per episode
        Declaration minus onset in seconds (NaN where not applicable).
    fault_free_seconds : per episode
        Time the episode ran without an active fault and without a declaration.
    us_per_engine_step : float
        The isolator's compute per engine-step, microseconds.
    deadline_s : float
        The deadline of ``score``: seconds from onset within which a correct declaration
        counts.
    sample_s, horizon_s : float
        The sample time and the episode length: the range of ``ba_vs_deadline`` (the
        horizon defaults to the longest delay seen, at least ``deadline_s``).

    Returns
    -------
    dict with ``balanced_accuracy, score, deadline_s, ba_vs_deadline, kappa,
    isolation_accuracy, false_alarm_rate, early_false_alarms, false_alarms_per_hour,
    missed_detection_rate, median_delay_s, p95_delay_s, us_per_engine_step, recall,
    confusion`` and ``intervals`` (95 % intervals and counts).
    """
    outcome = _checked(outcome, declared, true_components, delay, fault_free_seconds, deadline_s)
    t = _tally(outcome, declared, true_components)
    delay = np.asarray(delay, dtype=float)
    correct_delays = delay[t.correct & np.isfinite(delay)]
    hours = float(np.sum(fault_free_seconds)) / 3600.0
    intervals = _intervals(t.counts, t.faulty, t.early, t.recall_ci, correct_delays, hours)
    curve = _deadline_curve(t, delay, sample_s, horizon_s, deadline_s)
    return {
        "episodes": len(outcome),
        "fault_episodes": int(t.faulty.sum()),
        "fault_free_episodes": int((~t.faulty).sum()),
        "outcomes": t.counts,
        **_headline(t.recall_ci, curve, deadline_s, intervals, correct_delays),
        "kappa": cohen_kappa(t.confusion),
        "false_alarms_per_hour": t.counts["false_alarm"] / hours if hours > 0 else float("nan"),
        "us_per_engine_step": float(us_per_engine_step),
        "confusion": t.confusion.tolist(),
        "intervals": intervals,
    }


def _deadline_curve(
    t: _Tally, delay: np.ndarray, sample_s: float, horizon_s: float | None, deadline_s: float
) -> list[list[float]]:
    """``ba_vs_deadline``: balanced accuracy within each deadline of :func:`deadline_grid` up to
    the horizon (at least the longest delay seen and ``deadline_s``)."""
    finite = delay[np.isfinite(delay)]
    horizon = max(horizon_s or 0.0, deadline_s, float(finite.max()) if finite.size else 0.0)
    return [
        [float(d), _balanced_accuracy_within(d, t.correct, t.rejected, delay, t.members)]
        for d in deadline_grid(sample_s, horizon, deadline_s)
    ]


class _Tally(NamedTuple):
    faulty: np.ndarray
    early: np.ndarray
    correct: np.ndarray
    rejected: np.ndarray
    confusion: np.ndarray
    members: list[np.ndarray]
    counts: dict[str, int]
    recall_ci: dict[str, dict]


def _tally(
    outcome: np.ndarray, declared: Sequence[str | None], true_components: Sequence[Sequence[str]]
) -> _Tally:
    """Which episodes are faulty, alarmed early, were isolated or rejected correctly; the
    confusion matrix (an early alarm counts in the none row); each class's member episodes;
    the outcome counts and each class's recall with its interval."""
    faulty = np.array([len(c) > 0 for c in true_components], dtype=bool)
    true_class, predicted = _classes(declared, true_components)
    early = outcome == Outcome.FALSE_ALARM.label
    correct = outcome == Outcome.CORRECT.label
    rejected = outcome == Outcome.CORRECT_REJECTION.label
    confusion = np.zeros((len(CLASSES), len(CLASSES)), dtype=np.int64)
    np.add.at(confusion, (np.where(early, 0, true_class), predicted), 1)
    members = [(true_class == k) & (faulty if k else ~faulty) for k in range(len(CLASSES))]
    recall_ci = {
        name: _rate(int(np.sum(members[k] & (correct if k else rejected))), int(members[k].sum()))
        for k, name in enumerate(CLASSES)
    }
    counts = {o: int(np.sum(outcome == o)) for o in OUTCOMES}
    return _Tally(faulty, early, correct, rejected, confusion, members, counts, recall_ci)


def _headline(
    recall_ci: dict[str, dict],
    curve: list[list[float]],
    deadline_s: float,
    intervals: dict,
    correct_delays: np.ndarray,
) -> dict:
    """The balanced accuracy, score, rates, delays and recall of :func:`compute_metrics`."""
    recall = {name: rate["value"] for name, rate in recall_ci.items()}
    present = [v for v in recall.values() if np.isfinite(v)]
    some = correct_delays.size > 0
    return {
        "balanced_accuracy": float(np.mean(present)) if present else float("nan"),
        "score": dict((d, v) for d, v in curve)[float(deadline_s)],
        "deadline_s": float(deadline_s),
        "ba_vs_deadline": curve,
        "isolation_accuracy": intervals["isolation_accuracy"]["value"],
        "false_alarm_rate": intervals["false_alarm_rate"]["value"],
        "early_false_alarms": intervals["early_false_alarms"]["value"],
        "missed_detection_rate": intervals["missed_detection_rate"]["value"],
        "median_delay_s": float(np.median(correct_delays)) if some else None,
        "p95_delay_s": float(np.percentile(correct_delays, 95)) if some else None,
        "recall": recall,
    }


def score_hits(
    faults: Sequence[Sequence[Fault]],
    outcome: Sequence[str],
    declared: Sequence[str | None],
    delay: Sequence[float],
    deadline_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """What ``score`` averages: per episode, whether it counts as a hit (a fault isolated
    correctly within ``deadline_s`` of onset, a fault-free episode never declared) and its
    class (0: fault free, else its first fault's component); ``score`` is the mean over the
    classes present of each class's hit rate. ``faults``: each episode's true faults."""
    outcome = np.asarray(outcome, dtype=object)
    hits = _hits_within(
        deadline_s,
        outcome == Outcome.CORRECT.label,
        outcome == Outcome.CORRECT_REJECTION.label,
        np.asarray(delay, dtype=float),
    )
    classes = np.array([CLASSES.index(fs[0].component) if fs else 0 for fs in faults], np.int64)
    return hits, classes


def resampled_scores(
    hits: np.ndarray, classes: np.ndarray, n_resamples: int = 2000, seed: int = 0
) -> np.ndarray:
    """Scores ``(entries, n_resamples)`` of the per-episode ``hits`` ``(entries, episodes)``
    on bootstrap resamples of the episodes, stratified by class (each class keeps its size,
    so the score's class weights stay those of the suite) and paired (every entry is scored
    on the same resample), as scipy's and rliable's stratified bootstraps draw them."""
    hits = np.atleast_2d(np.asarray(hits, dtype=float))
    rng = np.random.default_rng(seed)
    per_class = []
    for k in np.unique(classes):
        rows = np.flatnonzero(classes == k)
        # How often each episode of the class is drawn in each resample: (n_k, resamples).
        counts = rng.multinomial(len(rows), np.full(len(rows), 1.0 / len(rows)), n_resamples)
        per_class.append(hits[:, rows] @ counts.T / len(rows))
    return np.mean(per_class, axis=0)


def metrics_of_episodes(
    faults: Sequence[Sequence[Fault]],
    outcome: Sequence[str],
    declared: Sequence[str | None],
    delay: Sequence[float],
    t_end: Sequence[float],
    us_per_engine_step: float = float("nan"),
    **kwargs: Any,
) -> dict:
    """:func:`compute_metrics` of episodes given by their true ``faults`` (the true components
    and the fault-free time before onset) and per-episode records; ``kwargs`` go to
    :func:`compute_metrics`."""
    onset = np.array([min((f.onset for f in fs), default=np.inf) for fs in faults])
    return compute_metrics(
        outcome,
        declared,
        [[f.component for f in fs] for fs in faults],
        np.asarray(delay, dtype=float),
        np.minimum(onset, np.asarray(t_end, dtype=float)),
        us_per_engine_step,
        **kwargs,
    )


def _intervals(
    counts: dict[str, int],
    faulty: np.ndarray,
    early: np.ndarray,
    recall_ci: dict[str, dict],
    correct_delays: np.ndarray,
    hours: float,
) -> dict:
    """The 95 % intervals and counts of :func:`compute_metrics`."""
    n_fault, n_free = int(faulty.sum()), int((~faulty).sum())
    return {
        "isolation_accuracy": _rate(counts["correct"], n_fault),
        "early_false_alarms": _rate(int(np.sum(early & faulty)), n_fault),
        "false_alarm_rate": _rate(int(np.sum(early & ~faulty)), n_free),
        "missed_detection_rate": _rate(counts["missed"], n_fault),
        "recall": recall_ci,
        "median_delay_s": bootstrap_interval(correct_delays, np.median),
        "p95_delay_s": bootstrap_interval(
            correct_delays, lambda a, axis: np.percentile(a, 95, axis=axis)
        ),
        "false_alarms_per_hour": {"count": counts["false_alarm"], "hours": hours},
    }


def _checked(
    outcome: Sequence[str],
    declared: Sequence[str | None],
    true_components: Sequence[Sequence[str]],
    delay: Sequence[float],
    fault_free_seconds: Sequence[float],
    deadline_s: float,
) -> np.ndarray:
    """The outcomes as an array, once every input of :func:`compute_metrics` is valid."""
    if not (np.isfinite(deadline_s) and deadline_s > 0):
        raise ValueError(f"deadline_s={deadline_s!r} must be a positive number of seconds")
    outcome = np.asarray(outcome, dtype=object)
    bad = sorted({str(o) for o in outcome} - set(OUTCOMES))
    if bad:
        raise ValueError(f"unknown outcome(s) {bad}; allowed: {list(OUTCOMES)}")
    n = len(outcome)
    if not (len(declared) == len(true_components) == len(delay) == len(fault_free_seconds) == n):
        raise ValueError(
            "outcome, declared, true_components, delay and fault_free_seconds "
            "must have one entry per episode"
        )
    return outcome


def _classes(
    declared: Sequence[str | None], true_components: Sequence[Sequence[str]]
) -> tuple[np.ndarray, np.ndarray]:
    """Per episode, the true class (the declared component when it is one of the episode's
    faults, else its first fault; 0 when fault free) and the declared class (0: none)."""
    index = {c: k for k, c in enumerate(CLASSES)}
    true_class = np.array(
        [
            index[d] if d in comps else (index[comps[0]] if comps else 0)
            for d, comps in zip(declared, true_components, strict=True)
        ]
    )
    return true_class, np.array([index[d] if d is not None else 0 for d in declared])


def _balanced_accuracy_within(
    deadline: float,
    correct: np.ndarray,
    rejected: np.ndarray,
    delay: np.ndarray,
    members: list[np.ndarray],
) -> float:
    """Balanced accuracy counting a correct declaration only within ``deadline`` of onset."""
    hit = _hits_within(deadline, correct, rejected, delay)
    recalls = [np.mean(hit[rows]) for rows in members if rows.any()]
    return float(np.mean(recalls)) if recalls else float("nan")


def _hits_within(
    deadline: float, correct: np.ndarray, rejected: np.ndarray, delay: np.ndarray
) -> np.ndarray:
    """Per episode, what ``score`` counts: a correct declaration within ``deadline`` of onset,
    or a fault-free episode never declared (the two never both apply to one episode)."""
    return (correct & (delay <= deadline + 1e-9)) | rejected
