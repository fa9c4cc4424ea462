"""The task an isolator is built for and scored on: the env configuration it watches, the
false-alarm target its thresholds are calibrated for, and the deadline its declarations are
scored against, validated once where they enter (a suite file, the command line, ``gym.make``
kwargs) and passed on whole."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from fdigym.checks import real
from fdigym.envs.config import EnvConfig
from fdigym.isolation import FalseAlarmSpec, Isolator, observation_kwargs
from fdigym.metrics import DEFAULT_DEADLINE_S

#: Longest deadline, in seconds (a deadline past every episode's end means "any time").
MAX_DEADLINE_S = 1e6


@dataclass(frozen=True)
class Task:
    """A validated task.

    Parameters
    ----------
    env_kwargs : mapping
        The env's kwargs as given (``fdigym/GE21-v0``'s; what the calibrations' keys and the
        records name), validated into :attr:`config`.
    false_alarms : FalseAlarmSpec
        The false-alarm target every threshold of the task is calibrated for, and how.
    deadline_s : float
        Seconds from onset within which a correct declaration counts for ``score``.
    """

    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    false_alarms: FalseAlarmSpec = field(default_factory=FalseAlarmSpec)
    deadline_s: float = DEFAULT_DEADLINE_S
    config: EnvConfig = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.env_kwargs, Mapping):
            raise ValueError(f"env_kwargs={self.env_kwargs!r} must be a dict of env kwargs")
        if not isinstance(self.false_alarms, FalseAlarmSpec):
            raise ValueError(
                f"false_alarms={self.false_alarms!r} must be a fdigym.isolation.FalseAlarmSpec"
            )
        deadline = real("deadline_s", self.deadline_s, low=0.0, high=MAX_DEADLINE_S, low_open=True)
        object.__setattr__(self, "env_kwargs", dict(self.env_kwargs))
        object.__setattr__(self, "deadline_s", deadline)
        object.__setattr__(self, "config", EnvConfig.from_kwargs(**self.env_kwargs))

    @classmethod
    def of(cls, task: Task | Mapping[str, Any] | None) -> Task:
        """``task`` itself, or the task of env kwargs (``None``: the env's defaults) with the
        benchmark's false-alarm target and deadline."""
        if isinstance(task, Task):
            return task
        return cls(env_kwargs=dict(task or {}))

    def with_env(self, **changes: Any) -> Task:
        """The same task on the env kwargs with ``changes``."""
        return Task({**self.env_kwargs, **changes}, self.false_alarms, self.deadline_s)

    def fault_free_kwargs(self) -> dict:
        """Env kwargs of the task's calibration engines: no fault, engines of every age the
        false-alarm specification states, the configuration's envelope."""
        return self.false_alarms.fault_free_kwargs(self.env_kwargs)

    def calibration_kwargs(self, isolator: Isolator) -> dict:
        """Env kwargs of the fault-free episodes that calibrate ``isolator`` for this task:
        its observations, no fault, engines of every age over the configuration's envelope."""
        return {**self.fault_free_kwargs(), **observation_kwargs(isolator)}
