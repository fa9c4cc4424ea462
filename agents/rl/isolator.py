"""A trained RL agent as a batch-first isolator (:class:`RLIsolator`), its shield (where it
may declare) and its checkpoint's policy."""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fdigym.agents.common import (
    CALIBRATION_CODE,
    TrainedIsolator,
    check_family,
    read_checkpoint,
    torch_threads,
    weights_digest,
)
from fdigym.agents.rl.models import build_model
from fdigym.agents.rl.policies import posterior_extractor
from fdigym.agents.rl.settings import RL_FORMAT, RLSettings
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
)


def shield_of(
    policy: Any, settings: RLSettings, task: Task | None = None
) -> Callable[[np.ndarray], np.ndarray] | None:
    """Where the agent of ``settings`` may declare on ``task``'s env configuration
    (training's by default), as a function of its observations (its extractor's
    :meth:`~fdigym.agents.rl.policies.PosteriorExtractor.confident`, with
    :attr:`RLSettings.shield_margin` inside the teacher's training envelope and
    :attr:`RLSettings.shield_margin_off_envelope` outside it), or ``None`` without a shield."""
    if not settings.shield:
        return None
    extractor = posterior_extractor(policy)
    inside, outside = settings.shield_margin, settings.shield_margin_off_envelope
    if outside is None or outside == inside:
        return partial(extractor.confident, margin=inside)
    trained = Task.of(settings.env_kwargs)
    if (task or trained).config.loop != trained.config.loop:
        return partial(extractor.confident, margin=outside)

    def shield(observations: np.ndarray) -> np.ndarray:
        trained = extractor.trained_operating_points(observations)
        return extractor.confident(observations, margin=np.where(trained, inside, outside))

    return shield


class RLIsolator(TrainedIsolator):
    """A trained SB3 policy as a batch-first isolator (a :class:`TrainedIsolator`): it reads
    the observations it was trained on (the env's ``innovations``, or ``glr`` observations it
    computes from the raw readings and operating point for the task's env configuration),
    decides every
    ``action_repeat`` samples of a row's episode once the start-up reference is learned (as in
    training) and watches in between; inference on ``threads`` torch threads.

    With ``without_policy`` (a shielded agent only), the policy is not asked: the teacher's
    leading component is declared wherever the shield passes. It is the agent's ablation,
    what its shield and teacher achieve without reinforcement learning. An agent trained with
    ``false_alarm_calibration`` declares only where its policy's log-odds of the declaration
    against watching pass :attr:`threshold`, calibrated on the first reset (``calibrate``), at
    :attr:`RLSettings.persistence` decisions in a row naming the same component."""

    family = Family.RL

    def __init__(
        self,
        policy: Any,
        settings: RLSettings,
        *,
        name: str,
        threads: int = 1,
        task: Task | dict | None = None,
        without_policy: bool = False,
        calibrate: bool = True,
    ):
        if without_policy and not settings.shield:
            raise ValueError("without_policy needs a shielded agent (its shield decides when)")
        super().__init__(
            name=name,
            task=task,
            threads=threads,
            calibrate=settings.false_alarm_calibration and calibrate,
        )
        self.policy, self.settings = policy, settings
        self.without_policy = bool(without_policy)
        self.action_repeat = int(settings.action_repeat)
        self.observations = settings.make_observations(self.task)
        self.obs_mode = "innovations" if self.observations is None else "raw"
        self.observe_operating_point = self.observations is not None
        self.shield = shield_of(policy, settings, self.task)
        #: The level the policy's log-odds of its declaration against watching must pass: 0
        #: (its own choice), raised on the first reset to the false-alarm specification's
        #: level where ``settings.false_alarm_calibration`` (:meth:`calibrate`).
        self.threshold = 0.0

    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path,
        name: str | None = None,
        task: Task | dict | None = None,
        without_policy: bool = False,
    ) -> RLIsolator:
        """Rebuild the policy of a checkpoint saved by :func:`train_rl`, for ``task``
        (``without_policy``: its ablation)."""
        path = Path(path)
        data = read_checkpoint(path, RL_FORMAT, "RL")
        try:
            raw = dict(data["settings"])
            raw["deterioration"] = tuple(raw["deterioration"])
            settings = RLSettings(**raw)
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"{path}: checkpoint field 'settings' is not valid ({err})") from None
        check_family(path, name, settings.family)
        model = build_model(settings, settings.training_env(1), teacher_weights=False)
        try:
            model.policy.load_state_dict(data["state_dict"])
        except RuntimeError as err:
            raise ValueError(f"{path}: checkpoint does not match its policy ({err})") from None
        isolator = cls(
            model.policy,
            settings,
            name=name or settings.family,
            task=task,
            without_policy=without_policy,
        )
        isolator.checkpoint, isolator.training = path, dict(data["info"])
        return isolator

    @property
    def description(self) -> str:
        """The board's one line on this entry."""
        who = "its shield and teacher without the policy" if self.without_policy else "its policy"
        return (
            f"An SB3 {self.settings.algo.upper()} agent on {self.settings.observations} "
            f"observations, deciding every {self.action_repeat} samples by {who}"
        )

    @property
    def network(self) -> Any:
        return self.policy

    @property
    def shared_stream(self) -> Any:
        """The GLR features the ``glr`` observations are made of
        (:class:`~fdigym.agents.features.GLRStream`, which other isolators may read too), or
        ``None`` (``innovations``)."""
        return None if self.observations is None else self.observations.stream

    @shared_stream.setter
    def shared_stream(self, stream: Any) -> None:
        self.observations.stream = stream

    def calibrate(self) -> float:
        """The level of the policy's declaration log-odds that fault-free engines of the
        watched configuration pass at the task's false-alarm rate (at least 0; cached per
        weights, configuration and specification)."""
        spec = self.task.false_alarms
        key = [
            "rl-declaration",
            weights_digest(self.policy.state_dict()),
            self.settings.persistence,
            self.task.env_kwargs,
            spec.key(),
        ]
        return float(
            calibrated(
                key,
                lambda: spec.threshold(self.fault_free_peaks(), floor=0.0),
                CALIBRATION_CODE,
                (0.0, LOG_ODDS_CEILING),
            )
        )

    def fault_free_peaks(self, chunk: int = 500) -> np.ndarray:
        """Per calibration engine of the task's false-alarm specification (fault-free
        engines of the watched configuration, the corner ones last), the highest threshold
        at which the agent declares (:func:`~fdigym.isolation.persistent_declaration_level`
        of its decisions)."""
        kwargs = self.task.calibration_kwargs(self)
        seeds, options = self.task.false_alarms.calibration_engines()
        peaks = []
        for start in range(0, len(seeds), chunk):
            part = seeds[start : start + chunk]
            forced = options[start : start + chunk]
            obs = simulate_observations(len(part), seed=part, options=forced, **kwargs)
            self.reset(len(part))
            decisions = obs.shape[1] // self.action_repeat + 1
            best = np.full((len(part), decisions), KEEP_WATCHING, dtype=np.int64)
            level = np.full((len(part), decisions), -np.inf)
            made = np.zeros(len(part), dtype=np.int64)
            done = np.zeros(len(part), dtype=bool)
            for k in range(obs.shape[1]):
                rows = self._deciding(obs[:, k], done)
                if rows.size:
                    best[rows, made[rows]], level[rows, made[rows]] = self.declaration_levels(
                        self._seen(obs[:, k], rows)
                    )
                    made[rows] += 1
            persistence = min(self.settings.persistence, decisions)
            peaks.append(persistent_declaration_level(best, level, persistence))
        return np.concatenate(peaks)

    def declaration_levels(self, seen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For observations ``seen`` (the agent's, ``(n, d)``), the declaration the policy
        ranks first and its log-probability against watching's."""
        with torch_threads(self.threads), torch.no_grad():
            tensor = torch.as_tensor(np.asarray(seen, dtype=np.float32))
            logits = self.policy.get_distribution(tensor).distribution.logits.numpy()
        best = FIRST_DECLARATION + np.argmax(logits[:, FIRST_DECLARATION:], axis=1)
        level = logits[np.arange(len(best)), best] - logits[:, KEEP_WATCHING]
        return best, level

    def _start(self, n: int) -> None:
        self.n = n
        self._since_ready = np.full(self.n, -1, dtype=np.int64)
        self._samples = np.zeros(self.n, dtype=np.int64)
        self._persisting = PersistentDeclarations(self.n, self.settings.persistence)
        if self.observations is not None:
            self.observations.reset(self.n)

    def _deciding(self, obs: np.ndarray, done: np.ndarray) -> np.ndarray:
        """The rows that decide at this sample (the observation pipeline advanced by it)."""
        if self.observations is None:
            self._since_ready[done] = -1
            # The features are zero, but the power setting, until the reference is learned.
            ready = (self._since_ready >= 0) | np.any(obs[:, :-1] != 0, axis=1)
            self._since_ready = np.where(ready, self._since_ready + 1, -1)
            decide = ready & (self._since_ready % self.action_repeat == 0)
        else:
            # As in training: decisions every action_repeat samples from the episode's start.
            self._samples = np.where(done, 0, self._samples)
            self.observations.update(obs, done | (self._samples == 0))
            decide = self.observations.ready & (self._samples % self.action_repeat == 0)
            self._samples += 1
        return np.flatnonzero(decide)

    def _seen(self, obs: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """What the deciding ``rows`` observe: the env's observations or the agent's own."""
        return obs[rows] if self.observations is None else self.observations.observe(rows)

    def act(self, obs: np.ndarray, done: np.ndarray) -> np.ndarray:
        obs, done = np.asarray(obs), np.asarray(done, dtype=bool)
        rows = self._deciding(obs, done)
        self._persisting.clear(np.flatnonzero(done))
        actions = np.full(self.n, KEEP_WATCHING, dtype=np.int64)
        if rows.size:
            seen = self._seen(obs, rows)
            if self.settings.false_alarm_calibration:
                chosen, level = self.declaration_levels(seen)
                go = self._persisting.decide(rows, chosen, level, self.threshold)
                actions[rows] = np.where(go, chosen, KEEP_WATCHING)
                return actions
            with torch_threads(self.threads):
                if self.without_policy:
                    chosen = posterior_extractor(self.policy).leading_actions(seen)
                else:
                    chosen, _ = self.policy.predict(
                        np.asarray(seen, dtype=np.float32), deterministic=True
                    )
                if self.shield is not None:
                    chosen = np.where(self.shield(seen), chosen, KEEP_WATCHING)
            actions[rows] = chosen
        return actions

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """DQN's action values ``(n, 7)`` of the agent's observations (the expected returns)."""
        with torch_threads(self.threads), torch.no_grad():
            return self.policy.q_net(torch.as_tensor(obs, dtype=torch.float32)).numpy()
