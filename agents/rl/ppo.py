"""PPO for the RL isolators (sb3-contrib's MaskablePPO: masks keep the policy from declaring
during the start-up reference): its model, its warm start by behaviour cloning of a shipped
classifier, and the critic's warm-up before fine-tuning on the reward."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from sb3_contrib import MaskablePPO
from stable_baselines3.common.callbacks import BaseCallback

from fdigym.agents.classifiers import shipped_classifier
from fdigym.agents.rl.data import behaviour_cloning, teacher_decisions
from fdigym.agents.rl.settings import RLSettings
from fdigym.isolation import FIRST_DECLARATION, KEEP_WATCHING


def build(c: RLSettings, policy_kwargs: dict[str, Any], common: dict[str, Any]) -> MaskablePPO:
    """MaskablePPO of settings ``c`` (``common``: the arguments of every SB3 algorithm)."""
    policy_kwargs["net_arch"] = {"pi": [c.hidden, c.hidden], "vf": [c.hidden, c.hidden]}
    model = MaskablePPO(
        "MlpPolicy",
        n_steps=c.n_steps,
        batch_size=c.batch_size,
        n_epochs=c.n_epochs,
        clip_range=c.clip_range,
        ent_coef=c.ent_coef,
        target_kl=c.target_kl,
        policy_kwargs=policy_kwargs,
        **common,
    )
    if c.declare_prior is not None:
        set_declare_prior(model.policy, c.declare_prior)
    return model


def set_declare_prior(policy: Any, prior: float) -> None:
    """Start ``policy`` watching: its action head declares at a decision with probability
    ``prior`` (split over the components) whatever it observes, so that random declarations
    are rare and each one's outcome tells the critic something."""
    head = policy.action_net
    with torch.no_grad():
        head.weight.zero_()
        head.bias.zero_()
        declarations = head.bias.numel() - 1
        head.bias[KEEP_WATCHING] = float(np.log(declarations * (1.0 - prior) / prior))


def clone(model: Any, c: RLSettings, progress: bool, teachers: Path | None) -> dict:
    """PPO's warm start: the policy imitates the shipped classifier ``c.warm_start`` (from
    the folder ``teachers``); what the card records of it."""
    started = time.perf_counter()
    teacher = shipped_classifier(c.warm_start, teachers)
    x, y = teacher_decisions(teacher, c, progress=progress)
    return {
        "teacher": c.warm_start,
        "samples": int(len(y)),
        "declaring_share": round(float(np.mean(y >= FIRST_DECLARATION)), 4),
        "final_loss": round(behaviour_cloning(model, x, y, c.bc_epochs, c.seed), 4),
        "seconds": round(time.perf_counter() - started, 1),
    }


def warm_up_critic(
    model: Any, decisions: int, callback: BaseCallback | None, progress: bool
) -> None:
    """Train PPO's value function alone for ``decisions`` (the cloned actor frozen: only the
    critic's parameters are in the optimizer), so that fine-tuning starts from advantages
    of the cloned policy rather than of a random critic."""
    policy = model.policy
    actor_optimizer = policy.optimizer
    critic = [*policy.mlp_extractor.value_net.parameters(), *policy.value_net.parameters()]
    policy.optimizer = torch.optim.Adam(critic, lr=model.learning_rate)
    try:
        model.learn(total_timesteps=decisions, progress_bar=progress, callback=callback)
    finally:
        policy.optimizer = actor_optimizer
