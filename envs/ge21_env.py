"""The Gymnasium environments ``fdigym/GE21-v0`` and ``fdigym/GE21Paper-v0`` and their native
NumPy vector env: a GE-21 turbofan with randomly injected actuator and sensor faults, watched
by an agent that must declare the faulty component.

Both classes step one engine batch (:class:`fdigym.envs.core.EngineBatch`) on the compiled
kernel: a single env is a batch of one, and every row of the vector env is exactly the single
env reset with that row's seed and options.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from fdigym.envs import kernel
from fdigym.envs.config import (
    DEFAULT_NOISE,
    GPV_NAMES,
    OBS_MODES,
    RAW_NAMES,
    EnvConfig,
    FaultDistribution,
)
from fdigym.envs.core import SEED_BOUND, EngineBatch, validate_actions, validate_seed
from fdigym.envs.ge21 import COMPONENTS
from fdigym.envs.spaces import observation_space
from fdigym.faults import parse_faults
from fdigym.isolation import declared_component
from fdigym.metrics import Outcome

__all__ = [
    "DEFAULT_NOISE",
    "GPV_NAMES",
    "OBS_MODES",
    "RAW_NAMES",
    "EnvConfig",
    "FaultDistribution",
    "GE21Env",
    "GE21VectorEnv",
    "observation_space",
    "simulate_observations",
]


class GE21Env(gym.Env):
    """A GE-21 turbofan with a randomly injected actuator or sensor fault.

    ## Description

    A two-spool GE-21 engine (states N2, N25; actuators WF36, STP48, A8; sensors N2, N25,
    PS3) runs at an operating point of the paper's scale (1 = low power, 9 = take-off),
    under a FADEC-like regulator (``loop="closed"``) or at constant inputs (``loop="open"``,
    the paper's tests). At a random onset a fault hits one component (paper Sec. 4: bias,
    ramp, sine, stuck, dead or drift). The agent watches the readings and declares which
    component failed. The engine is a surrogate calibrated to the paper (see
    :mod:`fdigym.envs.ge21`).

    ## Action Space

    ``Discrete(7)``: 0 keeps watching; 1, 2, 3 declare actuator WF36, STP48, A8; 4, 5, 6
    declare sensor N2, N25, PS3. A declaration ends the episode.

    ## Observation Space

    ``Box(float32)`` with finite bounds, by ``obs_mode``:

    * ``raw`` (6): ``[y_N2, y_N25, y_PS3, u_WF36, u_STP48, u_A8]``, sensor and actuator
      servo-sensor readings in per-unit deviation from the trim, in ``[-1, 1]``;
    * ``gpv`` (12): ``[p1, p2, p3, |p|, th_WF36 ... th_PS3, ph_N2, ph_N25]``, the generalized
      parity vector of the paper's OP9 design (6.1), its norm, its angles (radians) to the six
      steady-state reference lines and to the N2 and N25 sensor planes;
    * ``both`` (18): ``raw`` then ``gpv``;
    * ``innovations`` (85): features of the whitened innovations of the scheduled new-engine
      steady-state Kalman filter (the model of ``glr-bank``, at the grid point nearest the
      episode's power setting), normalized by their fault-free statistics: the innovations,
      their weighted means over 0.1-10 s and second moments as z-scores, their demodulation
      at periods of 1-4 s, stale-reading counts and the power setting (the layout of
      :class:`fdigym.envs.innovation_features.InnovationStream`), clipped to ``+-1e6``. All zero
      but the power setting until a start-up reference of 0.8 s is learned (suites keep
      onsets at 1 s or later).
      Under the linear model the innovations are a sufficient statistic, so any learner
      can use them without a normalization of its own.

    With ``observe_operating_point=True`` every mode gets one more, last entry: the episode's
    operating point (power setting, in ``[1, 9]``). The engine controller always knows its
    power setting, so it is a known input, not ground truth. It is an observation entry
    rather than a side channel of the isolator protocol because it is read like any other
    signal at every step (a row's autoreset brings the new episode's value with its first
    observation), and learned isolators and agents can use it through the same path.

    ## Rewards

    A declaration of a faulty component after onset earns ``reward_correct`` (1.0); of
    another component after onset ``reward_wrong`` (-0.5); any declaration before onset or in
    a fault-free episode ``reward_false_alarm`` (-2.0). Each step of an active, undeclared
    fault costs ``step_penalty`` (0.0005), and a fault undeclared at the end of the episode
    costs ``reward_missed`` (-1.0). A fault-free episode watched to the end earns 0. A false
    alarm costs more than a miss (an unneeded engine shutdown), so that watching beats
    declaring at once for an agent that knows nothing yet.

    With ``bayes_risk`` (``True`` or a dict of :class:`~fdigym.envs.config.BayesRisk` costs)
    the reward is instead minus a loss: ``delay_cost`` (0.1) per second of an active fault
    not yet declared (a miss pays its whole exposure), ``false_alarm_cost`` (10) for a
    declaration before onset or in a fault-free episode, ``wrong_cost`` (1) for a wrong
    component, nothing for a correct one. The undiscounted return (train with gamma 1) is
    then minus the Bayes risk of the agent's stopping rule; it replaces the ``reward_*`` and
    ``step_penalty`` kwargs (passing both raises).

    ## Starting State

    The engine at the trim of its operating point and loop, the GPV filter at rest. A new
    engine: every deviation zero. An aged engine in closed loop: where the regulator holds
    it (sensed outputs zero, actuators at the positions the aged engine needs, integrators to
    match), as a regulated engine at a steady power setting is; in open loop: at the nominal
    inputs, its outputs off their nominal values. Faults start at ``onset``; suites keep every
    onset at 1 s or later, so isolators may learn a reference (trim, health offsets) first.
    The operating point, deterioration and fault are drawn from the kwargs' distributions, or
    forced by ``reset(options=...)``:
    ``{"operating_point": 8.5, "deterioration": 0.0, "faults": [fault dicts]}``
    (``"faults": []`` is fault-free).

    An episode is a pure function of its seed and options: ``reset(seed=s, options=o)``
    draws what ``o`` leaves open from ``s`` and keys the episode's noise with ``s``
    (counter-based: the noise of sample ``k`` depends on ``s`` and ``k`` only). A later
    ``reset()`` without a seed starts the ``k``-th next episode with the seed
    :func:`fdigym.envs.core.episode_seed` ``(s, k)``, as a vector env's autoreset does, so
    ``gym.make(id).reset(seed=s_i, options=o_i)`` equals row ``i`` of
    ``gym.make_vec(id, n, vectorization_mode="vector_entry_point").reset(seed=[s_0, ...],
    options={"per_env": [o_0, ...]})`` bit for bit, however many rows there are and whatever
    the other rows do.

    ## Episode End

    Terminated on a declaration; truncated after ``episode_seconds``. Stepping an ended
    episode raises ``RuntimeError`` (call ``reset()``).

    ## Info

    Always ``t``, ``operating_point``, ``deterioration``, ``faults`` (the fault dicts: the
    ground truth) and ``fault_active``; at the end also ``outcome`` (one of ``correct,
    wrong, false_alarm, missed, correct_rejection``), ``declared`` (component or None) and
    ``delay`` (declaration time minus onset for declarations after onset, else None).

    ## Arguments

    ``obs_mode`` ("raw"), ``loop`` ("closed"), ``dt`` (0.02 s), ``episode_seconds`` (20),
    ``operating_point`` (a value or a (low, high) range; (1, 9)), ``deterioration`` (range in
    [0, 1]; 0), ``noise`` (dict of ``sensor``, ``servo``, ``process`` standard deviations;
    ``None`` is noise free; default ``DEFAULT_NOISE``), ``fault_distribution`` (dict, see
    :class:`FaultDistribution`), ``reward_correct``, ``reward_wrong``, ``reward_false_alarm``,
    ``reward_missed``, ``step_penalty``, ``observe_operating_point`` (False), ``bayes_risk``
    (None),
    ``render_mode`` (``"rgb_array"`` or None).

    ``fdigym/GE21Paper-v0`` is this env with the paper's conditions: OP9, open loop, noise
    free, 10 s episodes, one ramp bias of -5 % or -10 % (1 s ramp) with onset at 1 s.

    ## Version History

    * v0: initial version.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None, **kwargs: Any):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(
                f"render_mode={render_mode!r} is not one of {self.metadata['render_modes']}"
            )
        self.config = EnvConfig.from_kwargs(**kwargs)
        self.render_mode = render_mode
        self.action_space = spaces.Discrete(len(COMPONENTS) + 1)
        self.observation_space = observation_space(
            self.config.obs_mode, self.config.observe_operating_point
        )
        self._batch = EngineBatch(self.config, 1, with_gpv=render_mode is not None)
        self._rows = np.zeros(1, dtype=np.intp)
        self._actions = np.zeros(1, dtype=np.int64)
        self._run = np.zeros(1, dtype=bool)
        self._first_seed: int | None = None
        self._started = self._ended = False
        self._history: list[np.ndarray] = []

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=None if seed is None else validate_seed(seed))
        batch = self._batch
        if seed is not None or self._first_seed is None:
            first = (
                validate_seed(seed)
                if seed is not None
                else int(self.np_random.integers(SEED_BOUND))
            )
            batch.start(self._rows, [first], [options])
            self._first_seed = first
        else:
            batch.restart(self._rows, [options])
        self._started, self._ended = True, False
        self._static = (
            float(batch.operating_point[0]),
            float(batch.deterioration[0]),
            float(batch.onset[0]),
            batch.fault_lists[0],
        )
        self._history = []
        self._record()
        return batch.observations()[0].copy(), self._info(0.0)

    def step(self, action):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        if self._ended:
            raise RuntimeError("the episode has ended (terminated or truncated): call reset()")
        a = _action_index(action, self.action_space.n)
        batch = self._batch
        self._actions[0] = a
        batch.step(self._actions, self._run)
        outcome = int(batch.outcome[0])
        t = float(batch.steps[0]) * self.config.dt
        info = self._info(t)
        if outcome != kernel.RUNNING:
            self._ended = True
            info.update(_ending(t, self._static[2], a, outcome))
        self._record()
        return (
            batch.observations()[0].copy(),
            float(batch.reward[0]),
            bool(batch.terminated[0]),
            bool(batch.truncated[0]),
            info,
        )

    def _info(self, t: float) -> dict:
        operating_point, deterioration, onset, faults = self._static
        return {
            "t": t,
            "operating_point": operating_point,
            "deterioration": deterioration,
            "faults": [dict(f) for f in faults],
            "fault_active": t >= onset,
        }

    def _record(self) -> None:
        if self.render_mode is not None:
            batch = self._batch
            self._history.append(np.r_[batch.time[0], batch.fault_effect(0), batch.gpv_features(0)])

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; pass render_mode='rgb_array'")
            return None
        if not self._history:
            raise ResetNeeded("call reset() before render(): there is no episode to draw")
        from fdigym.envs.rendering import render_history

        return render_history(np.array(self._history), self._batch.fault_lists[0])


def _action_index(action: object, n: int) -> int:
    """``action`` as an int in ``0..n-1``, refused as :func:`validate_actions` refuses it."""
    if type(action) is int and 0 <= action < n:  # the common case, without NumPy
        return action
    try:
        return int(validate_actions(action, 1, n)[0])
    except ValueError:
        raise ValueError(f"action={action!r} is not in Discrete({n})") from None


def _ending(t: float, onset: float, action: int, outcome: int) -> dict:
    """The end-of-episode info: outcome name, declared component and delay."""
    after_onset = outcome in (Outcome.CORRECT, Outcome.WRONG)
    return {
        "outcome": Outcome(outcome).label,
        "declared": COMPONENTS[declared_component(action)] if action > 0 else None,
        "delay": float(t - onset) if after_onset else None,
    }


class GE21VectorEnv(VectorEnv):
    """``num_envs`` GE-21 engines stepped as one batch on the compiled kernel (the
    ``vector_entry_point``).

    Same kwargs, spaces, rewards and episodes as :class:`GE21Env`. ``reset(seed=...)`` takes
    one seed per row (a list), or an int ``s`` for the rows ``s, s + 1, ...`` (Gymnasium's
    convention), or none (drawn from the env's generator); ``options`` is one dict for
    every row or ``{"per_env": [options_0, ..., options_{n-1}]}``. Row ``i`` then equals
    ``GE21Env`` reset with seed ``s_i`` and options ``o_i``, bit for bit, whatever the other
    rows do; its ``k``-th autoreset episode has the seed
    :func:`fdigym.envs.core.episode_seed` ``(s_i, k)``, as a single env's ``k``-th
    ``reset()`` without a seed.

    Autoreset follows Gymnasium 1.x, by ``autoreset_mode``: ``"next_step"`` (default) ignores
    a row's action on the step after its episode ended, starts a new episode there and
    returns its first observation with reward 0; ``"same_step"`` starts the new episode in
    the step that ended the old one, returns the new first observation and puts the last one
    in ``infos["final_obs"]`` (as stable-baselines3 expects).

    ``infos`` hold, per row, ``t``, ``operating_point``, ``deterioration``, ``fault_active``
    and ``faults`` (object array); ``outcome``, ``declared`` and ``delay`` are set (with their
    ``_outcome`` masks) on the rows whose episode ended at this step.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, autoreset_mode: str = "next_step", **kwargs: Any):
        modes = {"next_step": AutoresetMode.NEXT_STEP, "same_step": AutoresetMode.SAME_STEP}
        if autoreset_mode not in modes:
            raise ValueError(f"autoreset_mode={autoreset_mode!r} is not one of {list(modes)}")
        self.metadata = {**self.metadata, "autoreset_mode": modes[autoreset_mode]}
        self._same_step = autoreset_mode == "same_step"
        if (
            isinstance(num_envs, bool)
            or not isinstance(num_envs, (int, np.integer))
            or (num_envs < 1)
        ):
            raise ValueError(f"num_envs={num_envs!r} must be a positive integer")
        render_mode = kwargs.pop("render_mode", None)
        if render_mode is not None:
            raise ValueError(
                f"render_mode={render_mode!r}: the native vector env does not render; render "
                "one engine with gym.make(id, render_mode='rgb_array')"
            )
        self.config = EnvConfig.from_kwargs(**kwargs)
        self.num_envs = int(num_envs)
        self.single_action_space = spaces.Discrete(len(COMPONENTS) + 1)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.single_observation_space = observation_space(
            self.config.obs_mode, self.config.observe_operating_point
        )
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._batch = EngineBatch(self.config, self.num_envs)
        self._started = False
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._all = np.arange(self.num_envs)
        self._ones = np.ones(self.num_envs, dtype=bool)
        self._ones.flags.writeable = False

    @property
    def time(self) -> np.ndarray:
        """Each row's time (s) of its current observation ``(num_envs,)``."""
        return self._batch.time.copy()

    @property
    def component_onset(self) -> np.ndarray:
        """Each row's onset (s) of a fault on each component ``(num_envs, 6)``, inf where the
        component does not fail: the ground truth, for trainers that score declarations
        themselves."""
        return self._batch.component_onset.copy()

    def _seeds(self, seed: int | Sequence[int] | None) -> list[int]:
        if seed is None:
            return [int(s) for s in self.np_random.integers(SEED_BOUND, size=self.num_envs)]
        if not isinstance(seed, (list, tuple, np.ndarray)):
            return [validate_seed(seed) + i for i in range(self.num_envs)]
        seeds = [validate_seed(s) for s in seed]
        if len(seeds) != self.num_envs:
            raise ValueError(f"seed has {len(seeds)} entries for {self.num_envs} envs")
        return seeds

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict | None = None):
        seeds = self._seeds(seed)
        super().reset(seed=seeds[0] if isinstance(seed, (int, np.integer)) else None)
        per_env = self._per_env(options)
        self._batch.start(self._all, seeds, per_env)
        self._started = True
        self._autoreset[:] = False
        return self._batch.observations().copy(), self._infos()

    def _per_env(self, options: dict | None) -> list[Mapping | None]:
        """Each row's reset options: ``options`` shared (its faults read once, so every row
        gets them), or ``options["per_env"]``, one entry per row and nothing beside it."""
        if options is None:
            return [None] * self.num_envs
        if not isinstance(options, Mapping):
            raise ValueError(f"options={options!r} must be a dict")
        if "per_env" not in options:
            shared = dict(options)
            if shared.get("faults") is not None:
                shared["faults"] = parse_faults(shared["faults"], COMPONENTS)
            return [shared] * self.num_envs
        beside = sorted(set(options) - {"per_env"})
        if beside:
            raise ValueError(
                f"options with 'per_env' take nothing beside it, got {beside}: put them in "
                "each row's entry of per_env"
            )
        per_env = options["per_env"]
        if not isinstance(per_env, (list, tuple)):
            raise ValueError(f"options['per_env']={per_env!r} must be a list of option dicts")
        if len(per_env) != self.num_envs:
            raise ValueError(
                f"options['per_env'] has {len(per_env)} entries for {self.num_envs} envs"
            )
        return list(per_env)

    def reset_rows(
        self, rows: Sequence[int], seeds: Sequence[int], options: Sequence[Mapping | None]
    ) -> np.ndarray:
        """Start new episodes in ``rows`` only, with these seeds and options (row ``i`` then
        equals a single env reset with them; the other rows go on); all rows' observations.
        For trainers that feed every row the episodes of a split in turn."""
        if not self._started:
            raise RuntimeError("call reset() before reset_rows()")
        rows = np.asarray(rows, dtype=np.intp)
        if len(seeds) != len(rows) or len(options) != len(rows):
            raise ValueError(
                f"reset_rows got {len(rows)} rows, {len(seeds)} seeds, {len(options)} options"
            )
        if len(rows) and not (0 <= rows.min() and rows.max() < self.num_envs):
            raise ValueError(f"rows {rows.tolist()} must lie in 0..{self.num_envs - 1}")
        self._batch.start(rows, [validate_seed(s) for s in seeds], options)
        self._autoreset[rows] = False
        return self._batch.observations().copy()

    def step(self, actions):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        batch = self._batch
        actions = validate_actions(actions, self.num_envs, self.single_action_space.n)
        restart = self._autoreset
        n_ended, n_restart = batch.step(actions, restart)
        reward, outcome = batch.reward, batch.outcome
        terminated, truncated = batch.terminated, batch.truncated
        if n_restart:
            batch.restart(np.flatnonzero(restart))
        infos = self._infos()
        if n_ended:
            mask = terminated | truncated
            ended = np.flatnonzero(mask)
            names = np.empty(self.num_envs, dtype=object)
            declared = np.empty(self.num_envs, dtype=object)
            delay = np.full(self.num_envs, np.nan)
            t, onset = infos["t"], batch.onset
            for i in ended:
                end = _ending(float(t[i]), float(onset[i]), int(actions[i]), int(outcome[i]))
                names[i], declared[i] = end["outcome"], end["declared"]
                delay[i] = np.nan if end["delay"] is None else end["delay"]
            infos.update(
                outcome=names,
                _outcome=mask,
                declared=declared,
                _declared=mask.copy(),
                delay=delay,
                _delay=mask.copy(),
            )
        obs = batch.observations()
        if self._same_step:
            if n_ended:
                final = np.empty(self.num_envs, dtype=object)
                final[ended] = list(obs[ended].copy())
                batch.restart(ended)
                obs = batch.observations()
                infos.update(final_obs=final, _final_obs=mask.copy())
        else:
            self._autoreset = mask if n_ended else np.zeros(self.num_envs, dtype=bool)
        return obs, reward, terminated, truncated, infos

    def _infos(self) -> dict:
        batch = self._batch
        ones = self._ones
        return {
            "t": batch.time,
            "_t": ones,
            "operating_point": batch.operating_point,
            "_operating_point": ones,
            "deterioration": batch.deterioration,
            "_deterioration": ones,
            "fault_active": batch.fault_active,
            "_fault_active": ones,
            "faults": batch.fault_lists,
            "_faults": ones,
        }


def simulate_observations(
    n_episodes: int,
    *,
    seed: int | Sequence[int],
    steps: int | None = None,
    options: Sequence[Mapping] | None = None,
    **env_kwargs: Any,
) -> np.ndarray:
    """Observations ``(n_episodes, steps + 1, obs_dim)`` of episodes watched without declaring.

    Runs :class:`GE21VectorEnv` (one row per episode) with ``env_kwargs``; episode ``i`` has
    seed ``seed[i]`` (or ``seed + i``) and, where given, options ``options[i]``. ``steps``
    defaults to the whole episode.
    """
    venv = GE21VectorEnv(num_envs=n_episodes, **env_kwargs)
    steps = venv.config.max_steps if steps is None else int(steps)
    if not 0 <= steps <= venv.config.max_steps:
        raise ValueError(f"steps={steps!r} must be in 0..{venv.config.max_steps}")
    obs, _ = venv.reset(seed=seed, options=None if options is None else {"per_env": options})
    out = np.empty((n_episodes, steps + 1, obs.shape[1]), dtype=np.float32)
    out[:, 0] = obs
    watch = np.zeros(n_episodes, dtype=np.int64)
    for k in range(steps):
        out[:, k + 1] = venv.step(watch)[0]
    return out
