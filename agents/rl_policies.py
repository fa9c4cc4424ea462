"""The pieces the RL agents' SB3 policies are built from: the features extractor of the
innovation observations and DQN's policy whose action values never exceed the largest
return of the Bayes-risk reward."""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor


class AsinhExtractor(BaseFeaturesExtractor):
    """``asinh`` of the innovation features: the identity over the fault-free range of a
    z-score, logarithmic beyond, so a large fault does not saturate the network. Features
    ``constant`` in training read 0 (their weights were never trained: stale-reading counts,
    which only stuck and dead sensors raise, once named the wrong sensor); the mask is a
    buffer of the policy, saved with its weights."""

    def __init__(self, observation_space: spaces.Box, constant: tuple[int, ...] = ()):
        features = int(np.prod(observation_space.shape))
        super().__init__(observation_space, features)
        keep = torch.ones(features)
        keep[list(constant)] = 0.0
        self.register_buffer("keep", keep)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return torch.asinh(observations.flatten(1)) * self.keep


def loss_dqn_policy() -> type:
    """SB3's DQN policy with action values ``-softplus(q)``: never above 0, the largest return
    of the Bayes-risk reward (an unconstrained network overestimated them by up to 1.85)."""
    from stable_baselines3.dqn.policies import DQNPolicy, QNetwork

    class LossQNetwork(QNetwork):
        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            return -torch.nn.functional.softplus(super().forward(obs))

    class LossDQNPolicy(DQNPolicy):
        def make_q_net(self) -> QNetwork:
            net_args = self._update_features_extractor(self.net_args, features_extractor=None)
            return LossQNetwork(**net_args).to(self.device)

    return LossDQNPolicy
