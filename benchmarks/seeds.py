"""The learned entries over their training seeds: the shipped model (seed 0) and its
replicas trained with other seeds (``mlp-glr@seed1``: :mod:`fdigym.agents.pretrained`), per
suite every seed's score, their mean and range (min-max), and a 95 % Student-t interval of the
mean only with :data:`MIN_SEEDS_FOR_INTERVAL` seeds or more (with three, a t-interval says
little, and on bimodal scores nothing); the same for the worst per-suite score, which the
board ranks by. An interval past [0, 1] is shown cut, and marked so."""

from __future__ import annotations

import numpy as np
from scipy import stats

from fdigym.benchmarks.registry import REPLICA_MARK


def replica_of(name: str) -> tuple[str, int] | None:
    """``(entry, seed)`` of a replica's board name, None for any other name."""
    base, mark, seed = name.rpartition(REPLICA_MARK)
    return (base, int(seed)) if mark and base and seed.isdigit() else None


#: Fewest seeds for a t-interval of the mean over seeds.
MIN_SEEDS_FOR_INTERVAL = 5


def mean_interval(values: list[float]) -> dict:
    """Per-seed scores summarised: their mean, ``min`` and ``max``, and the 95 % Student-t
    interval of the mean (None below :data:`MIN_SEEDS_FOR_INTERVAL` seeds), cut to [0, 1]
    where every score lies, with ``cut`` saying whether it was."""
    values = [float(v) for v in values]
    mean = float(np.mean(values))
    found = {"mean": mean, "min": min(values), "max": max(values), "ci95": None, "cut": False}
    if len(values) < MIN_SEEDS_FOR_INTERVAL:
        return found
    half = float(stats.t.ppf(0.975, len(values) - 1) * stats.sem(values))
    low, high = mean - half, mean + half
    found["ci95"] = [max(low, 0.0), min(high, 1.0)]
    found["cut"] = low < 0.0 or high > 1.0
    return found


def seed_rows(per_suite: dict[str, dict]) -> list[dict]:
    """Per learned entry with replicas on every suite: its seeds, per suite the scores (seed
    order) with their mean and interval, and the same for the worst per-suite score."""
    found: dict[str, dict[int, str]] = {}
    for results in per_suite.values():
        for name in results["isolators"]:
            if (parsed := replica_of(name)) is not None:
                found.setdefault(parsed[0], {0: parsed[0]})[parsed[1]] = name
    rows = []
    for base, names in sorted(found.items()):
        seeds = sorted(names)
        entries = [[per_suite[s]["isolators"].get(names[k], {}) for s in per_suite] for k in seeds]
        if any(e.get("status") != "ok" for row in entries for e in row):
            continue
        scores = {
            s: [float(entries[i][j]["metrics"]["score"]) for i in range(len(seeds))]
            for j, s in enumerate(per_suite)
        }
        worst = [min(scores[s][i] for s in per_suite) for i in range(len(seeds))]
        rows.append(
            {
                "isolator": base,
                "seeds": seeds,
                "suites": {s: {"scores": v, **mean_interval(v)} for s, v in scores.items()},
                "worst": {"scores": worst, **mean_interval(worst)},
            }
        )
    return rows
