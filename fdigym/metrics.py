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

The multi-fault track scores declared sets (:func:`set_metrics`). A fault is isolated when its
component is declared within the deadline of its own onset; a declaration of a component while
it is not (yet) faulty is a false alarm. An episode's set is exact when every fault is isolated
and nothing is declared falsely (fault free: nothing declared). ``score`` is the exact-set
accuracy at the deadline averaged over the :class:`SetKind` classes present (fault free,
single, actuator pair, sensor pair, mixed pair), as balanced accuracy averages its classes;
``jaccard`` is ``|isolated| / (|true| + |false alarms|)`` at the episode's end (1 for a
fault-free episode without a declaration); delays are those of every isolated fault and of a
pair's first and second fault by onset.
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import Enum, IntEnum
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from fdigym.intervals import bootstrap_interval, cohen_kappa, rate_with_interval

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


def deadline_grid(sample_s: float, horizon_s: float, deadline_s: float) -> np.ndarray:
    """The deadlines of ``ba_vs_deadline``: 40 log-spaced from one sample to the horizon,
    with the suite's deadline and the horizon themselves."""
    horizon_s = max(horizon_s, deadline_s, sample_s)
    return np.unique(np.r_[np.geomspace(sample_s, horizon_s, 40), deadline_s, horizon_s])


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
    """All metrics of one isolator on one list of episodes: those of the module docstring,
    and ``intervals`` (their 95 % intervals and counts).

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
        name: rate_with_interval(
            int(np.sum(members[k] & (correct if k else rejected))), int(members[k].sum())
        )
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
        "isolation_accuracy": rate_with_interval(counts["correct"], n_fault),
        "early_false_alarms": rate_with_interval(int(np.sum(early & faulty)), n_fault),
        "false_alarm_rate": rate_with_interval(int(np.sum(early & ~faulty)), n_free),
        "missed_detection_rate": rate_with_interval(counts["missed"], n_fault),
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
    _check_deadline(deadline_s)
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


def _check_deadline(deadline_s: float) -> None:
    if not (np.isfinite(deadline_s) and deadline_s > 0):
        raise ValueError(f"deadline_s={deadline_s!r} must be a positive number of seconds")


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


#: The rounding slack of "within the deadline", in seconds: a delay of ``k`` samples is
#: ``k * dt`` in floating point.
DEADLINE_SLACK_S = 1e-9


def within_deadline(delay: np.ndarray | float, deadline_s: float) -> np.ndarray:
    """The one rule of the deadline: whether each ``delay`` (seconds from onset to the
    declaration; NaN where none) is within ``deadline_s``."""
    with np.errstate(invalid="ignore"):
        return np.asarray(delay, dtype=float) <= deadline_s + DEADLINE_SLACK_S


def last_sample_within(onset: float, deadline_s: float, dt: float) -> int:
    """The last sample (index, sample ``k`` at ``k * dt``) within ``deadline_s`` of
    ``onset``: a rule's last chance to declare in time."""
    return int(np.floor((onset + deadline_s) / dt + DEADLINE_SLACK_S))


def _hits_within(
    deadline: float, correct: np.ndarray, rejected: np.ndarray, delay: np.ndarray
) -> np.ndarray:
    """Per episode, what ``score`` counts: a correct declaration within ``deadline`` of onset,
    or a fault-free episode never declared (the two never both apply to one episode)."""
    return (correct & within_deadline(delay, deadline)) | rejected


# -- the multi-fault track: declared sets against true sets ----------------------------------
#: The actuators among :data:`CLASSES` (the rest of the components are sensors).
ACTUATOR_CLASSES: tuple[str, ...] = CLASSES[1:4]


class SetKind(str, Enum):
    """What an episode's set of faults is: the classes the track's score is balanced over."""

    NONE = "none"
    SINGLE = "single"
    ACTUATOR_PAIR = "actuator pair"
    SENSOR_PAIR = "sensor pair"
    MIXED_PAIR = "mixed pair"

    @classmethod
    def of(cls, components: Sequence[str]) -> SetKind:
        """The kind of a set of faulty components: none, one, or a pair (``ValueError`` for
        three or more, which the track does not score)."""
        if len(set(components)) != len(components) or len(components) > 2:
            raise ValueError(
                f"faulty components {list(components)}: a set is none, one component or a "
                "pair of distinct ones"
            )
        if len(components) < 2:
            return cls.SINGLE if components else cls.NONE
        actuators = sum(c in ACTUATOR_CLASSES for c in components)
        if actuators == len(components):
            return cls.ACTUATOR_PAIR
        return cls.SENSOR_PAIR if actuators == 0 else cls.MIXED_PAIR


class SetTally(NamedTuple):
    """Per episode and component ``(episodes, 6)``: onset (inf: never fails), declaration
    time (NaN: never), declarations that isolate (at or after onset) and false ones; kinds."""

    onset: np.ndarray
    declared_at: np.ndarray
    correct: np.ndarray
    false: np.ndarray
    kinds: np.ndarray

    def hits_within(self, deadline: float) -> np.ndarray:
        """Faults ``(episodes, 6)`` declared within ``deadline`` seconds of their onset."""
        with np.errstate(invalid="ignore"):
            return self.correct & within_deadline(self.declared_at - self.onset, deadline)

    def exact_within(self, deadline: float) -> np.ndarray:
        """Episodes whose every fault is declared within ``deadline`` of its onset and no
        component is declared while it is not (yet) faulty (fault free: nothing declared)."""
        faulty = np.isfinite(self.onset)
        return ((self.hits_within(deadline) | ~faulty).all(axis=1)) & ~self.false.any(axis=1)


def set_tally(faults: Sequence[Sequence[Fault]], declared_at: np.ndarray) -> SetTally:
    """:class:`SetTally` of episodes given by their true ``faults`` and the times each
    component was declared ``(episodes, 6)`` (seconds, NaN: never)."""
    declared_at = np.asarray(declared_at, dtype=float)
    components = CLASSES[1:]
    if declared_at.shape != (len(faults), len(components)):
        raise ValueError(
            f"declared_at has shape {declared_at.shape}, expected ({len(faults)}, "
            f"{len(components)}): one column per component {list(components)}"
        )
    onset = np.full(declared_at.shape, np.inf)
    for i, episode in enumerate(faults):
        for f in episode:
            c = components.index(f.component)
            onset[i, c] = min(onset[i, c], f.onset)
    declared = np.isfinite(declared_at)
    with np.errstate(invalid="ignore"):
        correct = declared & (declared_at >= onset)
    kinds = np.array([SetKind.of([f.component for f in fs]).value for fs in faults], dtype=object)
    return SetTally(onset, declared_at, correct, declared & ~correct, kinds)


def set_metrics(
    faults: Sequence[Sequence[Fault]],
    declared_at: np.ndarray,
    us_per_engine_step: float = float("nan"),
    *,
    deadline_s: float = DEFAULT_DEADLINE_S,
    sample_s: float = 0.02,
    horizon_s: float = 20.0,
) -> dict:
    """All metrics of one isolator on multi-fault episodes (the module docstring's last
    section): ``score``, ``exact_set_accuracy`` and ``exact_by_kind``, ``fault_recall`` and
    ``recall_by_kind``, ``jaccard``, false alarms, ``delays_s`` and ``exact_vs_deadline``."""
    _check_deadline(deadline_s)
    t = set_tally(faults, declared_at)
    present = [k.value for k in SetKind if np.any(t.kinds == k.value)]
    exact, hits, faulty = (
        t.exact_within(deadline_s),
        t.hits_within(deadline_s),
        np.isfinite(t.onset),
    )
    free, n_false = t.kinds == SetKind.NONE.value, t.false.sum(axis=1)
    union = faulty.sum(axis=1) + n_false
    jaccard = np.where(union > 0, t.correct.sum(axis=1) / np.maximum(union, 1), 1.0)
    grid = deadline_grid(sample_s, horizon_s, deadline_s)
    return {
        "episodes": len(faults),
        "score": _balanced(exact, t.kinds, present),
        "deadline_s": float(deadline_s),
        "exact_set_accuracy": float(exact.mean()) if len(exact) else float("nan"),
        "exact_by_kind": {k: _rate_of(exact[t.kinds == k], 1) for k in present},
        "fault_recall": rate_with_interval(int(hits.sum()), int(faulty.sum())),
        "recall_by_kind": {
            k: _rate_of(hits[t.kinds == k], faulty[t.kinds == k]) for k in present if k != "none"
        },
        "jaccard": float(jaccard.mean()) if len(jaccard) else float("nan"),
        "false_alarms": int(n_false.sum()),
        "false_alarms_per_episode": float(n_false.mean()) if len(n_false) else float("nan"),
        "fault_free_false_alarm_rate": _rate_of(n_false[free] > 0, 1),
        "delays_s": _pair_delays(t),
        "exact_vs_deadline": [
            [float(d), _balanced(t.exact_within(d), t.kinds, present)] for d in grid
        ],
        "us_per_engine_step": float(us_per_engine_step),
    }


def _balanced(hit: np.ndarray, kinds: np.ndarray, present: list[str]) -> float:
    """The mean over the kinds present of each kind's hit rate."""
    return float(np.mean([hit[kinds == k].mean() for k in present])) if present else float("nan")


def _rate_of(hit: np.ndarray, of: np.ndarray | int) -> dict:
    """:func:`fdigym.intervals.rate_with_interval` of ``hit`` over ``of`` (a mask of the
    trials, or 1: every entry of ``hit`` is one)."""
    trials = int(np.sum(of)) if np.ndim(of) else int(np.size(hit))
    return rate_with_interval(int(np.sum(hit)), trials)


def set_score_hits(tally: SetTally, deadline_s: float) -> tuple[np.ndarray, np.ndarray]:
    """What the track's ``score`` averages: per episode, whether its set is exact at the
    deadline, and its class (the index of its :class:`SetKind`), for
    :func:`fdigym.intervals.resampled_scores`."""
    kinds = [k.value for k in SetKind]
    return tally.exact_within(deadline_s), np.array([kinds.index(k) for k in tally.kinds])


def _pair_delays(t: SetTally) -> dict:
    """Median and 95th percentile (with bootstrap intervals) of the delays of isolated faults:
    every fault, and of pairs the first and the second fault by onset."""
    delay = t.declared_at - t.onset
    rows = np.flatnonzero(np.isfinite(t.onset).sum(axis=1) == 2)
    order = np.argsort(t.onset[rows], axis=1, kind="stable")
    out = {"every": delay[t.correct]}
    for k, name in enumerate(("first", "second")):
        cols = order[:, k]
        out[name] = delay[rows, cols][t.correct[rows, cols]]
    return {
        name: {
            "median": float(np.median(v)) if v.size else None,
            "p95": float(np.percentile(v, 95)) if v.size else None,
            "count": int(v.size),
            "median_ci95": list(bootstrap_interval(v, np.median)),
        }
        for name, v in out.items()
    }
