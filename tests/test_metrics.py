"""The metrics' definitions against hand-made cases: Wilson intervals, the bootstrap, the
confusion matrix, balanced accuracy, the deadline score and Cohen's kappa."""

import numpy as np
import pytest

from fdigym.intervals import bootstrap_interval, cohen_kappa, wilson_interval
from fdigym.metrics import compute_metrics


def test_wilson_interval_known_values():
    low, high = wilson_interval(8, 10)
    assert low == pytest.approx(0.4902, abs=1e-4) and high == pytest.approx(0.9433, abs=1e-4)
    assert wilson_interval(0, 50)[0] == pytest.approx(0.0, abs=1e-12)
    assert np.isnan(wilson_interval(0, 0)[0])


def test_metrics_on_a_hand_made_outcome_list():
    outcome = [
        "correct",
        "correct",
        "wrong",
        "missed",
        "false_alarm",
        "correct_rejection",
        "correct_rejection",
        "false_alarm",
    ]
    declared = ["WF36", "A8", "N2", None, "PS3", None, None, "N25"]
    true = [["WF36"], ["A8"], ["A8"], ["N25"], [], [], [], ["PS3"]]
    delay = [0.5, 1.5, 1.0, np.nan, np.nan, np.nan, np.nan, np.nan]
    free_seconds = [1.0, 1.0, 1.0, 1.0, 4.0, 10.0, 10.0, 0.5]
    m = compute_metrics(outcome, declared, true, delay, free_seconds, us_per_engine_step=2.0)
    assert m["fault_episodes"] == 5 and m["fault_free_episodes"] == 3
    assert m["isolation_accuracy"] == pytest.approx(2 / 5)
    assert m["missed_detection_rate"] == pytest.approx(1 / 5)
    assert m["false_alarm_rate"] == pytest.approx(1 / 3)
    assert m["false_alarms_per_hour"] == pytest.approx(2 / (28.5 / 3600))
    assert m["recall"] == pytest.approx(
        {
            "none": 2 / 3,
            "WF36": 1.0,
            "STP48": np.nan,
            "A8": 0.5,
            "N2": np.nan,
            "N25": 0.0,
            "PS3": 0.0,
        },
        nan_ok=True,
    )
    assert m["balanced_accuracy"] == pytest.approx(np.mean([2 / 3, 1.0, 0.5, 0.0, 0.0]))
    assert m["median_delay_s"] == pytest.approx(1.0)
    assert m["p95_delay_s"] == pytest.approx(1.45)
    confusion = np.array(m["confusion"])
    assert confusion.sum() == 8 and confusion[0, 0] == 2 and confusion[0, 6] == 1
    # A8 declared N2; N25 declared before the PS3 fault's onset: a false alarm, row none.
    assert confusion[3, 4] == 1 and confusion[0, 5] == 1 and confusion[6].sum() == 0
    # kappa by hand: observed agreement 4/8 (diagonal: 2 none, WF36, A8); chance agreement
    # from the row sums (none 4, WF36 1, A8 2, N25 1) and column sums (none 3, WF36 1, A8 1,
    # N2 1, N25 1, PS3 1).
    expected = (4 * 3 + 1 * 1 + 2 * 1 + 1 * 1) / 64
    assert m["kappa"] == pytest.approx((4 / 8 - expected) / (1 - expected))
    assert m["early_false_alarms"] == pytest.approx(1 / 5)
    assert m["intervals"]["isolation_accuracy"]["ci95"] == pytest.approx(
        list(wilson_interval(2, 5))
    )
    with pytest.raises(ValueError, match="unknown outcome"):
        compute_metrics(["great"], [None], [[]], [np.nan], [1.0])


def test_score_counts_correct_declarations_within_the_deadline_only():
    outcome = ["correct", "correct", "correct", "false_alarm", "correct_rejection", "missed"]
    declared = ["WF36", "WF36", "A8", "A8", None, None]
    true = [["WF36"], ["WF36"], ["A8"], ["A8"], [], ["A8"]]
    delay = [0.5, 5.0, 7.0, np.nan, np.nan, np.nan]
    m = compute_metrics(outcome, declared, true, delay, [1.0] * 6, deadline_s=5.0, horizon_s=20.0)
    # Without a deadline: none 1, WF36 2/2, A8 1/3 (the early correct component is a false alarm).
    assert m["balanced_accuracy"] == pytest.approx(np.mean([1.0, 1.0, 1 / 3]))
    # At 5 s the 5.0 s declaration is just in time, the 7 s one is late.
    assert m["score"] == pytest.approx(np.mean([1.0, 1.0, 0.0]))
    curve = dict((round(d, 9), v) for d, v in m["ba_vs_deadline"])
    assert curve[0.02] == pytest.approx(np.mean([1.0, 0.0, 0.0]))
    assert curve[20.0] == pytest.approx(m["balanced_accuracy"])
    values = [v for _, v in m["ba_vs_deadline"]]
    assert values == sorted(values)  # never falls with a longer deadline
    assert m["early_false_alarms"] == pytest.approx(1 / 5)
    assert np.array(m["confusion"])[0, 3] == 1  # the early A8 declaration: row none
    # Classes absent from a small suite do not count.
    only = compute_metrics(["correct"], ["N2"], [["N2"]], [1.0], [1.0])
    assert only["score"] == 1.0 and only["balanced_accuracy"] == 1.0
    with pytest.raises(ValueError, match="deadline_s"):
        compute_metrics(["correct"], ["N2"], [["N2"]], [1.0], [1.0], deadline_s=0.0)


def test_kappa_of_perfect_and_chance_agreement():
    assert cohen_kappa(np.diag([5, 5])) == pytest.approx(1.0)
    assert cohen_kappa(np.full((2, 2), 5)) == pytest.approx(0.0)


def test_bootstrap_interval_brackets_the_median_of_a_hand_case():

    # Median 51; a uniform sample's median has standard error about range / (2 sqrt(n)) = 5.
    values = np.arange(1.0, 102.0)
    low, high = bootstrap_interval(values, np.median)
    assert 39 < low < 51 < high < 63 and 12 < high - low < 28
    assert bootstrap_interval(np.array([2.5]), np.median) == (2.5, 2.5)
    assert np.isnan(bootstrap_interval(np.array([]), np.median)[0])
