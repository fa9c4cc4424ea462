"""``ppo-sets``: the multi-fault track's RL agent, MaskablePPO learning when to add a
component to the declared set, and its ablation ``ppo-sets-no-policy``.

What it reads: at every ``action_repeat``-th sample, the logit per component of
``mlp-glr-sets`` (on the GLR set bank's statistics,
:class:`~fdigym.agents.multi_label.SetFeatures`) and the set it has declared
(:func:`~fdigym.agents.rl.set_replay.agent_observation`). What it does: watch, or declare a
component not yet declared (masked otherwise, and before the bank's start-up reference).

How it learns (:func:`~fdigym.agents.rl.set_training.train_set_agent`): on recorded
``multi/train`` episodes that its teacher did not train on
(:mod:`fdigym.agents.rl.set_replay`), first imitating its ablation's declarations (behaviour
cloning), then by PPO with each declaration judged when made:
:attr:`SetAgentSettings.declaration_rewards` ``(correct, wrong, false_alarm)``, the false alarm
costing the set Bayes risk's ``false_alarm_cost`` (10); undiscounted over nothing (``gamma``
0: a declaration changes the set, never the engine). The policy of best validation score
along the way (the cloned one included) is kept.

How it declares (:class:`SetAgent`): a component where the policy's log-odds of declaring it
against watching pass the calibrated level at :attr:`SetAgentSettings.persistence` decisions
in a row naming the same component; the level is the false-alarm specification's on fault-free
engines of the watched configuration (never below 0). Its ablation declares the teacher's
leading undeclared component by the same rule on the teacher's logits (the level never below
the teacher's least logit): what the policy adds over its teacher.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from gymnasium import spaces
from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy

from fdigym.agents.common import (
    CALIBRATION_CODE,
    TrainedIsolator,
    read_checkpoint,
    torch_threads,
    weights_digest,
)
from fdigym.agents.multi_label import SetClassifier, SetFeatures
from fdigym.agents.rl.env import checked_declaration_rewards
from fdigym.agents.rl.set_replay import agent_observation, declarable, observation_space
from fdigym.checks import numeric_fields
from fdigym.envs.ge21 import COMPONENTS
from fdigym.envs.ge21_env import simulate_observations
from fdigym.envs.task import Task
from fdigym.isolation import (
    FIRST_DECLARATION,
    KEEP_WATCHING,
    LOG_ODDS_CEILING,
    Family,
    PersistentDeclarations,
    calibrated,
    persistent_declaration_level,
    readings_with_operating_point,
)

FORMAT = "fdigym.rl-sets/1"
NAME = "ppo-sets"
ABLATION = f"{NAME}-no-policy"


@dataclass(frozen=True)
class SetAgentSettings:
    """How ``ppo-sets`` is trained and decides (CleanRL's ``Args``: every default here)."""

    # multi/train episodes from index first_episode (the teacher trained on those before),
    # alternately in each of loops, then validation_episodes after them
    episodes: int = 3000
    first_episode: int = 2400
    validation_episodes: int = 600
    loops: tuple[str, ...] = ("closed", "open")
    # fault-free engines per loop (the false-alarm specification's first seeds) that give the
    # validation its level
    calibration_episodes: int = 1000
    action_repeat: int = 5
    # Decisions in a row a declaration needs. Measured on the validation episodes (the
    # cloned policy, closed / open loop at their calibrated levels): 1: 0.497 / 0.333, 3:
    # 0.477 / 0.342, 10: 0.420 / 0.298; the ablation's rule at 1 / 3 / 10: 0.510 / 0.306,
    # 0.497 / 0.369, 0.427 / 0.315
    persistence: int = 1
    declaration_rewards: tuple[float, float, float] = (1.0, -1.0, -10.0)
    # The warm start: the policy first imitates its ablation's declarations (the teacher's
    # leading undeclared logit above its least logit) on the training episodes, then PPO's
    # critic learns alone for critic_warm_up decisions, then both fine-tune on the rewards.
    # From SB3's uniform policy instead, PPO reached a validation score of 0.23-0.30 in 1.5 M
    # decisions (false alarms of -10, -4 or -2), below its ablation's 0.475; 8 epochs of
    # cloning left the declarations' log-odds below 0 (0.20), 30 reproduce the ablation
    bc_epochs: int = 30
    critic_warm_up: int = 100_000
    # Fine-tuning: every variant tried lowered the validation score from the cloned policy's
    # 0.479 (learning rate 1e-4, 3e-5, 1e-5; false alarm -10 or -3: 0.41-0.45 after 1 M
    # decisions) by making the policy surer on fault-free engines, whose calibrated level
    # rose from 0-2.5 to 8-15; the policy of best validation score is what ships
    timesteps: int = 1_000_000  # decisions of fine-tuning
    num_envs: int = 128
    learning_rate: float = 3e-5
    n_steps: int = 64
    batch_size: int = 2048
    n_epochs: int = 4
    clip_range: float = 0.1
    ent_coef: float = 0.01
    gamma: float = 0.0
    hidden: int = 64
    curve_points: int = 4
    seed: int = 0
    threads: int = 1

    def __post_init__(self) -> None:
        numeric_fields(self)
        object.__setattr__(
            self, "declaration_rewards", checked_declaration_rewards(self.declaration_rewards)
        )
        object.__setattr__(self, "loops", tuple(self.loops))
        for name in (
            "episodes",
            "validation_episodes",
            "calibration_episodes",
            "action_repeat",
            "persistence",
            "timesteps",
            "bc_epochs",
            "num_envs",
            "curve_points",
            "threads",
        ):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name}={getattr(self, name)!r} must be >= 1")
        for name in ("first_episode", "critic_warm_up"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"{name}={getattr(self, name)!r} must be >= 0")
        if not self.loops or set(self.loops) - {"closed", "open"}:
            raise ValueError(f"loops={self.loops!r}: a non-empty tuple of 'closed', 'open'")


def set_policy(settings: SetAgentSettings) -> MaskableActorCriticPolicy:
    """An untrained policy of the agent's shape (what a checkpoint's weights fill)."""
    return MaskableActorCriticPolicy(
        observation_space(),
        spaces.Discrete(len(COMPONENTS) + 1),
        lambda _: 0.0,
        **policy_kwargs(settings),
    )


def policy_kwargs(settings: SetAgentSettings) -> dict[str, Any]:
    """The policy's shape: two hidden ReLU layers each for the actor and the critic."""
    h = settings.hidden
    return {"net_arch": {"pi": [h, h], "vf": [h, h]}, "activation_fn": torch.nn.ReLU}


class SetDecisions:
    """The agent's declaration rule over its decisions (module docstring), kept per row: the
    declared set and the persistence of what the decisions rank first
    (:class:`~fdigym.isolation.PersistentDeclarations`)."""

    def __init__(
        self,
        policy: MaskableActorCriticPolicy,
        persistence: int,
        without_policy: bool = False,
        threads: int = 1,
    ):
        self.policy, self.persistence = policy, int(persistence)
        self.without_policy, self.threads = bool(without_policy), int(threads)

    def start(self, n: int) -> None:
        self.declared = np.zeros((n, len(COMPONENTS)), dtype=bool)
        self._persisting = PersistentDeclarations(n, self.persistence)

    def clear(self, rows: np.ndarray) -> None:
        """Rows beginning a new episode."""
        self.declared[rows] = False
        self._persisting.clear(rows)

    def levels(
        self, logits: np.ndarray, ready: np.ndarray, rows: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """For the deciding ``rows`` (their teacher's logits and readiness), the declarable
        component ranked first and its level (-inf: none)."""
        declared = self.declared[rows]
        allowed = declarable(ready, declared)[:, FIRST_DECLARATION:]
        if self.without_policy:
            level = logits.astype(float)
        else:
            seen = torch.as_tensor(agent_observation(logits, declared))
            with torch_threads(self.threads), torch.no_grad():
                out = self.policy.get_distribution(seen).distribution.logits.numpy()
            level = out[:, FIRST_DECLARATION:] - out[:, [KEEP_WATCHING]]
        level = np.where(allowed, level, -np.inf)
        best = np.argmax(level, axis=1)
        return best, level[np.arange(len(best)), best]

    def decide(
        self, rows: np.ndarray, best: np.ndarray, level: np.ndarray, threshold: float
    ) -> np.ndarray:
        """The component each of ``rows`` declares now (-1: none), into its set."""
        go = self._persisting.decide(rows, best, level, threshold)
        self.declared[rows[go], best[go]] = True
        return np.where(go, best, -1)


class SetAgent(TrainedIsolator):
    """``ppo-sets`` (or, ``without_policy``, its ablation) as an isolator of
    ``fdigym/GE21Multi-v0`` (module docstring): raw readings with the operating point, at
    most one component declared per row and sample."""

    obs_mode: ClassVar[str] = "raw"
    observe_operating_point: ClassVar[bool] = True
    family: ClassVar[Family] = Family.RL
    declares_sets: ClassVar[bool] = True

    def __init__(
        self,
        policy: MaskableActorCriticPolicy,
        teacher: SetClassifier,
        settings: SetAgentSettings,
        *,
        name: str = NAME,
        task: Task | dict | None = None,
        without_policy: bool = False,
        threshold: float | None = None,
    ):
        super().__init__(name=name, task=task, calibrate=None)
        self.policy, self.teacher, self.settings = policy, teacher, settings
        self.without_policy = bool(without_policy)
        self.rule = SetDecisions(policy, settings.persistence, without_policy, settings.threads)
        self.features = SetFeatures(self.task)
        #: The level declarations must pass (:meth:`calibrate`, on the first reset).
        self.threshold = threshold

    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path,
        teacher: SetClassifier,
        *,
        name: str | None = None,
        task: Task | dict | None = None,
        without_policy: bool = False,
    ) -> SetAgent:
        """The agent saved by :func:`~fdigym.agents.rl.set_training.train_set_agent` at
        ``path`` for ``task``, reading ``teacher`` (the classifier it was trained on)."""
        path = Path(path)
        data = read_checkpoint(path, FORMAT, "an RL set agent of fdigym train rl-sets")
        settings = SetAgentSettings(**data["settings"])
        if data.get("teacher_sha256") != weights_digest(teacher.model.state_dict()):
            raise ValueError(f"{path}: trained on other weights of {teacher.name}")
        policy = set_policy(settings)
        policy.load_state_dict(data["state_dict"])
        default = ABLATION if without_policy else NAME
        agent = cls(
            policy.eval(),
            teacher,
            settings,
            name=name or default,
            task=task,
            without_policy=without_policy,
        )
        agent.checkpoint, agent.training = path, dict(data["info"])
        return agent

    @property
    def floor(self) -> float:
        """The least threshold: 0 (the policy's own choice), the teacher's least logit for
        the ablation."""
        return self.teacher.settings.least_logit if self.without_policy else 0.0

    @property
    def network(self) -> MaskableActorCriticPolicy:
        return self.policy

    def _start(self, n: int) -> None:
        self.features.reset(n)
        self.rule.start(n)
        self._samples = np.zeros(n, dtype=np.int64)

    def _levels(self, obs: np.ndarray, done: np.ndarray) -> tuple[np.ndarray, ...]:
        """The deciding rows of this sample, their first-ranked components and levels."""
        obs = readings_with_operating_point(obs, self.name)
        done = np.asarray(done, dtype=bool)
        self.rule.clear(np.flatnonzero(done))
        self._samples[done] = 0
        features, ready = self.features.update(obs, done)
        rows = np.flatnonzero(ready & (self._samples % self.settings.action_repeat == 0))
        self._samples += 1
        if not rows.size:
            return rows, rows, np.zeros(0)
        best, level = self.rule.levels(self.teacher.logits(features[rows]), ready[rows], rows)
        return rows, best, level

    def act(self, obs: np.ndarray, done: np.ndarray) -> np.ndarray:
        """Actions ``(n,)``: a declaration where :meth:`SetDecisions.decide` makes one."""
        rows, best, level = self._levels(obs, done)
        actions = np.full(len(self._samples), KEEP_WATCHING, dtype=np.int64)
        if rows.size:
            chosen = self.rule.decide(rows, best, level, self.threshold)
            actions[rows] = np.where(chosen >= 0, FIRST_DECLARATION + chosen, KEEP_WATCHING)
        return actions

    def calibrate(self, chunk: int = 500) -> float:
        """The threshold for the false-alarm specification on fault-free engines of the
        watched configuration (:meth:`fault_free_peaks`; cached)."""
        spec = self.task.false_alarms
        kwargs = self.task.calibration_kwargs(self)
        key = [
            NAME,
            weights_digest(self.policy.state_dict()),
            weights_digest(self.teacher.model.state_dict()),
            self.without_policy,
            self.settings.persistence,
            kwargs,
            spec.key(),
        ]

        def peaks() -> float:
            seeds, options = spec.calibration_engines()
            found = []
            for start in range(0, len(seeds), chunk):
                part = seeds[start : start + chunk]
                forced = options[start : start + chunk]
                obs = simulate_observations(len(part), seed=part, options=forced, **kwargs)
                found.append(self.fault_free_peaks(obs))
            return float(spec.threshold(np.concatenate(found), floor=self.floor))

        return float(calibrated(key, peaks, CALIBRATION_CODE, (self.floor, LOG_ODDS_CEILING)))

    def fault_free_peaks(self, obs: np.ndarray) -> np.ndarray:
        """Per episode of fault-free observations ``(episodes, samples, 7)``, the highest
        threshold at which the agent declares (never below :attr:`floor`)."""
        n = len(obs)
        self._start(n)
        decisions = -(-obs.shape[1] // self.settings.action_repeat)
        best = np.full((n, decisions), -1, dtype=np.int64)
        level = np.full((n, decisions), -np.inf)
        done = np.ones(n, dtype=bool)
        for k in range(obs.shape[1]):
            rows, b, v = self._levels(obs[:, k], done)
            done[:] = False
            best[rows, k // self.settings.action_repeat] = b
            level[rows, k // self.settings.action_repeat] = v
        return persistent_declaration_level(best, level, self.settings.persistence, self.floor)

    @property
    def description(self) -> str:
        """The board's one line on this entry."""
        who = "its shield and teacher without the policy" if self.without_policy else "its policy"
        return (
            "An SB3 PPO agent naming failed components one at a time on GLR set statistics, "
            f"by {who}"
        )
