"""The Gymnasium environment ``fdigym/GE21Multi-v0`` and its native vector env: the GE-21
engine of :mod:`fdigym.envs.ge21_env` with up to two faults at once or one after another,
watched by an agent that declares failed components one at a time, into a set.

The engine is the single-fault env's own batch, stepped by the same kernel while nobody
declares, so a row's observations are those of ``fdigym/GE21-v0`` reset with the same seed and
options, bit for bit; what differs is what a declaration does (it adds to the declared set and
the episode goes on) and the reward (the set version of the Bayes risk).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from fdigym.envs.config import OUTCOME_REWARD_KWARGS, BayesRisk
from fdigym.envs.core import SEED_BOUND, validate_actions, validate_seed
from fdigym.envs.ge21 import COMPONENTS
from fdigym.envs.ge21_env import GE21VectorEnv, _action_index
from fdigym.envs.spaces import observation_space
from fdigym.isolation import KEEP_WATCHING, declared_component

#: The fault distribution of ``fdigym/GE21Multi-v0``: the single env's, with a second fault
#: in 70 % of faulty episodes (half of them starting with the first, half 1-10 s after it).
MULTI_FAULT_DISTRIBUTION = {"second_fault_probability": 0.7}


class DeclaredSets:
    """Each row's declared set: when each component was declared (NaN: not yet) against
    when it fails (inf: never), and the set version of the Bayes-risk reward.

    A declaration cannot be withdrawn: in an engine controller it takes the component out of
    service (its readings replaced by estimates, the actuator moved to its standby channel) for
    the rest of the flight, and a fixed declaration time makes each fault's delay one number.
    """

    def __init__(self, n: int, dt: float, risk: BayesRisk):
        self.dt, self.risk = float(dt), risk
        self.declared_at = np.full((n, len(COMPONENTS)), np.nan)
        self.onset = np.full((n, len(COMPONENTS)), np.inf)

    def start(self, rows: np.ndarray, onset: np.ndarray) -> None:
        """New episodes in ``rows``, their components failing at ``onset`` ``(len(rows), 6)``."""
        self.declared_at[rows] = np.nan
        self.onset[rows] = onset

    def declare(self, actions: np.ndarray, t: np.ndarray, live: np.ndarray) -> np.ndarray:
        """Add each ``live`` row's declaration (``actions``, at times ``t``) to its set; the
        step's reward: minus ``false_alarm_cost`` per component newly declared while it is
        not (yet) faulty, minus ``delay_cost`` per second of each active fault undeclared."""
        rows = np.flatnonzero(live & (actions > KEEP_WATCHING))
        components = declared_component(actions[rows])
        fresh = np.isnan(self.declared_at[rows, components])
        rows, components = rows[fresh], components[fresh]
        self.declared_at[rows, components] = t[rows]
        false = np.zeros(len(actions))
        np.add.at(false, rows, self.onset[rows, components] > t[rows])
        waiting = (self.onset <= t[:, None]) & np.isnan(self.declared_at)
        reward = -self.risk.false_alarm_cost * false - self.risk.delay_cost * self.dt * waiting.sum(
            axis=1
        )
        return np.where(live, reward, 0.0)

    @property
    def declared(self) -> np.ndarray:
        """Rows' declared sets ``(n, 6)`` (bool)."""
        return ~np.isnan(self.declared_at)


def check_multi_kwargs(kwargs: Mapping[str, Any]) -> None:
    """``ValueError`` for kwargs ``fdigym/GE21Multi-v0`` does not take: the single env's
    outcome rewards (it rewards by the Bayes risk of the declared set)."""
    outcome_reward = sorted(set(kwargs) & set(OUTCOME_REWARD_KWARGS))
    if outcome_reward:
        raise ValueError(
            f"fdigym/GE21Multi-v0 rewards by the Bayes risk of the declared set: "
            f"{outcome_reward} do not apply (give bayes_risk costs instead)"
        )


class GE21MultiVectorEnv(GE21VectorEnv):
    """``num_envs`` GE-21 engines with sets of faults, stepped as one batch
    (``fdigym/GE21Multi-v0``'s ``vector_entry_point``).

    Kwargs, observations, seeds, reset options and autoreset modes as
    :class:`fdigym.envs.ge21_env.GE21VectorEnv`; actions, rewards and episode ends as
    :class:`GE21MultiEnv`. ``infos`` hold, besides the single env's per-row entries,
    ``declared`` ``(n, 6)`` (bool, each row's set after this step) and, on the rows whose
    episode ended at this step, ``declared_at`` (seconds per component, NaN: never declared;
    with its ``_declared_at`` mask).
    """

    def __init__(self, num_envs: int = 1, autoreset_mode: str = "next_step", **kwargs: Any):
        kwargs.setdefault("fault_distribution", MULTI_FAULT_DISTRIBUTION)
        check_multi_kwargs(kwargs)
        risk = BayesRisk.from_kwargs(kwargs.pop("bayes_risk", True))
        if risk is None:
            raise ValueError("bayes_risk must be True or a dict of BayesRisk costs here")
        super().__init__(num_envs, autoreset_mode, **kwargs)
        self.risk = risk
        self._sets = DeclaredSets(self.num_envs, self.config.dt, risk)
        self._watch = np.zeros(self.num_envs, dtype=np.int64)

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict | None = None):
        obs, _ = super().reset(seed=seed, options=options)
        self._sets.start(self._all, self._batch.component_onset)
        return obs, self.infos()

    def reset_rows(
        self, rows: Sequence[int], seeds: Sequence[int], options: Sequence[Mapping | None]
    ) -> np.ndarray:
        obs = super().reset_rows(rows, seeds, options)
        rows = np.asarray(rows, dtype=np.intp)
        self._sets.start(rows, self._batch.component_onset[rows])
        return obs

    def next_episodes(self, rows: Sequence[int], options: Sequence[Mapping | None]) -> None:
        """Start each of ``rows``' next episode (seeded as an autoreset seeds it), forced by
        ``options``: what a single env's ``reset()`` without a seed does."""
        rows = np.asarray(rows, dtype=np.intp)
        self._batch.restart(rows, options)
        self._sets.start(rows, self._batch.component_onset[rows])
        self._autoreset[rows] = False

    def observations(self) -> np.ndarray:
        """The rows' current observations (a copy)."""
        return self._batch.observations().copy()

    def infos(self) -> dict:
        """The infos of the rows' current state (as :meth:`reset` returns them)."""
        return {**self._infos(), "declared": self._sets.declared}

    def step(self, actions):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        batch, sets = self._batch, self._sets
        actions = validate_actions(actions, self.num_envs, self.single_action_space.n)
        restart = self._autoreset
        batch.step(self._watch, restart)
        live = ~restart
        reward = sets.declare(actions, batch.time, live)
        ended = batch.truncated & live
        if restart.any():
            rows = np.flatnonzero(restart)
            batch.restart(rows)
            sets.start(rows, batch.component_onset[rows])
        infos = self.infos()
        terminated = np.zeros(self.num_envs, dtype=bool)
        if ended.any():
            declared_at = np.full(sets.declared_at.shape, np.nan)
            declared_at[ended] = sets.declared_at[ended]
            infos.update(declared_at=declared_at, _declared_at=ended.copy())
        obs = batch.observations()
        if self._same_step:
            if ended.any():
                rows = np.flatnonzero(ended)
                final = np.empty(self.num_envs, dtype=object)
                final[rows] = list(obs[rows].copy())
                batch.restart(rows)
                sets.start(rows, batch.component_onset[rows])
                obs = batch.observations()
                infos.update(final_obs=final, _final_obs=ended.copy())
        else:
            self._autoreset = ended
        return obs, reward, terminated, ended.copy(), infos


class GE21MultiEnv(gym.Env):
    """A GE-21 turbofan with up to two faults, declared into a set.

    ## Description

    The engine, regulator, faults and noise of ``fdigym/GE21-v0``; each faulty episode has a
    second fault on another component with probability 0.7 (the ``fault_distribution``'s
    ``second_fault_probability``), starting with the first (half of them: a common cause) or
    1-10 s after it (``stagger``). The agent names failed components one at a time.

    ## Action Space

    ``Discrete(7)``: 0 keeps watching; ``k >= 1`` declares component ``k - 1`` (WF36, STP48,
    A8, N2, N25, PS3) failed, adding it to the declared set; declaring a component already in
    the set changes nothing. A declaration cannot be withdrawn (:class:`DeclaredSets` says why)
    and does not end the episode.

    ## Observation Space

    As ``fdigym/GE21-v0`` (``obs_mode``, ``observe_operating_point``).

    ## Rewards

    Minus the set version of the Bayes risk (``bayes_risk`` costs, the default
    :class:`~fdigym.envs.config.BayesRisk`): ``false_alarm_cost`` (10) for each component
    declared while it is not (yet) faulty, ``delay_cost`` (0.1) per second of each active fault
    not yet declared. The undiscounted return is minus the episode's loss; a fault-free
    episode watched to the end earns 0.

    ## Starting State

    As ``fdigym/GE21-v0``; ``reset(options=...)`` takes the same options, ``"faults"`` a list of
    any number of fault dicts.

    ## Episode End

    Truncated after ``episode_seconds``; never terminated.

    ## Info

    The single env's ``t``, ``operating_point``, ``deterioration``, ``faults`` and
    ``fault_active``, and ``declared`` (six bools: the set so far); at the end also
    ``declared_at`` (six floats, seconds; NaN where never declared).

    ## Version History

    * v0: initial version.
    """

    metadata = {"render_modes": [], "render_fps": 10}

    def __init__(self, render_mode: str | None = None, **kwargs: Any):
        if render_mode is not None:
            raise ValueError(f"render_mode={render_mode!r}: fdigym/GE21Multi-v0 does not render")
        self.render_mode = None
        self._venv = GE21MultiVectorEnv(num_envs=1, **kwargs)
        self.config = self._venv.config
        self.action_space = spaces.Discrete(len(COMPONENTS) + 1)
        self.observation_space = observation_space(
            self.config.obs_mode, self.config.observe_operating_point
        )
        self._first_seed: int | None = None
        self._ended = True
        self._started = False

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=None if seed is None else validate_seed(seed))
        venv = self._venv
        if seed is not None or self._first_seed is None:
            first = (
                validate_seed(seed)
                if seed is not None
                else int(self.np_random.integers(SEED_BOUND))
            )
            obs, infos = venv.reset(seed=[first], options=options)
            self._first_seed = first
        else:
            venv.next_episodes([0], [options])
            obs, infos = venv.observations(), venv.infos()
        self._started, self._ended = True, False
        return obs[0].copy(), _row(infos, 0)

    def step(self, action):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        if self._ended:
            raise RuntimeError("the episode has ended (truncated): call reset()")
        a = _action_index(action, self.action_space.n)
        obs, reward, terminated, truncated, infos = self._venv.step(np.array([a]))
        self._ended = bool(truncated[0])
        return obs[0].copy(), float(reward[0]), False, self._ended, _row(infos, 0)


def _row(infos: dict, i: int) -> dict:
    """Row ``i`` of a vector env's infos, as a single env's info dict."""
    info = {}
    for key, value in infos.items():
        if key.startswith("_"):
            continue
        mask = infos.get(f"_{key}")
        if mask is not None and not bool(np.asarray(mask)[i]):
            continue
        item = value[i]
        info[key] = item.tolist() if isinstance(item, np.ndarray) else item
    info["t"] = float(info["t"])
    info["faults"] = [dict(f) for f in info["faults"]]
    return info
