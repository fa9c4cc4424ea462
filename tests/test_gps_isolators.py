"""The three GPS isolators in the paper's conditions and on the noisy GE21-v0 defaults, and the
calibration of thresholds for a false-alarm target."""

from dataclasses import replace

import numpy as np
import pytest

from fdigym import PAPER_KWARGS
from fdigym.baselines.gps import GPSDirection, GPSSubspace, GPSVoting
from fdigym.benchmarks.suites import builtin_suite
from fdigym.envs.rollout import run_episodes
from fdigym.envs.task import Task
from fdigym.isolation import (
    FalseAlarmSpec,
    Isolator,
    calibrated,
    persistent_level,
)

PAPER_ENV = {k: v for k, v in PAPER_KWARGS.items() if k != "fault_distribution"}
WELL_ISOLATED = ["WF36", "STP48", "N2", "N25", "PS3"]


def paper_ramp(component, magnitude):
    return {
        "operating_point": 9.0,
        "faults": [
            {
                "component": component,
                "shape": "ramp",
                "magnitude": magnitude,
                "onset": 1.0,
                "ramp_time": 1.0,
            }
        ],
    }


def paper_sine(component):
    """The paper suite's 10 % sine episode of ``component`` (Sec. 6.3, Figs. 6.3-6.6)."""
    (options,) = [
        e.options
        for e in builtin_suite("paper").episodes
        if e.faults and e.faults[0].shape == "sine" and e.faults[0].component == component
    ]
    return options


def outcomes(isolator, options, env_kwargs=PAPER_ENV, seed=0):
    return list(run_episodes(isolator, options, seed=seed, env_kwargs=env_kwargs).outcome)


#: The paper's conditions (a noise-free new engine at OP9): its fault-free GPV is of rounding
#: size, so the threshold is the floor (the board's calibration, for engines of every age,
#: also absorbs an aged engine's offsets).
PAPER_THRESHOLD = 1e-4


@pytest.mark.parametrize("cls", [GPSDirection, GPSSubspace, GPSVoting])
def test_paper_ramp_biases_of_five_components_are_isolated(cls):
    options = [paper_ramp(c, m) for c in WELL_ISOLATED for m in (-0.05, -0.10)]
    relations = 6 if cls is GPSVoting else 1  # the voting test has one threshold per relation
    isolator = cls(task=PAPER_ENV, threshold=np.full(relations, PAPER_THRESHOLD))
    assert outcomes(isolator, options) == ["correct"] * len(options)


def test_direction_method_does_not_isolate_a8_near_take_off():
    """Tables 6.2/6.3: the A8 GPV turns 40-60 deg away from its reference direction."""
    result = outcomes(
        GPSDirection(task=PAPER_ENV, threshold=PAPER_THRESHOLD),
        [paper_ramp("A8", -0.05), paper_ramp("A8", -0.10)],
    )
    assert "correct" not in result


def test_c7_sine_faults_direction_versus_subspace():
    direction = outcomes(
        GPSDirection(task=PAPER_ENV, threshold=PAPER_THRESHOLD),
        [paper_sine(c) for c in ("WF36", "STP48", "PS3", "N2", "N25")],
    )
    assert direction[:3] == ["correct"] * 3
    assert "correct" not in direction[3:]
    subspace = outcomes(
        GPSSubspace(task=PAPER_ENV, threshold=PAPER_THRESHOLD),
        [paper_sine("N2"), paper_sine("N25")],
    )
    assert subspace == ["correct", "correct"]


def test_fault_free_paper_episode_is_never_declared():
    options = [{"operating_point": 9.0, "faults": []}] * 3
    for cls in (GPSDirection, GPSSubspace, GPSVoting):
        assert outcomes(cls(task=PAPER_ENV), options) == ["correct_rejection"] * 3


def test_no_declarations_on_fault_free_ge21_v0_at_the_false_alarm_target():
    options = [{"faults": []}] * 300
    for cls in (GPSDirection, GPSSubspace, GPSVoting):
        isolator = cls(task=Task(false_alarms=FalseAlarmSpec(rate=0.01)))
        rate = np.mean(
            np.array(outcomes(isolator, options, env_kwargs={}, seed=123)) != ("correct_rejection")
        )
        # 300 fresh episodes at a 1 % target: 3 expected, more than 9 has p < 0.002.
        assert rate <= 0.03, (cls.name, rate)


def test_noisy_five_percent_biases_are_isolated_by_direction():
    rng = np.random.default_rng(4)
    options = [
        {
            "operating_point": float(rng.uniform(6, 9)),
            "faults": [{"component": c, "shape": "bias", "magnitude": -0.05, "onset": 2.0}],
        }
        for c in WELL_ISOLATED
        for _ in range(10)
    ]
    # With a start-up reference, the calibration for engines of every age stays tight.
    result = np.array(outcomes(GPSDirection(reference_time=0.8), options, env_kwargs={}, seed=9))
    assert np.mean(result == "correct") >= 0.95


def test_isolators_follow_the_protocol_and_restart_rows():
    isolator = GPSDirection(threshold=1e-4, task=PAPER_ENV)
    assert isinstance(isolator, Isolator) and isolator.obs_mode == "raw"
    isolator.reset(2)
    quiet, faulty = np.zeros(6), np.array([0.0, 0.0, -0.05, 0.0, 0.0, 0.0])  # PS3 bias
    actions = [isolator.act(np.stack([quiet, faulty]), np.zeros(2, bool)) for _ in range(60)]
    assert actions[-1].tolist() == [0, 6]
    # Row 1 restarts on a quiet engine: its filter and logic forget the fault.
    after = [isolator.act(np.stack([quiet, quiet]), np.array([False, k == 0])) for k in range(20)]
    assert all(a.tolist() == [0, 0] for a in after)


def test_given_threshold_skips_calibration():
    isolator = GPSVoting(threshold=np.full(6, 0.5))
    isolator.reset(1)
    np.testing.assert_array_equal(isolator.threshold, 0.5)


def test_bad_isolator_arguments_are_refused():
    with pytest.raises(ValueError, match="persistence"):
        GPSDirection(persistence=0)
    with pytest.raises(ValueError, match="isolation_margin"):
        GPSSubspace(isolation_margin=0.5)
    with pytest.raises(ValueError, match="line_tolerance"):
        GPSSubspace(line_tolerance=95)


def test_the_false_alarm_specification_sets_a_threshold_for_its_rate():
    rng = np.random.default_rng(0)
    stat = np.abs(rng.normal(size=(4000, 200)))
    spec = FalseAlarmSpec(rate=0.01, episodes=4000, corner_share=0.0)
    h = spec.threshold(persistent_level(stat, 3))
    fresh = np.abs(rng.normal(size=(20000, 200)))
    rate = np.mean(persistent_level(fresh, 3) > h)
    assert 0.006 < rate < 0.015
    # Several statistics share the rate, each column its own level.
    both = spec.threshold(persistent_level(np.stack([stat, 2 * stat], axis=2), 3), tests=2)
    assert both.shape == (2,) and both[1] == pytest.approx(2 * both[0])
    assert both[0] > h
    assert replace(spec, episodes=10).threshold(np.zeros(10), floor=1e-4) == 1e-4
    with pytest.raises(ValueError, match="10 peaks for a specification of 4000"):
        spec.threshold(np.zeros(10))


def test_the_threshold_is_never_below_a_corner_engines_peak():
    spec = FalseAlarmSpec(rate=0.01, episodes=1000)
    seeds, options = spec.calibration_engines()
    assert len(seeds) == 1100 and len(set(seeds)) == 1100 and seeds[:1000] == spec.seeds().tolist()
    assert options[:1000] == [{}] * 1000
    assert [o["deterioration"] for o in options[1000:1004]] == [0.0, 1.0, 0.0, 1.0]
    rng = np.random.default_rng(1)
    drawn = rng.exponential(size=1000)
    quiet = np.concatenate([drawn, np.zeros(100)])
    level = spec.threshold(quiet)
    assert level == replace(spec, corner_share=0.0).threshold(drawn)  # corners below: no change
    loud = np.concatenate([drawn, np.zeros(99), [level + 3.0]])  # one corner engine alarms
    assert spec.threshold(loud) == level + 3.0
    both = spec.threshold(np.stack([loud, quiet], axis=1), tests=2)
    assert both[0] == level + 3.0 and both[1] < level + 3.0
    levels = persistent_level(np.array([[0, 5, 5, 1, 9]]), 2)
    assert levels.tolist() == [5]


def test_a_calibration_runs_once_per_description_of_what_it_depends_on(tmp_path, monkeypatch):
    from fdigym import cache

    monkeypatch.setenv(cache.CACHE_ENV, str(tmp_path))  # nothing stored by an earlier run
    monkeypatch.setattr(cache, "SHIPPED", tmp_path / "shipped")
    runs = []

    def calibrate(level):
        runs.append(level)
        return level

    key = ["test-isolator", {"loop": "open", "noise": {"sensor": 0.002}}, 2000]
    assert calibrated(key, lambda: calibrate(3.0)) == 3.0
    # The same description, its dict keys in another order: the stored threshold.
    same = ["test-isolator", {"noise": {"sensor": 0.002}, "loop": "open"}, 2000]
    assert calibrated(same, lambda: calibrate(4.0)) == 3.0
    assert calibrated(["test-isolator", {"loop": "closed"}, 2000], lambda: calibrate(5.0)) == 5.0
    assert runs == [3.0, 5.0]
