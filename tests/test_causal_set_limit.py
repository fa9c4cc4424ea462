"""The multi-fault track's causal references: the single-fault board's causal tests over sets
of faults (the first fault named, its signature taken out, the second tested), scored with the
track's rule, and the track board's distance to the frontier."""

from dataclasses import replace

import numpy as np
import pytest

from fdigym.benchmarks import causal_set_limit
from fdigym.benchmarks.causal_set_limit import (
    CAUSAL_SET_LIMIT,
    CAUSAL_SET_LIMITS,
    CAUSAL_SET_PROFILE,
    _Batch,
    causal_set_bound,
    onset_estimate,
)
from fdigym.benchmarks.multi_report import board_text, shipped_track
from fdigym.benchmarks.multi_track import track_board, track_suites
from fdigym.benchmarks.suites import Suite, builtin_suite
from fdigym.envs.config import EnvConfig
from fdigym.envs.ge21 import COMPONENTS
from fdigym.isolation import FalseAlarmSpec
from fdigym.metrics import set_metrics
from tests.test_set_limit import declared_one_second_after_onset, entry_of


def test_the_onset_estimate_maximizes_the_log_likelihood_ratio_within_the_window():
    rng = np.random.default_rng(4)
    template = rng.normal(size=(9, 3))
    eps = rng.normal(size=(50, 3))
    eps[20:29] += template  # a fault from sample 20
    for t in (24, 30, 45):
        values = {
            tau: float(
                np.sum(template[: t - tau + 1] * (eps[tau : t + 1] - template[: t - tau + 1] / 2))
            )
            for tau in range(max(0, t - 8), t + 1)
        }
        assert onset_estimate(template, eps, t, True) == max(values, key=lambda k: values[k])
    assert onset_estimate(template, eps, 28, True) == 20
    assert onset_estimate(template, eps, 28, False) == 20


def _pair_suite() -> Suite:
    first = {"component": "A8", "shape": "bias", "magnitude": 0.3, "onset": 2.0}
    second = {"component": "PS3", "shape": "bias", "magnitude": 0.3, "onset": 6.0}
    same_time = {"component": "N2", "shape": "bias", "magnitude": 0.3, "onset": 2.0}
    episodes = [
        {"seed": 1, "options": {"operating_point": 1.0, "faults": [second, first]}},
        {"seed": 2, "options": {"operating_point": 1.0, "faults": [first, same_time]}},
        {"seed": 3, "options": {"operating_point": 1.0, "faults": [first]}},
        {"seed": 4, "options": {"operating_point": 1.0, "faults": []}},
    ]
    kwargs = {**builtin_suite("multi/dev").env_kwargs, "episode_seconds": 12.0}
    return Suite("pairs", kwargs, episodes, env_id=builtin_suite("multi/dev").env_id)


def _named(suite: Suite, name: str, threshold: float = 30.0, margin: float = 5.0) -> list[dict]:
    """Per episode of ``suite``, rule ``name``'s declarations (component: time)."""
    config = EnvConfig.from_kwargs(**{**suite.env_kwargs, "obs_mode": "raw"})
    found = _Batch.of(suite, config, suite.episodes, name)
    at = found.declarations([threshold], [margin])[0][0] * config.dt
    return [{COMPONENTS[c]: float(t) for c, t in enumerate(row) if np.isfinite(t)} for row in at]


@pytest.mark.parametrize("name", CAUSAL_SET_LIMITS)
def test_each_causal_set_rule_names_both_faults_of_a_pair_each_after_its_onset(name):
    named = _named(_pair_suite(), name)
    assert set(named[0]) == {"A8", "PS3"}
    assert 2.0 <= named[0]["A8"] < 6.0 <= named[0]["PS3"] <= 11.0  # each from its own onset
    assert set(named[1]) == {"A8", "N2"} and min(named[1].values()) >= 2.0
    assert named[1]["A8"] != named[1]["N2"]  # the second from the sample after the first
    assert set(named[2]) == {"A8"}
    assert named[3] == {}


@pytest.mark.parametrize("name", CAUSAL_SET_LIMITS)
def test_a_declaration_does_not_depend_on_later_readings(name):
    suite = _pair_suite()
    short = replace(suite, env_kwargs={**suite.env_kwargs, "episode_seconds": 7.0})
    for whole, cut in zip(_named(suite, name), _named(short, name), strict=True):
        assert cut == {c: t for c, t in whole.items() if t <= 7.0}


def test_the_bound_is_scored_with_the_tracks_rule_at_its_calibrated_threshold():
    suite = replace(_pair_suite(), false_alarms=FalseAlarmSpec(episodes=300))
    bound = causal_set_bound(suite, CAUSAL_SET_PROFILE)
    assert bound["status"] == "bound" and bound["name"] == CAUSAL_SET_PROFILE
    assert bound["margin"] == causal_set_limit.MARGIN[CAUSAL_SET_PROFILE]
    assert bound["threshold"] > 0.0
    declared = np.array([[np.nan if t is None else t for t in row] for row in bound["declared_at"]])
    expected = set_metrics(
        [e.faults for e in suite.episodes],
        declared,
        deadline_s=suite.deadline_s,
        sample_s=suite.config.dt,
        horizon_s=suite.config.episode_seconds,
    )
    assert bound["metrics"]["score"] == expected["score"]


def test_the_track_board_measures_the_distance_to_the_causal_reference():
    paper = builtin_suite("multi/paper")
    truth = declared_one_second_after_onset(paper)
    silent = np.full_like(truth, np.nan)
    reference = {**entry_of(paper, silent), "status": "bound", "name": CAUSAL_SET_LIMIT}
    results = {
        paper.name: {
            "isolators": {
                "perfect": entry_of(paper, truth),
                "silent": entry_of(paper, silent),
                "perfect@seed1": entry_of(paper, truth),
            },
            "bounds": {CAUSAL_SET_LIMIT: reference},
        }
    }
    board = track_board(results, [paper])
    cell = board["causal"][CAUSAL_SET_LIMIT][paper.name]
    assert cell["score"] == 0.25 and cell["best"] == "perfect"
    assert cell["distance"] == pytest.approx(-0.75)
    assert list(cell["above"]) == ["perfect"]  # exact on a designed suite: no interval to cross
    assert f"perfect scores above {CAUSAL_SET_LIMIT} on multi/paper" in board_text(board)
    assert "limit" in board and board["limit"] == {}


def test_no_entry_of_the_shipped_track_scores_above_the_causal_reference():
    shipped = shipped_track()
    assert shipped is not None
    suites = track_suites(list(shipped["suites"]))
    board = track_board(shipped["suites"], suites)
    for suite in suites:
        cell = board["causal"][CAUSAL_SET_LIMIT][suite.name]
        print(
            f"{suite.name}: {CAUSAL_SET_LIMIT} {cell['score']:.3f}, best entry {cell['best']} "
            f"{cell['distance']:.3f} below it"
        )
        assert cell["above"] == {}, (suite.name, cell["above"])
    paper = next(s for s in suites if s.name == "multi/paper")
    for name in CAUSAL_SET_LIMITS:  # the shipped declarations are this code's
        shipped_bound = shipped["suites"]["multi/paper"]["bounds"][name]
        assert causal_set_bound(paper, name)["declared_at"] == shipped_bound["declared_at"]
