"""Fault models (paper Sec. 4): each shape gives the signal it names; bad dicts are refused."""

import numpy as np
import pytest

from fdigym.benchmarks.suites import builtin_suite
from fdigym.envs.episodes import SHIFT_STUCK_ACTUATOR_OFFSET
from fdigym.envs.ge21 import ACTUATORS, COMPONENTS
from fdigym.envs.ge21_env import simulate_observations
from fdigym.faults import DEAD_VALUE, Fault, FaultSchedule, parse_faults

T = np.array([0.0, 0.5, 1.0, 1.25, 1.5, 2.0, 3.0])
TRUE = 0.01 * np.arange(len(T))  # a moving true value, so replacing shapes are visible


def signal(d):
    return Fault.from_dict(d, COMPONENTS).apply(T, TRUE) - TRUE


def test_bias_is_a_step_at_onset():
    s = signal({"component": "N2", "shape": "bias", "magnitude": -0.1, "onset": 1.0})
    np.testing.assert_allclose(s, [0, 0, -0.1, -0.1, -0.1, -0.1, -0.1])


def test_ramp_rises_linearly_then_holds():
    s = signal(
        {"component": "A8", "shape": "ramp", "magnitude": -0.1, "onset": 1.0, "ramp_time": 1.0}
    )
    np.testing.assert_allclose(s, [0, 0, 0, -0.025, -0.05, -0.1, -0.1], atol=1e-15)


def test_sine_follows_its_period():
    s = signal({"component": "PS3", "shape": "sine", "magnitude": 0.1, "onset": 1.0, "period": 2.0})
    np.testing.assert_allclose(s, 0.1 * np.sin(np.pi * np.maximum(T - 1.0, 0.0)), atol=1e-15)
    assert s[3] == pytest.approx(0.1 * np.sin(np.pi / 4))


def test_drift_grows_with_rate():
    s = signal({"component": "WF36", "shape": "drift", "rate": 0.02, "onset": 1.0})
    np.testing.assert_allclose(s, [0, 0, 0, 0.005, 0.01, 0.02, 0.04], atol=1e-15)


def test_stuck_holds_the_value_at_onset_by_default():
    out = Fault.from_dict({"component": "N25", "shape": "stuck", "onset": 1.0}, COMPONENTS).apply(
        T, TRUE
    )
    np.testing.assert_allclose(out, [0.0, 0.01, 0.02, 0.02, 0.02, 0.02, 0.02])


def test_stuck_at_a_given_value():
    out = Fault.from_dict(
        {"component": "N25", "shape": "stuck", "onset": 1.0, "value": 0.3}, COMPONENTS
    ).apply(T, TRUE)
    np.testing.assert_allclose(out, [0.0, 0.01, 0.3, 0.3, 0.3, 0.3, 0.3])


def test_dead_reads_absolute_zero():
    out = Fault.from_dict({"component": "STP48", "shape": "dead", "onset": 0.5}, COMPONENTS).apply(
        T, TRUE
    )
    np.testing.assert_allclose(out, [0.0, DEAD_VALUE, *[DEAD_VALUE] * 5])


@pytest.mark.parametrize(
    ("d", "needle"),
    [
        ({"component": "XX", "shape": "bias", "magnitude": 1, "onset": 0}, "'XX'"),
        ({"component": "N2", "shape": "spike", "onset": 0}, "'spike'"),
        ({"component": "N2", "shape": "bias", "onset": 0}, "magnitude"),
        ({"component": "N2", "shape": "bias", "magnitude": 1, "onset": 0, "size": 2}, "size"),
        (
            {"component": "N2", "shape": "ramp", "magnitude": 1, "onset": 0, "ramp_time": 0},
            "ramp_time=0",
        ),
        (
            {"component": "N2", "shape": "sine", "magnitude": 1, "onset": 0, "period": -1},
            "period=-1",
        ),
        ({"component": "N2", "shape": "bias", "magnitude": "big", "onset": 0}, "'big'"),
        ({"component": "N2", "shape": "bias", "magnitude": float("nan"), "onset": 0}, "nan"),
        ({"component": "N2", "shape": "dead", "onset": -1.0}, "onset=-1.0"),
        ({"shape": "dead", "onset": 1.0}, "component"),
        ("bias", "dict"),
    ],
)
def test_bad_fault_dicts_name_the_bad_value(d, needle):
    with pytest.raises(ValueError, match=needle):
        Fault.from_dict(d, COMPONENTS)


def test_parse_faults_refuses_a_single_dict_and_accepts_empty():
    assert parse_faults([], COMPONENTS) == []
    with pytest.raises(ValueError, match="list"):
        parse_faults({"component": "N2", "shape": "dead", "onset": 0}, COMPONENTS)


def test_to_dict_round_trips():
    d = {"component": "A8", "shape": "ramp", "magnitude": -0.05, "onset": 1.0, "ramp_time": 1.0}
    assert Fault.from_dict(d, COMPONENTS).to_dict() == d


def test_schedule_applies_several_faults_per_engine_and_resets_rows():
    schedule = FaultSchedule(3, ["N2", "N25", "PS3"])
    bias = Fault.from_dict(
        {"component": "N2", "shape": "bias", "magnitude": 0.1, "onset": 0}, COMPONENTS
    )
    drift = Fault.from_dict(
        {"component": "N2", "shape": "drift", "rate": 0.1, "onset": 1.0}, COMPONENTS
    )
    dead = Fault.from_dict({"component": "PS3", "shape": "dead", "onset": 0.5}, COMPONENTS)
    actuator = Fault.from_dict({"component": "A8", "shape": "dead", "onset": 0}, COMPONENTS)
    schedule.set([0, 1, 2], [[bias, drift], [dead, actuator], []])
    t = np.array([2.0, 2.0, 2.0])
    out = schedule.apply(t, np.zeros((3, 3)))
    np.testing.assert_allclose(out, [[0.2, 0, 0], [0, 0, DEAD_VALUE], [0, 0, 0]])
    np.testing.assert_array_equal(
        schedule.active(t), [[True, False, False], [False, False, True], [False] * 3]
    )
    schedule.set([0], [[]])
    np.testing.assert_allclose(schedule.apply(t, np.zeros((3, 3)))[0], 0.0)
    np.testing.assert_array_equal(schedule.active(np.array([0.1, 0.1, 0.1])), np.zeros((3, 3)))


def test_shift_stuck_actuators_seize_away_from_their_trim():
    # Held at its constant open-loop command a stuck actuator changes nothing: shift's seize
    # 5-15 % away from the trim, so that each one moves the engine from its onset on.
    suite = builtin_suite("shift")
    stuck = [
        e
        for e in suite.episodes
        for f in e.faults
        if f.shape == "stuck" and f.component in ACTUATORS
    ]
    assert len(stuck) > 100
    values = np.array([abs(e.faults[0].value) for e in stuck])
    assert values.min() >= SHIFT_STUCK_ACTUATOR_OFFSET[0]
    assert values.max() <= SHIFT_STUCK_ACTUATOR_OFFSET[1]
    e = stuck[0]
    fault_free = {**e.options, "faults": []}
    faulty, healthy = (
        simulate_observations(1, seed=e.seed, options=[o], **suite.env_kwargs)[0]
        for o in (e.options, fault_free)
    )
    onset = int(np.ceil(e.faults[0].onset / 0.02))
    # The same seed draws the same noise: before onset the runs agree to the bit.
    np.testing.assert_array_equal(faulty[:onset], healthy[:onset])
    assert np.abs(faulty[onset + 50 :, :3] - healthy[onset + 50 :, :3]).max() > 0.01
