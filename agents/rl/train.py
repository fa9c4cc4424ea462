"""Training of the RL agents on the Bayes-risk reward (:func:`train_rl`): episodes, the
algorithm's model, PPO's warm start, the learning curve with early stopping on validation
risk, the checkpoint and its model card."""

from __future__ import annotations

import copy
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecMonitor

from fdigym import __version__
from fdigym.agents.classifiers import CHECKPOINT_FORMAT
from fdigym.agents.common import (
    read_checkpoint,
    shipped_checkpoint,
    torch_threads,
    write_checkpoint,
)
from fdigym.agents.datasets import training_episodes
from fdigym.agents.rl import ppo
from fdigym.agents.rl.data import constant_features, curriculum_episodes, training_mix
from fdigym.agents.rl.env import SB3VecEnv
from fdigym.agents.rl.isolator import RLIsolator, shield_of
from fdigym.agents.rl.models import build_model
from fdigym.agents.rl.settings import RL_FORMAT, VALIDATION_FIRST, RLSettings
from fdigym.agents.train import CALIBRATION_SEED, validation_metrics, write_model_card
from fdigym.envs.config import BayesRisk
from fdigym.splits import SEED_RANGES


class LearningCurve(BaseCallback):
    """Every ``timesteps / points`` decisions: the mean training return of the last episodes
    and the balanced accuracy and mean Bayes risk on validation episodes, into TensorBoard and
    :attr:`points`; keeps the policy of least validation risk (:attr:`best_state`, early
    stopping); switches the curriculum's stage at ``switch_at``."""

    def __init__(
        self,
        settings: RLSettings,
        validation: tuple[list[int], list[dict]],
        env: SB3VecEnv,
        full: tuple[list[int], list[dict]],
        switch_at: int,
    ):
        super().__init__()
        self.settings, self.validation = settings, validation
        self.every = max(settings.timesteps // settings.curve_points, 1)
        self.env, self.full, self.switch_at = env, full, switch_at
        self.points: list[dict] = []
        self.best_state: dict | None = None
        self._next = 0

    def _on_training_start(self) -> None:
        from stable_baselines3.common.logger import HParam

        hp = {
            k: v if isinstance(v, (int, float, str)) else str(v)
            for k, v in asdict(self.settings).items()
        }
        self.logger.record(
            "hparams",
            HParam(hp, {"validation/balanced_accuracy": 0.0}),
            exclude=("stdout", "log", "json", "csv"),
        )

    def _on_step(self) -> bool:
        steps = self.num_timesteps
        if self.switch_at and steps >= self.switch_at and self.env.episodes is not self.full:
            self.env.set_episodes(self.full)
        if steps >= self._next:
            self._next += self.every
            self.points.append(self.measure(steps))
        return True

    def measure(self, steps: int) -> dict:
        """One point of the curve at ``steps`` decisions."""
        # the deployed agent, its false-alarm calibration included: early stopping keeps the
        # policy the board scores (a policy's own choices false-alarm far more often)
        isolator = RLIsolator(self.model.policy, self.settings, name=self.settings.algo)
        seeds, options = self.validation
        risk = BayesRisk(**self.settings.bayes_risk)
        metrics = validation_metrics(isolator, options, seed=seeds, risk=risk)
        returns = [e["r"] for e in self.model.ep_info_buffer]
        point = {
            "timesteps": int(steps),
            "mean_return": float(np.mean(returns)) if returns else None,
            **{k: metrics[k] for k in ("bayes_risk", "balanced_accuracy", "false_alarm_rate")},
        }
        if all(point["bayes_risk"] < p["bayes_risk"] for p in self.points):
            self.best_state = copy.deepcopy(self.model.policy.state_dict())
            self.best_timesteps = int(steps)
        for name in ("bayes_risk", "balanced_accuracy", "false_alarm_rate"):
            self.logger.record(f"validation/{name}", point[name])
        return point


def train_rl(
    algo: str,
    out: str | Path,
    settings: RLSettings | None = None,
    *,
    progress: bool = True,
    command: str = "",
    teachers: str | Path | None = None,
) -> dict:
    """Train an agent (``ppo``: MaskablePPO warm-started from a classifier; ``dqn``) on the
    Bayes-risk reward over ``standard/train`` episodes, save a checkpoint and a model card
    with the learning curve, and return the card. The classifier it imitates or reads
    (``settings.warm_start``) is the one in the folder ``teachers`` (the shipped one by
    default; ``fdigym train pretrained --out DIR`` passes DIR, where it trained them)."""
    c = settings if settings is not None else RLSettings.of_entry(algo)
    if c.algo != algo:
        c = replace(c, algo=algo)
    folder = None if teachers is None else Path(teachers)
    with torch_threads(c.threads):
        return _train(c, Path(out), progress=progress, command=command, teachers=folder)


def _train(
    c: RLSettings, out: Path, *, progress: bool, command: str, teachers: Path | None
) -> dict:
    out.parent.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    full = training_mix(c.episodes, c.fault_free_episodes, c)
    first = curriculum_episodes(full, c.curriculum_magnitude) if c.curriculum_fraction else full
    base = c.training_env(c.num_envs, action_repeat=c.action_repeat, episodes=first)
    constant = constant_features(full, c) if c.observations == "innovations" else ()
    model = build_model(
        c,
        VecMonitor(base),
        str(Path("runs/tensorboard") / out.stem),
        constant=constant,
        teachers=teachers,
    )
    base.shield = shield_of(model.policy, c)
    card: dict[str, Any] = {"constant_features": list(constant)}
    if c.warm_start:
        path = shipped_checkpoint(c.warm_start, teachers)
        digest = read_checkpoint(path, CHECKPOINT_FORMAT, "classifier")["sha256"]
        card["teacher_checkpoint"] = {"path": str(path), "sha256": digest}
    if c.algo == "ppo" and c.warm_start:
        card["behaviour_cloning"] = ppo.clone(model, c, progress, teachers)
    val_seeds, val_options = training_episodes(
        c.validation_episodes, first=VALIDATION_FIRST, deterioration=c.deterioration
    )
    # The curve (and the early stopping it drives) has episodes of its own, after the
    # validation ones, so that the card's validation is not the selection's.
    curve_episodes = training_episodes(
        c.curve_episodes,
        first=VALIDATION_FIRST + c.validation_episodes,
        deterioration=c.deterioration,
    )
    curve = LearningCurve(
        c, curve_episodes, base, full, switch_at=int(c.curriculum_fraction * c.timesteps)
    )
    learn_started = time.perf_counter()
    _learn(model, c, curve, progress)
    card.update(_card(c, model, curve, command, started, learn_started, (val_seeds, val_options)))
    _save(out, c, model, card)
    write_model_card(out.with_suffix(".md"), card)
    return card


def _card(
    c: RLSettings,
    model: Any,
    curve: LearningCurve,
    command: str,
    started: float,
    learn_started: float,
    validation: tuple[list[int], list[dict]],
) -> dict[str, Any]:
    """What the model card records of a trained agent: its settings, seeds, times, validation
    metrics (on ``validation``, seeds and options) and learning curve."""
    val_seeds, val_options = validation
    train0 = SEED_RANGES["standard/train"][0]
    return {
        "kind": c.algo,
        "observations": c.observations,
        "command": command,
        "seed": c.seed,
        "settings": asdict(c),
        "fdigym_version": __version__,
        "training_seconds": round(time.perf_counter() - started, 1),
        "optimisation_seconds": round(time.perf_counter() - learn_started, 1),
        "epochs": 1,
        "timesteps": c.timesteps,
        "engine_steps": int(model.num_timesteps * c.action_repeat),
        "selected_timesteps": curve.best_timesteps,
        "train_episodes": c.episodes,
        "train_seeds": [train0, train0 + c.episodes - 1],
        "fault_free_seeds": [CALIBRATION_SEED, CALIBRATION_SEED + c.fault_free_episodes - 1],
        "validation_episodes": c.validation_episodes,
        "validation_seeds": [val_seeds[0], val_seeds[-1]],
        "curve_seeds": [curve.validation[0][0], curve.validation[0][-1]],
        "validation": validation_metrics(
            RLIsolator(model.policy, c, name=c.algo),
            val_options,
            seed=val_seeds,
            risk=BayesRisk(**c.bayes_risk),
        ),
        "learning_curve": curve.points,
    }


def _learn(model: Any, c: RLSettings, curve: LearningCurve, progress: bool) -> None:
    """The reward phase: PPO's critic warm-up, then ``c.timesteps`` decisions; the policy of
    least validation risk along the curve is kept."""
    warm_up = c.algo == "ppo" and c.critic_warm_up > 0
    if warm_up:
        ppo.warm_up_critic(model, c.critic_warm_up, curve, progress)
    model.learn(
        total_timesteps=c.timesteps,
        progress_bar=progress,
        callback=curve,
        reset_num_timesteps=not warm_up,
    )
    curve.points.append(curve.measure(model.num_timesteps))
    model.policy.load_state_dict(curve.best_state)


def _save(out: Path, settings: RLSettings, model: Any, card: dict) -> None:
    """The checkpoint of a trained agent: policy weights, settings, card."""
    write_checkpoint(
        out,
        {
            "format": RL_FORMAT,
            "algo": settings.algo,
            "settings": asdict(settings),
            "state_dict": model.policy.state_dict(),
            "info": card,
        },
    )
