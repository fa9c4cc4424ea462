"""glr-bank: the sequential GLR isolator, its calibration and scheduling, and the start-up
health reference of the Kalman-family baselines."""

import numpy as np
import pytest

from fdigym.baselines.glr import THRESHOLD_FLOOR, GLRBank
from fdigym.baselines.kalman import CusumGPV, KalmanBank, ScheduledKalmanBank
from fdigym.envs.config import EnvConfig
from fdigym.envs.ge21 import COMPONENTS, linear_model_op9
from fdigym.envs.ge21_env import simulate_observations
from fdigym.envs.innovations import grid_nodes, innovation_filter, nearest_node, scheduled_filters
from fdigym.envs.rollout import run_episodes
from fdigym.envs.task import Task
from fdigym.isolation import FalseAlarmSpec, tail_threshold

SHAPES = {
    "bias": {"magnitude": 0.05},
    "ramp": {"magnitude": 0.05, "ramp_time": 1.0},
    "drift": {"rate": 0.05},
    "sine": {"magnitude": 0.05, "period": 2.0},
}


@pytest.fixture(scope="module")
def calibrated():
    """A glr-bank calibrated on few episodes for a 1 % target (the shipped default is 2000
    episodes for 1e-3), on 8 s episodes."""
    return GLRBank(task=Task({"episode_seconds": 8.0}, FalseAlarmSpec(rate=0.01, episodes=300)))


@pytest.mark.parametrize("op", [3.0, 6.0, 9.0])
def test_isolates_forced_5_percent_faults_of_every_shape(calibrated, op):
    options = [
        {
            "operating_point": op,
            "faults": [{"component": c, "shape": shape, "onset": 2.0, **params}],
        }
        for shape, params in SHAPES.items()
        for c in COMPONENTS
    ]
    records = run_episodes(
        calibrated,
        options,
        seed=list(range(100, 100 + len(options))),
        env_kwargs={"episode_seconds": 8.0},
    )
    truth = [o["faults"][0]["component"] for o in options]
    assert list(records.declared) == truth
    assert set(records.outcome) == {"correct"}
    assert np.nanmax(records.delay) < 3.0


def test_fault_free_statistic_stays_below_threshold_at_the_calibrated_rate(calibrated):
    # Fresh fault-free episodes (other seeds than the calibration's), aged engines included.
    peaks = calibrated.fault_free_peaks(list(range(1_700_000, 1_700_600)))
    rate = float(np.mean(peaks > calibrated.threshold))
    # 1 % target; 600 episodes: binomial 99th percentile of the count is 13 (2.2 %).
    assert rate <= 0.022


def test_no_declaration_while_the_reference_is_learned():
    iso = GLRBank(threshold=1e-9, isolation_odds=1.0001, task={"episode_seconds": 2.0})
    options = [{"faults": [{"component": "N2", "shape": "bias", "magnitude": 0.5, "onset": 0.0}]}]
    obs = simulate_observations(
        1, seed=3, options=options, observe_operating_point=True, episode_seconds=2.0
    )
    iso.reset(1)
    actions = [int(iso.act(obs[:, k], np.array([k == 0]))[0]) for k in range(obs.shape[1])]
    assert set(actions[: iso.reference_steps]) == {0}
    assert max(actions) > 0


def test_needs_the_operating_point_and_names_the_kwarg():
    iso = GLRBank(threshold=50.0)
    iso.reset(2)
    with pytest.raises(ValueError, match="observe_operating_point=True"):
        iso.act(np.zeros((2, 6)), np.ones(2, dtype=bool))
    with pytest.raises(ValueError, match="isolation_odds=1.0 must be > 1"):
        GLRBank(isolation_odds=1.0)


def test_scheduling_reproduces_the_op9_design_at_op9():
    config = EnvConfig.from_kwargs()
    filters = scheduled_filters(config)
    node = int(nearest_node(np.array([9.0]))[0])
    assert grid_nodes()[node] == 9.0 and len(filters) == len(grid_nodes())
    sysd = linear_model_op9().sample(config.dt, method="zoh")
    # Table 3.2's model, to rounding (its B is stored as the surrogate's torque balance).
    np.testing.assert_allclose(filters[node].F, sysd.A, rtol=0, atol=1e-15)
    np.testing.assert_allclose(filters[node].G, sysd.B, rtol=0, atol=1e-15)
    np.testing.assert_allclose(filters[node].D, sysd.D, rtol=0, atol=1e-15)
    again = innovation_filter(9.0, 0.0, config)
    np.testing.assert_array_equal(filters[node].Aq, again.Aq)
    assert not np.allclose(filters[0].F, filters[node].F)  # OP1 is another design


def test_tail_threshold_extrapolates_an_exponential_tail():
    rng = np.random.default_rng(0)
    peaks = 10.0 + rng.exponential(4.0, 20_000)
    # P(peak > h) = exp(-(h - 10) / 4): the 1e-3 level is 10 + 4 ln(1000) = 37.6.
    assert tail_threshold(peaks, 1e-3) == pytest.approx(10 + 4 * np.log(1000), rel=0.03)
    assert tail_threshold(peaks + 20, 0.2) == pytest.approx(np.quantile(peaks + 20, 0.8), rel=0.01)
    assert tail_threshold(np.zeros(100), 1e-3, THRESHOLD_FLOOR) == 25.0  # the floor


@pytest.mark.parametrize("cls", [KalmanBank, ScheduledKalmanBank, CusumGPV])
def test_kalman_family_does_not_alarm_on_aged_engines(cls):
    kwargs = {"episode_seconds": 10.0}
    task = Task(kwargs, FalseAlarmSpec(episodes=200))
    iso = cls(task=task)
    options = [
        {"operating_point": float(op), "deterioration": float(d), "faults": []}
        for op, d in zip(np.linspace(1, 9, 100), np.tile([0.5, 1.0], 50), strict=True)
    ]
    records = run_episodes(iso, options, seed=list(range(1_600_000, 1_600_100)), env_kwargs=kwargs)
    assert np.mean(records.outcome == "false_alarm") <= 0.01
    # Without the start-up reference the aged engines' trim reads as a fault: calibrated for
    # engines of every age, the threshold rises to absorb it, and sensitivity is lost.
    paper_like = cls(task=task, reference_time=None)
    paper_like.reset(1)
    assert np.median(paper_like.threshold) > 3 * np.median(iso.threshold)
