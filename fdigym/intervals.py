"""The benchmark's intervals: 95 % Wilson intervals of rates, percentile-bootstrap intervals
of statistics, the stratified, paired bootstrap of scores that the board's ranks read, and
Cohen's kappa (agreement beyond chance) of a confusion matrix."""

from __future__ import annotations

import numpy as np
import scipy.stats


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


def rate_with_interval(successes: int, trials: int) -> dict:
    """A rate as results files store it: its value, 95 % Wilson interval and counts."""
    low, high = wilson_interval(successes, trials)
    return {
        "value": successes / trials if trials else float("nan"),
        "ci95": [low, high],
        "count": int(successes),
        "of": int(trials),
    }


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


def cohen_kappa(confusion: np.ndarray) -> float:
    """Cohen's kappa of a confusion matrix (rows true, columns predicted)."""
    confusion = np.asarray(confusion, dtype=float)
    total = confusion.sum()
    if total == 0:
        return float("nan")
    observed = np.trace(confusion) / total
    expected = (confusion.sum(axis=0) * confusion.sum(axis=1)).sum() / total**2
    return float((observed - expected) / (1 - expected)) if expected < 1 else 1.0
