"""Bootstrap intervals and rank groups of the leaderboards."""

import json

import numpy as np
import pytest

from fdigym.benchmarks.board import board_rows
from fdigym.benchmarks.harness import run_suite
from fdigym.benchmarks.ranking import rank_groups, suite_ranking
from fdigym.benchmarks.report import leaderboard_rows, leaderboard_text
from fdigym.benchmarks.suites import builtin_suite
from fdigym.intervals import resampled_scores
from fdigym.metrics import score_hits


def test_stratified_resamples_keep_each_class_and_pair_the_entries():
    classes = np.repeat(np.arange(4), [50, 10, 10, 30])
    perfect = np.ones(100, dtype=bool)
    half = np.arange(100) % 2 == 0
    samples = resampled_scores(np.array([perfect, half, half]), classes, 500, seed=1)
    assert samples.shape == (3, 500)
    assert np.all(samples[0] == 1.0)  # every class is in every resample
    assert np.array_equal(samples[1], samples[2])  # the same resamples for every entry
    assert abs(samples[1].mean() - 0.5) < 0.02


def test_rank_groups_are_holm_corrected_letters_that_never_chain():
    from fdigym.benchmarks.ranking import paired_resamples

    rng = np.random.default_rng(0)
    classes = np.repeat(np.arange(7), 300)
    base = rng.random(2100)
    # a and b nearly equal and d well below them on the same episodes (resolved from both);
    # c, failing on other episodes, lies between: resolved from neither a, b nor d
    other = rng.random(2100)
    hits = np.array([base < 0.9, base < 0.899, other < 0.87, base < 0.86])
    samples = paired_resamples(hits, classes)
    point = [np.mean([h[classes == k].mean() for k in range(7)]) for h in hits]
    ranking = rank_groups(list("abcd"), point, samples)
    groups = [ranking["entries"][n]["group"] for n in "abcd"]
    assert groups[0] == groups[1] and not set(groups[0]) & set(groups[3])
    assert set(groups[2]) & set(groups[0]) and set(groups[2]) & set(groups[3])
    assert ranking["groups"] == 2
    low, high = ranking["entries"]["a"]["ci95"]
    assert low < point[0] < high
    assert ranking["resolution"] > 0


def test_a_pair_resolved_only_without_correction_shares_a_letter():
    from fdigym.benchmarks.ranking import ALPHA, holm_resolved, letter_groups

    rng = np.random.default_rng(1)
    # 20 entries: pair (0, 1) differs at an uncorrected p of about 0.01 (> 0.05 / 190)
    samples = rng.normal(0.0, 1.0, (20, 20000)) * 0.01
    samples[0] += 0.036
    d = samples[0] - samples[1]
    uncorrected = 2 * min((d <= 0).mean(), (d >= 0).mean())
    assert uncorrected < ALPHA
    resolved = holm_resolved(samples)
    assert (0, 1) not in resolved
    assert letter_groups(20, resolved)[0] == letter_groups(20, resolved)[1]
    assert letter_groups(3, {(0, 2)}) == ["a", "ab", "b"]
    assert letter_groups(3, {(0, 1), (0, 2), (1, 2)}) == ["a", "b", "c"]


def test_leaderboards_carry_the_intervals_and_groups_of_their_scores(tmp_path):
    suite = builtin_suite("paper")
    specs = ["gps-direction", "gps-subspace", "fica"]
    results = run_suite(suite, specs, tmp_path, progress_bar=False, bounds=False)
    rows = [r for r in leaderboard_rows(results, suite.episodes) if r["status"] == "ok"]
    for row in rows:
        entry = results["isolators"][row["isolator"]]
        columns = entry["episodes"]
        delay = [np.nan if d is None else d for d in columns["delay"]]
        faults = [e.faults for e in suite.episodes]
        hits, classes = score_hits(faults, columns["outcome"], columns["declared"], delay, 5.0)
        score = np.mean([hits[classes == k].mean() for k in np.unique(classes)])
        assert abs(score - entry["metrics"]["score"]) < 1e-12  # one definition of the score
        low, high = row["score_ci95"]
        assert low <= row["score"] <= high
    assert [r["group"] for r in rows] == sorted(r["group"] for r in rows)
    assert "rank group(s)" in leaderboard_text(results, suite.episodes)
    names = [r["isolator"] for r in rows]
    again = suite_ranking(results, names, suite.episodes)
    assert again == suite_ranking(json.loads(json.dumps(results)), names, suite.episodes)
    both = {"paper": results, "paper again": results}
    board = board_rows(both, {"paper": suite.episodes, "paper again": suite.episodes})
    assert all(r["group"] is not None and r["worst_ci95"] is not None for r in board)


def test_training_seed_replicas_are_their_entrys_spread_not_entries():
    from fdigym.benchmarks.board import board_rows, seed_table
    from fdigym.benchmarks.seeds import replica_of, seed_rows

    def entry(score):
        return {"status": "ok", "metrics": {"score": score}}

    per_suite = {
        "a": {"isolators": {"m": entry(0.80), "m@seed1": entry(0.84), "m@seed2": entry(0.82)}},
        "b": {"isolators": {"m": entry(0.90), "m@seed1": entry(0.70), "m@seed2": entry(0.86)}},
    }
    assert replica_of("m@seed1") == ("m", 1) and replica_of("m") is None
    assert replica_of("@seed1") is None and replica_of("m@seedx") is None
    assert [r["isolator"] for r in board_rows(per_suite)] == ["m"]
    (row,) = seed_rows(per_suite)
    assert row["seeds"] == [0, 1, 2]
    assert row["suites"]["b"]["scores"] == [0.90, 0.70, 0.86]
    assert row["worst"]["scores"] == [0.80, 0.70, 0.82]
    assert row["worst"]["mean"] == pytest.approx(0.77333, abs=1e-4)
    # Three seeds: their range and scores, no t-interval.
    assert (row["worst"]["min"], row["worst"]["max"], row["worst"]["ci95"]) == (0.70, 0.82, None)
    assert "0.773 (0.700-0.820; 0.800, 0.700, 0.820)" in seed_table([row], ["a", "b"])[2]
    # Five seeds: Student-t with 4 degrees of freedom, mean +- 2.776 standard errors, cut to
    # [0, 1] where every score lies, and marked so.
    scores = [1.0, 0.99, 1.0, 0.6, 1.0]
    five = {"a": {"isolators": {"m": entry(scores[0])}}}
    five["a"]["isolators"].update({f"m@seed{k}": entry(v) for k, v in enumerate(scores) if k})
    (row,) = seed_rows(five)
    sem = np.std(scores, ddof=1) / np.sqrt(5)
    assert row["worst"]["ci95"][0] == pytest.approx(np.mean(scores) - 2.7764 * sem, rel=1e-3)
    assert row["worst"]["ci95"][1] == 1.0 and row["worst"]["cut"]
    assert "cut to [0, 1]" in seed_table([row], ["a"])[2]
    # A replica that failed on a suite leaves its entry without a spread.
    per_suite["b"]["isolators"]["m@seed2"] = {"status": "failed", "error": "x"}
    assert seed_rows(per_suite) == []


def test_an_unknown_replica_is_refused_naming_the_shipped_ones():
    from fdigym.benchmarks.registry import isolator_factory

    with pytest.raises(ValueError, match="unknown replica 'mlp-glr@seed9'"):
        isolator_factory("mlp-glr@seed9")
