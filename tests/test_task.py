"""The task: validated once where it enters, passed whole; the false-alarm specification
validates its fields; a suite may state its own target, and its entries calibrate for it."""

import pytest

from fdigym.benchmarks.registry import make_isolator
from fdigym.benchmarks.suites import Suite, suite_from_dict
from fdigym.envs.config import EnvConfig
from fdigym.envs.task import Task
from fdigym.isolation import FalseAlarmSpec


def test_a_task_validates_its_parts_and_keeps_the_kwargs_as_given():
    task = Task({"loop": "open"}, FalseAlarmSpec(rate=0.01), 3.0)
    assert task.config == EnvConfig.from_kwargs(loop="open") and task.env_kwargs == {"loop": "open"}
    assert (
        Task.of(task) is task
        and Task.of(None) == Task()
        and Task.of({"dt": 0.01}).config.dt == 0.01
    )
    assert task.with_env(dt=0.01).config.dt == 0.01 and task.with_env(dt=0.01).deadline_s == 3.0
    with pytest.raises(ValueError, match="unknown GE21 env kwarg"):
        Task({"loops": "open"})
    with pytest.raises(ValueError, match="deadline_s=0"):
        Task(deadline_s=0)
    with pytest.raises(ValueError, match="false_alarms=0.01 must be a"):
        Task(false_alarms=0.01)


def test_the_calibration_engines_are_the_tasks_configuration_fault_free_at_every_age():
    task = Task({"loop": "open", "episode_seconds": 6.0}, FalseAlarmSpec(deterioration=(0.2, 0.8)))
    kwargs = task.calibration_kwargs(make_isolator("glr-bank", task))
    assert kwargs["loop"] == "open" and kwargs["episode_seconds"] == 6.0
    assert kwargs["deterioration"] == (0.2, 0.8)
    assert kwargs["fault_distribution"] == {"probability": 0.0}
    assert kwargs["obs_mode"] == "raw" and kwargs["observe_operating_point"] is True


@pytest.mark.parametrize(
    "fields, message",
    [
        ({"rate": 0.0}, "rate=0.0"),
        ({"rate": 1.5}, "rate=1.5"),
        ({"episodes": 0}, "episodes=0 must be >= 1"),
        ({"episodes": 2.5}, "episodes=2.5 must be a whole number"),
        ({"deterioration": (0.5, 0.2)}, "deterioration=\\(0.5, 0.2\\)"),
        ({"tail_quantile": 1.5}, "tail_quantile=1.5"),
        ({"corner_share": -0.1}, "corner_share=-0.1"),
    ],
)
def test_the_false_alarm_specification_refuses_bad_fields_by_name(fields, message):
    with pytest.raises(ValueError, match=message):
        FalseAlarmSpec(**fields)


def test_a_suite_states_its_false_alarm_target_and_its_entries_calibrate_for_it():
    spec = FalseAlarmSpec.from_dict({"rate": 0.01, "episodes": 300})
    assert spec == FalseAlarmSpec(rate=0.01, episodes=300)
    with pytest.raises(ValueError, match=r"unknown false-alarm field\(s\) \['target'\]"):
        FalseAlarmSpec.from_dict({"target": 0.01})
    shape = {
        "name": "stated",
        "env": {"id": "fdigym/GE21-v0", "kwargs": {"episode_seconds": 4.0}},
        "false_alarms": {"rate": 0.01, "episodes": 300},
        "episodes": [{"seed": 3, "options": {"faults": []}}],
    }
    suite = suite_from_dict(shape)
    assert suite.task.false_alarms == spec
    assert suite.to_dict()["false_alarms"] == spec.key()
    assert suite.record()["false_alarms"] == spec.key()
    plain = Suite("plain", {"episode_seconds": 4.0}, shape["episodes"])
    assert "false_alarms" not in plain.to_dict() and plain.digest != suite.digest
    with pytest.raises(ValueError, match="rate=2"):
        suite_from_dict({**shape, "false_alarms": {"rate": 2}})
    # the entry calibrates for the suite's 1 % on its 300 (+30 corner) engines
    from fdigym.baselines.glr import THRESHOLD_FLOOR

    bank = make_isolator("glr-bank", suite.task)
    bank.reset(1)
    peaks = bank.fault_free_peaks(*spec.calibration_engines())
    assert len(peaks) == 330
    assert bank.threshold == spec.threshold(peaks, THRESHOLD_FLOOR)


def test_a_factory_taking_env_kwargs_is_refused_with_the_advice():
    import sys
    import types

    module = types.ModuleType("_old_style_plugin")

    class Old:
        name, obs_mode = "old", "raw"

        def __init__(self, env_kwargs=None):
            pass

    module.Old = Old
    sys.modules["_old_style_plugin"] = module
    try:
        with pytest.raises(ValueError, match="takes env_kwargs: a factory takes task"):
            make_isolator("_old_style_plugin:Old")
    finally:
        del sys.modules["_old_style_plugin"]
