"""Designed suites: scored exactly (no bootstrap), shown case by case."""

import numpy as np

from fdigym.benchmarks.cases import CASE_CODES, case_label, case_markdown, case_table
from fdigym.benchmarks.ranking import TEST_RESAMPLES, paired_resamples, resampled_suite
from fdigym.benchmarks.suites import DESIGNED_SUITES, builtin_suite


def columns(outcome, declared, delay):
    return {"outcome": outcome, "declared": declared, "delay": delay}


def paper_results():
    suite = builtin_suite("paper")
    n = len(suite.episodes)
    faulty = [bool(e.faults) for e in suite.episodes]
    truth = [e.faults[0].component if e.faults else None for e in suite.episodes]
    perfect = columns(
        ["correct" if f else "correct_rejection" for f in faulty],
        truth,
        [1.0 if f else None for f in faulty],
    )
    mixed = columns(list(perfect["outcome"]), list(truth), list(perfect["delay"]))
    first = faulty.index(True)
    mixed["outcome"][first], mixed["declared"][first] = "wrong", "PS3"
    mixed["delay"][first + 1] = 7.0  # late
    mixed["outcome"][first + 2], mixed["declared"][first + 2] = "missed", None
    quiet = faulty.index(False)
    mixed["outcome"][quiet], mixed["declared"][quiet] = "false_alarm", "N2"
    results = {
        "suite": {"name": "paper", "deadline_s": 5.0, "episodes": n},
        "isolators": {
            "perfect": {"status": "ok", "metrics": {"score": 1.0}, "episodes": perfect},
            "mixed": {"status": "ok", "metrics": {"score": 0.9}, "episodes": mixed},
            "mixed@seed1": {"status": "ok", "metrics": {"score": 0.9}, "episodes": mixed},
        },
        "bounds": {"limit": {"status": "bound", "episodes": perfect}},
    }
    return results, suite, first, quiet


def test_a_designed_suite_is_shown_case_by_case():
    results, suite, first, quiet = paper_results()
    heads, rows = case_table(results, ["perfect", "mixed", "mixed@seed1"], suite.episodes)
    assert heads == ["case", "perfect", "mixed", "limit"]  # replicas aside, references after
    assert len(rows) == len(suite.episodes)
    assert rows[first][1:] == [CASE_CODES["hit"], "✗ PS3", CASE_CODES["hit"]]
    assert rows[first + 1][2] == "late" and rows[first + 2][2] == CASE_CODES["missed"]
    assert rows[quiet][2] == "FA" and rows[quiet][0] == case_label(suite.episodes[quiet])
    assert rows[quiet][0].startswith("no fault at OP")
    label = case_label(suite.episodes[first])
    assert "ramp" in label and "%" in label and "OP" in label
    assert "no interval" in case_markdown(heads, rows)


def test_a_designed_suite_is_scored_exactly_and_a_sampled_one_is_resampled():
    assert {"paper", "multi/paper"} <= DESIGNED_SUITES
    results, suite, _, _ = paper_results()
    samples = resampled_suite(results, ["perfect", "mixed"], suite.episodes)
    assert samples.shape == (2, TEST_RESAMPLES)
    assert np.all(samples[0] == 1.0) and np.ptp(samples[1]) == 0.0 and samples[1, 0] < 1.0
    rng = np.random.default_rng(0)
    hits, classes = rng.random((2, 70)) < 0.7, np.repeat(np.arange(7), 10)
    drawn = paired_resamples(hits.astype(float), classes)
    assert np.ptp(drawn[0]) > 0.0
    exact = paired_resamples(hits.astype(float), classes, designed=True)
    per_class = [hits[0, classes == k].mean() for k in range(7)]
    assert exact[0, 0] == np.mean(per_class) and np.ptp(exact[0]) == 0.0


def test_no_shipped_model_alarms_before_onset_on_the_paper_suite():
    # paper's engines are new and noise free, the corner engines of its calibration: no
    # shipped entry or training-seed replica declares before onset on any of its cases.
    import gzip
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "shipped" / "paper.json.gz"
    results = json.loads(gzip.decompress(path.read_bytes()))
    alarms = {
        name: sum(o == "false_alarm" for o in entry["episodes"]["outcome"])
        for name, entry in results["isolators"].items()
        if entry.get("status") == "ok"
    }
    assert len(alarms) >= 19 and any("@seed" in n for n in alarms)
    assert {n: k for n, k in alarms.items() if k} == {}
