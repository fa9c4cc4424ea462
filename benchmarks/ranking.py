"""What a leaderboard resolves: a 95 % bootstrap interval for every entry's score, paired
intervals between neighbours, and rank groups of entries whose order the suite does not
resolve.

Episodes are resampled with replacement within each class (:func:`fdigym.intervals.
resampled_scores`: the score's class weights stay the suite's), every entry on the same
resamples, so differences are paired: two entries that fail on the same episodes differ by
little whatever the episodes. Entries are taken in rank order; an entry joins the group of
the entries above it while the paired interval of its difference to the group's first entry
contains zero, and starts the next group otherwise. The board does the same for the worst of
an entry's per-suite scores, each suite resampled on its own.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from fdigym.envs.core import Episode
from fdigym.intervals import resampled_scores
from fdigym.metrics import score_hits

#: Bootstrap resamples and their seed (the intervals are reproducible).
RESAMPLES = 2000
SEED = 0
GROUP_RULE = (
    "Rank groups: entries share a group while the paired 95 % bootstrap interval (episodes "
    "resampled within each class) of their score difference to the group's first entry "
    "contains zero, so the order inside a group is not resolved by this suite."
)


def percentile_interval(samples: np.ndarray) -> list[float]:
    """The 95 % percentile interval of bootstrap ``samples``."""
    low, high = np.percentile(samples, [2.5, 97.5])
    return [float(low), float(high)]


def resampled_suite(
    results: Mapping, names: Sequence[str], episodes: Sequence[Episode]
) -> np.ndarray:
    """Scores ``(len(names), RESAMPLES)`` of the ``ok`` entries ``names`` of one suite's
    results on the paired, class-stratified resamples of its ``episodes`` (the suite's,
    resolved)."""
    faults = [e.faults for e in episodes]
    deadline = float(results["suite"]["deadline_s"])
    hits, classes = [], None
    for name in names:
        columns = results["isolators"][name]["episodes"]
        delay = [np.nan if d is None else d for d in columns["delay"]]
        hit, classes = score_hits(faults, columns["outcome"], columns["declared"], delay, deadline)
        hits.append(hit)
    if not hits:
        return np.zeros((0, RESAMPLES))
    return resampled_scores(np.array(hits), classes, RESAMPLES, SEED)


def rank_groups(names: Sequence[str], point: Sequence[float], samples: np.ndarray) -> dict:
    """Intervals and rank groups of entries already in rank order: per entry its score's
    interval, its group (1, 2, ...) and the paired interval of its difference to the next
    entry; and the suite's ``resolution``, the median half-width of those neighbour
    intervals (differences smaller than it are rarely resolved)."""
    rows: dict[str, dict] = {}
    group, leader = 0, None
    widths = []
    for k, name in enumerate(names):
        if leader is None or percentile_interval(samples[leader] - samples[k])[0] > 0:
            group, leader = group + 1, k
        row = {"score": float(point[k]), "ci95": percentile_interval(samples[k]), "group": group}
        if k + 1 < len(names):
            diff = percentile_interval(samples[k] - samples[k + 1])
            row["vs_next_ci95"] = diff
            widths.append((diff[1] - diff[0]) / 2)
        rows[name] = row
    return {
        "entries": rows,
        "groups": group,
        "resolution": float(np.median(widths)) if widths else None,
        "resamples": RESAMPLES,
        "rule": GROUP_RULE,
    }


def suite_ranking(results: Mapping, names: Sequence[str], episodes: Sequence[Episode]) -> dict:
    """:func:`rank_groups` of one suite's ``ok`` entries ``names`` (in rank order) on the
    suite's ``episodes``."""
    samples = resampled_suite(results, names, episodes)
    point = [results["isolators"][n]["metrics"]["score"] for n in names]
    return rank_groups(names, point, samples)


def board_ranking(
    per_suite: Mapping[str, Mapping],
    names: Sequence[str],
    worst: Sequence[float],
    episodes: Mapping[str, Sequence[Episode]],
) -> dict:
    """:func:`rank_groups` of the worst per-suite score of entries ``names`` (in board order,
    each ``ok`` on every suite): each suite resampled on its own, the worst taken per
    resample."""
    samples = np.min([resampled_suite(r, names, episodes[s]) for s, r in per_suite.items()], axis=0)
    return rank_groups(names, worst, samples)
