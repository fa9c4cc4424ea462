"""What a leaderboard resolves: a 95 % bootstrap interval for every entry's score, paired
intervals between neighbours, and rank groups of entries whose order the suite does not
resolve.

Episodes are resampled with replacement within each class (:func:`fdigym.intervals.
resampled_scores`: the score's class weights stay the suite's), every entry on the same
resamples, so differences are paired: two entries that fail on the same episodes differ by
little whatever the episodes. Every pair of entries is tested (two-sided paired bootstrap
p-value of their score difference, :data:`TEST_RESAMPLES` resamples) and the p-values are
corrected for the number of pairs by Holm's step-down procedure; the groups are the compact
letter display of the pairs that stay resolved (Piepho's insert-absorb): entries that share a
letter are not resolved from each other, and any two resolved entries share none. An entry
may carry several letters; groups never chain. The board does the same for the worst of an
entry's per-suite scores, each suite resampled on its own and the worst taken per resample.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from fdigym.benchmarks.suites import DESIGNED_SUITES
from fdigym.envs.core import Episode
from fdigym.intervals import resampled_scores
from fdigym.metrics import score_hits

#: Bootstrap resamples of the intervals and their seed (the intervals are reproducible).
RESAMPLES = 2000
SEED = 0
#: Resamples of the pairwise tests: :data:`RESAMPLES` from each of seeds ``SEED, SEED + 1,
#: ...`` (the first block is the intervals'); enough that a p-value can pass Holm's smallest
#: threshold, 0.05 over the number of pairs (171 for 19 entries).
TEST_RESAMPLES = 10 * RESAMPLES
#: The family-wise error rate of the rank groups.
ALPHA = 0.05
GROUP_RULE = (
    "Rank groups: every pair of entries is tested (two-sided paired bootstrap of their score "
    f"difference, episodes resampled within each class, {TEST_RESAMPLES} resamples) with "
    f"Holm's correction for the number of pairs at a family-wise {ALPHA:g}; entries sharing a "
    "letter are not resolved from each other, entries with no letter in common are."
)


def percentile_interval(samples: np.ndarray) -> list[float]:
    """The 95 % percentile interval of bootstrap ``samples``."""
    low, high = np.percentile(samples, [2.5, 97.5])
    return [float(low), float(high)]


def paired_resamples(hits: np.ndarray, classes: np.ndarray, designed: bool = False) -> np.ndarray:
    """Scores ``(entries, TEST_RESAMPLES)`` of per-episode ``hits`` on class-stratified,
    paired resamples, in blocks of :data:`RESAMPLES` (block ``k`` from seed ``SEED + k``, so
    the first block is the one the intervals read). The episodes of a ``designed`` suite are
    not a sample: every "resample" is the suite itself (the exact score, no interval)."""
    if designed:
        exact = np.mean([hits[:, classes == k].mean(axis=1) for k in np.unique(classes)], axis=0)
        return np.repeat(exact[:, None], TEST_RESAMPLES, axis=1)
    blocks = TEST_RESAMPLES // RESAMPLES
    return np.concatenate(
        [resampled_scores(hits, classes, RESAMPLES, SEED + k) for k in range(blocks)], axis=1
    )


def score_interval(
    episodes: Sequence[Episode], columns: Mapping[str, Sequence], deadline_s: float
) -> list[float]:
    """The board's 95 % interval of one entry's ``score`` from its per-episode records
    ``columns`` (``outcome``, ``declared``, ``delay``) on ``episodes``: the percentile
    interval of the first block of its class-stratified resamples (a single point on a
    designed suite would need its name; this is a sample's interval)."""
    delay = [np.nan if d is None else d for d in columns["delay"]]
    faults = [e.faults for e in episodes]
    hits, classes = score_hits(faults, columns["outcome"], columns["declared"], delay, deadline_s)
    return percentile_interval(paired_resamples(hits[None].astype(float), classes)[0, :RESAMPLES])


def resampled_suite(
    results: Mapping, names: Sequence[str], episodes: Sequence[Episode]
) -> np.ndarray:
    """Scores ``(len(names), TEST_RESAMPLES)`` of the ``ok`` entries ``names`` of one suite's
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
        return np.zeros((0, TEST_RESAMPLES))
    designed = results["suite"].get("name") in DESIGNED_SUITES
    return paired_resamples(np.array(hits, dtype=float), classes, designed)


def holm_resolved(samples: np.ndarray) -> set[tuple[int, int]]:
    """The pairs ``(i, j)``, ``i < j``, whose score difference stays resolved after Holm's
    correction over all pairs: two-sided bootstrap p-values from the paired ``samples``
    ``(entries, resamples)``, ``(1 + count) / (1 + resamples)`` on each side."""
    n, draws = samples.shape
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    p = []
    for i, j in pairs:
        d = samples[i] - samples[j]
        below, above = np.count_nonzero(d <= 0), np.count_nonzero(d >= 0)
        p.append(min(1.0, 2.0 * (1 + min(below, above)) / (1 + draws)))
    resolved, m = set(), len(pairs)
    for rank, k in enumerate(np.argsort(p, kind="stable")):
        if p[k] > ALPHA / (m - rank):
            break  # Holm stops at the first pair it cannot reject
        resolved.add(pairs[k])
    return resolved


def letter_groups(n: int, resolved: set[tuple[int, int]]) -> list[str]:
    """The compact letter display of ``n`` entries in rank order given the ``resolved``
    pairs (Piepho's insert-absorb): two entries share a letter unless a resolved pair
    separates them; letters in order of their first entry."""
    sets = [frozenset(range(n))] if n else []
    for i, j in sorted(resolved):
        split = []
        for members in sets:
            if i in members and j in members:
                split += [members - {i}, members - {j}]
            else:
                split.append(members)
        unique = list(dict.fromkeys(split))
        sets = [a for a in unique if not any(a < b for b in unique)]
    sets.sort(key=sorted)
    names = [chr(ord("a") + k) if k < 26 else chr(ord("A") + k - 26) for k in range(len(sets))]
    return [
        "".join(c for c, members in zip(names, sets, strict=True) if e in members) for e in range(n)
    ]


def rank_groups(names: Sequence[str], point: Sequence[float], samples: np.ndarray) -> dict:
    """Intervals and rank groups of entries already in rank order, from their paired
    ``samples`` (:func:`paired_resamples`): per entry its score's interval (the first block
    of resamples), its group letters (:func:`letter_groups` of :func:`holm_resolved`) and
    the paired interval of its difference to the next entry; and the suite's ``resolution``,
    the median half-width of those neighbour intervals (differences smaller than it are
    rarely resolved)."""
    first = samples[:, :RESAMPLES]
    letters = letter_groups(len(names), holm_resolved(samples))
    rows: dict[str, dict] = {}
    widths = []
    for k, name in enumerate(names):
        rows[name] = {
            "score": float(point[k]),
            "ci95": percentile_interval(first[k]),
            "group": letters[k],
        }
        if k + 1 < len(names):
            diff = percentile_interval(first[k] - first[k + 1])
            rows[name]["vs_next_ci95"] = diff
            widths.append((diff[1] - diff[0]) / 2)
    return {
        "entries": rows,
        "groups": len({letter for group in letters for letter in group}),
        "resolution": float(np.median(widths)) if widths else None,
        "resamples": samples.shape[1],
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
