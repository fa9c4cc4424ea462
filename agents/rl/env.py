"""The stable-baselines3 ``VecEnv`` adapter of the RL agents over the native vector env:
action repeat, warm-up masks for MaskablePPO, the episodes of a split fed row by row, and the
agents' ``glr`` observations (:class:`GLRObservations`).

stable-baselines3 does not take a Gymnasium ``VectorEnv``: :class:`SB3VecEnv` runs
:class:`~fdigym.envs.ge21_env.GE21VectorEnv` in same-step autoreset mode and returns what SB3
expects (``reset()`` gives observations only; ``step_wait()`` gives ``obs, rewards, dones,
infos`` with ``infos[i]["terminal_observation"]``), so agents train at vector speed.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

from fdigym.agents.features import GLR_FEATURES, GLR_PROFILES, GLRStream
from fdigym.envs.ge21_env import GE21VectorEnv
from fdigym.envs.reference import REFERENCE_TIME, StartupReference
from fdigym.envs.task import Task
from fdigym.isolation import FIRST_DECLARATION, KEEP_WATCHING, declared_component

#: Observation kinds of the RL agents: the env's ``innovations`` mode, or
#: :class:`GLRObservations` of its raw readings.
OBSERVATIONS = ("innovations", "glr")


class GLRObservations:
    """The ``glr`` observations of an RL agent, ``(n, GLR_FEATURES + 6 GLR_PROFILES)``: the
    GLR features (:class:`~fdigym.agents.features.GLRStream`, for the loop, sample time and
    noise of its task's env) of a decision's sample, then each GLR statistic's smallest value
    since the row's previous decision: the evidence that persisted over the samples the
    decision covers (the classifiers' stopping rule asks the same of consecutive samples).

    :meth:`update` takes every raw sample (the statistics need all of them), :meth:`observe`
    the decision's observations (and starts the rows' next persistence window).
    """

    size = GLR_FEATURES + 6 * GLR_PROFILES
    #: Bound of the observation space (``log(1 + Lambda)`` of any reachable statistic is far
    #: below it).
    bound = 1e4

    def __init__(self, task: Task | dict | None = None):
        self.stream = GLRStream(task)
        self.space = spaces.Box(0.0, self.bound, (self.size,), dtype=np.float32)

    def reset(self, n: int) -> None:
        self.stream.reset(int(n))
        self.last = np.zeros((int(n), GLR_FEATURES), dtype=np.float32)
        self.ready = np.zeros(int(n), dtype=bool)
        self._persisted = np.full((int(n), 6 * GLR_PROFILES), np.inf, dtype=np.float32)

    def update(self, obs: np.ndarray, restart: np.ndarray) -> None:
        """Add a raw sample with the operating point ``(n, 7)`` to every row (``restart`` rows
        begin a new episode with it)."""
        x, self.ready = self.stream.update(obs, np.asarray(restart, dtype=bool))
        self.last = x[:, 0]
        self._persisted[restart] = np.inf
        np.minimum(self._persisted, self.last[:, : 6 * GLR_PROFILES], out=self._persisted)

    def observe(self, rows: np.ndarray | None = None) -> np.ndarray:
        """The observations of ``rows`` (all by default), whose persistence windows restart."""
        rows = np.arange(len(self.last)) if rows is None else np.asarray(rows)
        out = np.hstack([self.last[rows], self._persisted[rows]])
        self._persisted[rows] = np.inf
        return np.minimum(out, self.bound)


def checked_declaration_rewards(given: object) -> tuple[float, float, float] | None:
    """The rewards ``(correct, wrong, false_alarm)`` of declarations that do not end the
    episode (:class:`SB3VecEnv`), validated: ``correct > 0 > wrong``, ``false_alarm < 0``;
    ``None`` (declarations end it) passes."""
    if given is None:
        return None
    try:
        rewards = tuple(float(r) for r in given)  # type: ignore[attr-defined]
    except (TypeError, ValueError):
        rewards = ()
    if len(rewards) != 3 or not (rewards[0] > 0 > rewards[1] and rewards[2] < 0):
        raise ValueError(
            f"declaration_rewards={given!r} must be (correct, wrong, false_alarm) with "
            "correct > 0 > wrong and false_alarm < 0, or None"
        )
    return rewards  # type: ignore[return-value]


class SB3VecEnv(VecEnv):
    """A stable-baselines3 ``VecEnv`` over ``num_envs`` engines of the native vector env.

    One step of this env is ``action_repeat`` samples of the engines: the action, then
    watching; the rewards of a row's episode are summed, and a row whose episode ended starts
    the next one (in the same step). ``episodes``, a pair of seed and option lists, feeds
    every row's next episode in turn (cycling); without it the env draws its own. With
    ``observations`` (:class:`GLRObservations` of the env's raw readings with the operating
    point) the agent sees those instead of the env's. In ``innovations`` mode and with
    ``observations``, declarations while the start-up reference is learned are taken as
    watching, and so are those :attr:`shield` (a function of the observations handed out,
    set by the trainer) does not allow (:meth:`action_masks` says so to MaskablePPO).

    With ``declaration_rewards`` ``(correct, wrong, false_alarm)``, a training protocol: a
    declaration does not end the episode, it earns ``correct`` where its component has
    failed, ``wrong`` where another has and ``false_alarm`` where none has (yet), and the
    engine goes on being watched. Every decision then tells the agent what its declaration
    would have been worth, rather than one declaration per episode.
    """

    def __init__(
        self,
        num_envs: int,
        *,
        action_repeat: int = 1,
        episodes: tuple[list[int], list[dict]] | None = None,
        observations: GLRObservations | None = None,
        declaration_rewards: tuple[float, float, float] | None = None,
        **env_kwargs: Any,
    ):
        self.venv = GE21VectorEnv(num_envs=num_envs, autoreset_mode="same_step", **env_kwargs)
        self.declaration_rewards = checked_declaration_rewards(declaration_rewards)
        self.observations = observations
        self.shield: Callable[[np.ndarray], np.ndarray] | None = None
        space = self.venv.single_observation_space if observations is None else observations.space
        super().__init__(num_envs, space, self.venv.single_action_space)
        self.action_repeat = int(action_repeat)
        self.episodes = episodes
        self._next = 0
        self._actions = np.zeros(num_envs, dtype=np.int64)
        self._samples = np.zeros(num_envs, dtype=np.int64)
        config = self.venv.config
        self._warm_up = (
            StartupReference.steps_for(REFERENCE_TIME, config.dt)
            if config.obs_mode == "innovations" or observations is not None
            else 0
        )
        self._handed_out = np.zeros((num_envs, *space.shape), dtype=np.float32)
        self._allowed = np.ones(num_envs, dtype=bool)

    def set_episodes(self, episodes: tuple[list[int], list[dict]]) -> None:
        """Feed rows from ``episodes`` from their next episode on (the curriculum's stages)."""
        self.episodes, self._next = episodes, 0

    def _take(self, k: int) -> tuple[list[int], list[dict]]:
        seeds, options = self.episodes  # type: ignore[misc]
        idx = [(self._next + j) % len(seeds) for j in range(k)]
        self._next = (self._next + k) % len(seeds)
        return [seeds[j] for j in idx], [options[j] for j in idx]

    def reset(self) -> np.ndarray:
        if self.episodes is not None:
            seeds, options = self._take(self.num_envs)
            obs, _ = self.venv.reset(seed=seeds, options={"per_env": options})
        else:
            seed = self._seeds[0] if self._seeds and self._seeds[0] is not None else None
            obs, _ = self.venv.reset(seed=seed)
        self._reset_seeds()
        self._samples[:] = 0
        if self.observations is None:
            return self._hand_out(obs)
        self.observations.reset(self.num_envs)
        self.observations.update(obs, np.ones(self.num_envs, dtype=bool))
        return self._hand_out(self.observations.observe())

    def _hand_out(self, obs: np.ndarray) -> np.ndarray:
        """Keep the rows' observations (a row's last one is its episode's terminal
        observation: the raw final reading is not one the agent can read) and where the
        shield allows a declaration on them."""
        self._handed_out = obs.copy()
        if self.shield is not None:
            self._allowed = np.asarray(self.shield(obs), dtype=bool)
        return obs

    def action_masks(self) -> np.ndarray:
        """``(num_envs, 7)``: watching is always allowed, declaring once the row's start-up
        reference is learned."""
        masks = np.ones((self.num_envs, self.action_space.n), dtype=bool)
        masks[:, FIRST_DECLARATION:] = self._declaring()[:, None]
        return masks

    def _declaring(self) -> np.ndarray:
        """Rows where a declaration is taken: the start-up reference learned, the shield
        allowing it."""
        return (self._samples >= self._warm_up) & self._allowed

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions, dtype=np.int64).reshape(self.num_envs)
        self._actions = np.where(self._declaring(), actions, KEEP_WATCHING)

    def step_wait(self):
        n = self.num_envs
        rewards = np.zeros(n)
        dones = np.zeros(n, dtype=bool)
        infos: list[dict] = [{} for _ in range(n)]
        actions = self._actions
        if self.declaration_rewards is not None:
            rewards += self._declaration_rewards(actions)
            actions = np.full(n, KEEP_WATCHING, dtype=np.int64)
        for _ in range(self.action_repeat):
            obs, reward, terminated, truncated, info = self.venv.step(actions)
            actions = np.full(n, KEEP_WATCHING, dtype=np.int64)
            self._samples += 1
            live = ~dones
            rewards[live] += reward[live]
            ended = np.flatnonzero((terminated | truncated) & live)
            for i in ended:
                infos[i] = {
                    "terminal_observation": (
                        info["final_obs"][i] if self.observations is None else self._handed_out[i]
                    ),
                    # The horizon is part of the risk (a miss pays its exposure): terminal.
                    "TimeLimit.truncated": False,
                    "outcome": info["outcome"][i],
                }
            if len(ended):
                dones[ended] = True
                self._samples[ended] = 0
                if self.episodes is not None:
                    obs = self.venv.reset_rows(ended, *self._take(len(ended)))
            if self.observations is not None:
                restart = np.zeros(n, dtype=bool)
                restart[ended] = True
                self.observations.update(obs, restart)
        if self.observations is not None:
            obs = self.observations.observe()
        return self._hand_out(obs), rewards.astype(np.float32), dones, infos

    def _declaration_rewards(self, actions: np.ndarray) -> np.ndarray:
        """What each row's declaration earns in the open-declaration protocol (0: watching),
        judged at the time of the observation it was made on."""
        correct, wrong, false_alarm = self.declaration_rewards  # type: ignore[misc]
        rows = np.flatnonzero(actions > KEEP_WATCHING)
        out = np.zeros(self.num_envs)
        if rows.size:
            onset, t = self.venv.component_onset[rows], self.venv.time[rows]
            failed = onset <= t[:, None]
            right = failed[np.arange(rows.size), declared_component(actions[rows])]
            out[rows] = np.where(right, correct, np.where(failed.any(axis=1), wrong, false_alarm))
        return out

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list:
        if attr_name == "action_masks":
            return [self.action_masks] * len(self._get_indices(indices))
        return [getattr(self.venv, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list:
        rows = list(self._get_indices(indices))
        if method_name == "action_masks":
            return list(self.action_masks()[rows])
        result = getattr(self.venv, method_name)(*args, **kwargs)
        return [result] * len(rows)

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._get_indices(indices))
