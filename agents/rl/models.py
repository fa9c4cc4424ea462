"""The SB3 model of an agent's settings, also the shape of its checkpoint: the features
extractor of its observations (:mod:`fdigym.agents.rl.policies`) and its algorithm's model
(:mod:`fdigym.agents.rl.ppo`, :mod:`fdigym.agents.rl.dqn`)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from stable_baselines3.common.vec_env import VecEnv

from fdigym.agents.rl import dqn, ppo
from fdigym.agents.rl.policies import AsinhExtractor, PosteriorExtractor
from fdigym.agents.rl.settings import RLSettings

#: Each algorithm's model of the settings, the policy's keyword arguments and the arguments
#: every SB3 algorithm takes.
BUILDERS: dict[str, Callable[[RLSettings, dict, dict], Any]] = {
    "ppo": ppo.build,
    "dqn": dqn.build,
}


def build_model(
    settings: RLSettings,
    env: VecEnv,
    tensorboard_log: str | None = None,
    constant: tuple[int, ...] = (),
    *,
    teacher_weights: bool = True,
    teachers: Path | None = None,
):
    """The SB3 model of ``settings.algo`` on ``env`` (also the shape of a checkpoint), its
    features extractor ignoring the observation entries ``constant`` in training (``glr``
    observations: reading them with the teacher's weights from the folder ``teachers``, the
    shipped one by default, or, without ``teacher_weights``, with empty ones a checkpoint
    fills)."""
    c = settings
    if c.observations == "glr":
        extractor: dict[str, Any] = {
            "features_extractor_class": PosteriorExtractor,
            "features_extractor_kwargs": {},
        }
    else:
        extractor = {
            "features_extractor_class": AsinhExtractor,
            "features_extractor_kwargs": {"constant": tuple(constant)},
        }
    policy_kwargs: dict[str, Any] = {**extractor, "activation_fn": torch.nn.ReLU}
    common = {
        "env": env,
        "seed": c.seed,
        "device": "cpu",
        "verbose": 0,
        "tensorboard_log": tensorboard_log,
        "learning_rate": c.learning_rate,
        "gamma": c.gamma,
    }
    model = BUILDERS[c.algo](c, policy_kwargs, common)
    if c.observations == "glr" and teacher_weights:
        # every extractor of the policy (DQN's online and target networks have one each)
        for module in model.policy.modules():
            if isinstance(module, PosteriorExtractor):
                module.load_teacher(c.warm_start, teachers)
    return model
