"""What the RL set agent (``ppo-sets``) trains on: its observations of multi-fault episodes,
recorded once (:func:`record_set_streams`), and a stable-baselines3 ``VecEnv`` that replays
them (:class:`SetReplayEnv`) with the agent's declared set and its rewards.

In ``fdigym/GE21Multi-v0`` a declaration changes the declared set and the reward, never the
engine: the engine is stepped as if nobody declared, so what the agent reads at a decision
does not depend on what it declared before, except for the declared set itself. Recording
the teacher's logits at every decision sample of an episode once and replaying them with the
set the agent builds is therefore the env, decision for decision (a test checks the replayed
declarations against the deployed agent's), without recomputing the GLR set bank (about 80
us per engine-step) in every epoch of training.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

from fdigym.agents.multi_label import CHUNK, SetClassifier, SetFeatures
from fdigym.envs.core import Episode
from fdigym.envs.ge21 import COMPONENTS
from fdigym.envs.ge21_env import simulate_observations
from fdigym.envs.task import Task
from fdigym.isolation import FIRST_DECLARATION, KEEP_WATCHING

#: The teacher's logits are divided by this in the agent's observation, and bounded by
#: :data:`LOGIT_BOUND` (beyond it a fault is plain).
LOGIT_SCALE = 10.0
LOGIT_BOUND = 5.0


def agent_observation(logits: np.ndarray, declared: np.ndarray) -> np.ndarray:
    """The set agent's observation ``(n, 12)``: the teacher's logit per component over
    :data:`LOGIT_SCALE` (clipped to :data:`LOGIT_BOUND`) and the declared set (0/1)."""
    scaled = np.clip(logits / LOGIT_SCALE, -LOGIT_BOUND, LOGIT_BOUND)
    return np.hstack([scaled, declared]).astype(np.float32)


def observation_space() -> spaces.Box:
    """The space of :func:`agent_observation`."""
    return spaces.Box(-LOGIT_BOUND, LOGIT_BOUND, (2 * len(COMPONENTS),), dtype=np.float32)


def declarable(ready: np.ndarray, declared: np.ndarray) -> np.ndarray:
    """Action masks ``(n, 7)``: watching always; a component once the row is ready (the
    bank's start-up reference learned) and while it is not declared."""
    masks = np.ones((len(ready), len(COMPONENTS) + 1), dtype=bool)
    masks[:, FIRST_DECLARATION:] = ready[:, None] & ~declared
    return masks


@dataclass
class SetStreams:
    """Recorded decisions of ``E`` episodes, ``D`` decisions each (every ``action_repeat``-th
    sample from the episode's start): the teacher's logits ``(E, D, 6)``, readiness
    ``(E, D)``, the decisions' times ``(D,)`` (seconds: the
    env's time of a declaration made at the decision, one sample after its reading) and
    each component's onset ``(E, 6)`` (inf: never fails); ``faults`` per episode, for the
    set metrics."""

    logits: np.ndarray
    ready: np.ndarray
    times: np.ndarray
    onset: np.ndarray
    faults: list[tuple]

    def __len__(self) -> int:
        return len(self.onset)


def record_set_streams(
    teacher: SetClassifier,
    episodes: Sequence[Episode] | None,
    action_repeat: int,
    env_kwargs: dict | None = None,
    *,
    seeds: Sequence[int] | None = None,
    progress: Callable[[int], None] | None = None,
) -> SetStreams:
    """The decisions of ``episodes`` (or of the fault-free engines of ``seeds`` where
    ``episodes`` is None) in the configuration ``env_kwargs``, as the agent reads them."""
    env_kwargs = dict(env_kwargs or {})
    task = Task(env_kwargs)
    dt = task.config.dt
    seeds = [e.seed for e in episodes] if episodes is not None else list(seeds or [])
    parts: list[tuple[np.ndarray, np.ndarray]] = []
    for start in range(0, len(seeds), CHUNK):
        part = slice(start, start + CHUNK)
        obs = simulate_observations(
            len(seeds[part]),
            seed=seeds[part],
            options=None if episodes is None else [e.options for e in episodes[part]],
            observe_operating_point=True,
            **env_kwargs,
        )
        parts.append(_decision_logits(teacher, obs, action_repeat, task))
        if progress is not None:
            progress(len(seeds[part]))
    logits = np.concatenate([p[0] for p in parts])
    onset = np.full((len(seeds), len(COMPONENTS)), np.inf)
    faults = [tuple(e.faults) for e in episodes] if episodes is not None else [()] * len(seeds)
    for i, episode_faults in enumerate(faults):
        for f in episode_faults:
            onset[i, COMPONENTS.index(f.component)] = f.onset
    times = (np.arange(logits.shape[1]) * action_repeat + 1) * dt
    return SetStreams(logits, np.concatenate([p[1] for p in parts]), times, onset, faults)


def _decision_logits(
    teacher: SetClassifier, obs: np.ndarray, action_repeat: int, task: Task
) -> tuple[np.ndarray, np.ndarray]:
    """The teacher's logits ``(n, D, 6)`` and readiness ``(n, D)`` at every
    ``action_repeat``-th sample of observations ``obs`` ``(n, samples, 7)``."""
    stream = SetFeatures(task)
    stream.reset(len(obs))
    done = np.ones(len(obs), dtype=bool)
    logits, ready = [], []
    for k in range(obs.shape[1]):
        features, referenced = stream.update(obs[:, k], done)
        done[:] = False
        if k % action_repeat == 0:
            logits.append(teacher.logits(features))
            ready.append(referenced)
    return np.stack(logits, axis=1).astype(np.float32), np.stack(ready, axis=1)


class SetReplayEnv(VecEnv):
    """A stable-baselines3 ``VecEnv`` of ``num_envs`` rows replaying recorded episodes
    (:class:`SetStreams`, in a shuffled order, cycling), one decision per step.

    Actions as ``fdigym/GE21Multi-v0``'s (0 watches, ``k`` declares component ``k - 1``);
    masks (:meth:`action_masks`) allow a component once the row is ready and while it is not
    declared. A declaration adds its component to the row's set and earns, judged at the
    decision's time, ``rewards[0]`` where that component has failed, ``rewards[1]`` where it
    has not but another undeclared one has (a confusion), ``rewards[2]`` where no undeclared
    component has failed (a false alarm); watching earns 0. An episode ends after its last
    decision.
    """

    #: It does not render (what SB3 asks of every VecEnv).
    render_mode = None

    def __init__(
        self,
        streams: SetStreams,
        num_envs: int,
        rewards: tuple[float, float, float],
        seed: int = 0,
    ):
        super().__init__(num_envs, observation_space(), spaces.Discrete(len(COMPONENTS) + 1))
        self.streams, self.rewards = streams, tuple(float(r) for r in rewards)
        self._rng = np.random.default_rng(seed)
        self._order = self._rng.permutation(len(streams))
        self._next = 0
        self._episode = np.zeros(num_envs, dtype=np.int64)
        self._decision = np.zeros(num_envs, dtype=np.int64)
        self._declared = np.zeros((num_envs, len(COMPONENTS)), dtype=bool)
        self._actions = np.zeros(num_envs, dtype=np.int64)

    def _start(self, rows: np.ndarray) -> None:
        for i in rows:
            if self._next == len(self._order):
                self._order, self._next = self._rng.permutation(len(self.streams)), 0
            self._episode[i] = self._order[self._next]
            self._next += 1
        self._decision[rows] = 0
        self._declared[rows] = False

    def _observe(self) -> np.ndarray:
        e, d = self._episode, self._decision
        return agent_observation(self.streams.logits[e, d], self._declared)

    def reset(self) -> np.ndarray:
        self._start(np.arange(self.num_envs))
        return self._observe()

    def action_masks(self) -> np.ndarray:
        return declarable(self.streams.ready[self._episode, self._decision], self._declared)

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions, dtype=np.int64).reshape(self.num_envs)
        self._actions = np.where(self.action_masks()[np.arange(self.num_envs), actions], actions, 0)

    def step_wait(self):
        rewards = self._judge(self._actions)
        self._decision += 1
        dones = self._decision == self.streams.logits.shape[1]
        infos: list[dict] = [{} for _ in range(self.num_envs)]
        ended = np.flatnonzero(dones)
        if ended.size:
            last = self._decision.copy()
            self._decision[ended] -= 1
            terminal = self._observe()
            self._decision = last
            for i in ended:
                infos[i] = {"terminal_observation": terminal[i], "TimeLimit.truncated": False}
            self._start(ended)
        return self._observe(), rewards.astype(np.float32), dones, infos

    def _judge(self, actions: np.ndarray) -> np.ndarray:
        """Each row's reward for its action (class docstring); declared sets updated."""
        correct, wrong, false_alarm = self.rewards
        rows = np.flatnonzero(actions > KEEP_WATCHING)
        out = np.zeros(self.num_envs)
        if rows.size:
            components = actions[rows] - FIRST_DECLARATION
            t = self.streams.times[self._decision[rows]]
            failed = self.streams.onset[self._episode[rows]] <= t[:, None]
            waiting = (failed & ~self._declared[rows]).any(axis=1)
            right = failed[np.arange(rows.size), components]
            out[rows] = np.where(right, correct, np.where(waiting, wrong, false_alarm))
            self._declared[rows, components] = True
        return out

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices=None) -> list:
        if attr_name == "action_masks":
            return [self.action_masks] * len(self._get_indices(indices))
        return [getattr(self, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list:
        rows = list(self._get_indices(indices))
        if method_name == "action_masks":
            return list(self.action_masks()[rows])
        return [getattr(self, method_name)(*args, **kwargs)] * len(rows)

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._get_indices(indices))
