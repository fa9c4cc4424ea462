"""The user's loop: ``fdigym check`` names every problem of an isolator, ``evaluate`` scores an
isolator in memory as the board does, ``fdigym bench --quick`` prints a dev-suite score."""

import numpy as np
import pytest

from fdigym.benchmarks.cli import main
from fdigym.benchmarks.harness import run_suite
from fdigym.benchmarks.loop import check, check_episodes, evaluate
from fdigym.benchmarks.suites import builtin_suite
from fdigym.envs.task import Task

PLUGINS = "_plugin_isolators"


def test_a_built_in_isolator_passes_the_check_and_the_report_says_what_it_did():
    report = check("fica")
    assert report.passed, report.problems
    assert "large biases isolated" in report.notes[0]
    assert set(report.seconds) == {"build", "run", "run again", "run a subset"}


@pytest.mark.parametrize(
    "name, problem",
    [
        ("Raises", "RuntimeError: isolator exploded"),
        ("WrongShape", "expected 12 integer actions"),
        ("OutOfRange", "outside 0..6"),
        ("Unseeded", "a second run of the same episodes gave other records"),
        ("ReadsTheBatch", "changed with the other episodes of its batch"),
        ("MisspelledFamily", "family='model based' is not one of"),
    ],
)
def test_the_check_names_each_problem(name, problem):
    report = check(f"{PLUGINS}:{name}")
    assert not report.passed
    assert any(problem in p for p in report.problems), report.problems


def test_an_isolator_that_cannot_be_built_is_a_problem_not_an_error():
    report = check("no_such_module:Nothing")
    assert not report.passed and report.problems[0].startswith("building it raised")


def test_the_check_runs_one_large_bias_per_component_and_fault_free_engines():
    episodes = check_episodes(Task())
    assert [e["faults"][0]["component"] for e in episodes[:6]] == [
        "WF36",
        "STP48",
        "A8",
        "N2",
        "N25",
        "PS3",
    ]
    assert all(e["faults"] == [] for e in episodes[6:])


def test_evaluate_gives_the_boards_metrics_of_an_entry(tmp_path):
    suite = builtin_suite("standard/dev", size=60)
    board = run_suite(
        suite, ["fica"], tmp_path, progress_bar=False, bounds=False, log=lambda _: None
    )
    stored = board["isolators"]["fica"]["metrics"]
    found = evaluate("fica", suite)
    for key in ("score", "balanced_accuracy", "false_alarm_rate", "recall", "median_delay_s"):
        assert found[key] == stored[key], key
    low, high = found["score_ci95"]
    assert low <= found["score"] <= high
    # an isolator object, and a suite by name and size
    from fdigym.benchmarks.registry import make_isolator

    again = evaluate(make_isolator("fica", suite.task), "standard/dev", size=60)
    assert again["score"] == found["score"]


def test_the_command_line_check_and_quick_bench(capsys):
    assert main(["check", "fica"]) == 0
    assert "fdigym check fica: passed" in capsys.readouterr().out
    assert main(["check", f"{PLUGINS}:WrongShape"]) == 1
    assert "problem:" in capsys.readouterr().out
    assert main(["check"]) == 2  # neither an isolator nor --model
    assert main(["bench", "--quick", "--isolator", "fica", "--suite", "paper"]) == 0
    out = capsys.readouterr().out
    assert "fdigym bench --quick: paper (38 episodes)" in out
    assert "fica: score" in out and "us per engine-step" in out
    assert main(["bench", "--quick"]) == 2  # nothing to score


def test_evaluate_scores_a_multi_fault_suite_as_the_track_does():
    suite = builtin_suite("multi/dev", size=30)
    found = evaluate("glr-sets", suite)
    assert 0.0 <= found["score"] <= 1.0
    assert np.isfinite(found["us_per_engine_step"])


def test_progress_bars_are_off_where_the_output_is_not_a_terminal():
    from fdigym.benchmarks.harness import _progress

    bar = _progress(True, 10, "run")  # pytest's captured stderr is not a terminal
    assert bar.disable
    bar.close()
    assert _progress(False, 10, "run") is None
