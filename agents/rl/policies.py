"""The pieces the RL agents' SB3 policies are built from: the features extractors of the
innovation and of the GLR observations, and DQN's policy whose action values never exceed
the largest return of the Bayes-risk reward."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from fdigym.agents.architectures import GLRMLP
from fdigym.agents.classifiers import shipped_classifier
from fdigym.agents.features import GLR_FEATURES
from fdigym.isolation import declare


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


class PosteriorExtractor(BaseFeaturesExtractor):
    """The log-odds of each component against ``none`` that a frozen copy of a GLR classifier
    (``teacher``, a shipped :class:`~fdigym.agents.classifiers.GLRMLP`) gives the ``glr``
    observations (:class:`fdigym.agents.rl.env.GLRObservations`): of the decision's sample and
    of the statistics that persisted since the previous decision, and each component's lead
    over its best rival in both (the classifiers' stopping rule is a threshold on the first
    and a margin on the second, which the policy then reads along one axis), through
    ``asinh`` (24 features: order kept, a large fault's log-odds of thousands do not saturate
    the network; clipped at 30 they hid which component led). The policy learns when to stop
    and what to declare from the classifier's evidence; the teacher's weights and calibrated
    threshold are part of the policy's (a checkpoint needs no other file): built empty, filled
    by :meth:`load_teacher` or a checkpoint.

    :meth:`confident` is the agent's shield: a declaration needs the persisted evidence above
    the teacher's threshold, which was calibrated for a false alarm in 1000 fault-free
    engines, and its leading component ahead of the rest by a margin; the policy chooses when,
    beyond it, to stop and what to declare.
    """

    def __init__(self, observation_space: spaces.Box):
        super().__init__(observation_space, 24)
        self.features = GLR_FEATURES
        self.teacher = GLRMLP(1, GLR_FEATURES).requires_grad_(False)
        self.register_buffer("threshold", torch.full((1,), float("inf")))

    def load_teacher(self, name: str, folder: str | Path | None = None) -> None:
        """Take the shipped classifier ``name``'s weights and threshold (from ``folder``, the
        shipped one by default; after SB3's initialisation of the policy, which would
        overwrite the weights)."""
        isolator = shipped_classifier(name, folder)
        if not isinstance(isolator.model, GLRMLP):
            raise ValueError(f"teacher {name!r} is not a GLR classifier (mlp-glr)")
        self.teacher.load_state_dict(isolator.model.state_dict())
        self.threshold.fill_(float(isolator.threshold))

    def log_odds(self, observations: torch.Tensor) -> torch.Tensor:
        """The teacher's log-odds ``(n, 2, 6)`` of the decision's sample and of the persisted
        statistics."""
        now = observations[:, : self.features]
        n_stats = observations.shape[1] - self.features
        persisted = torch.cat([observations[:, self.features :], now[:, n_stats:]], dim=1)
        both = torch.stack([now, persisted], dim=1).reshape(-1, 1, self.features)
        logits = self.teacher(both).reshape(len(observations), 2, -1)
        return logits[..., 1:] - logits[..., :1]

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        odds = self.log_odds(observations)
        top2 = odds.topk(2, dim=-1).values
        rival = torch.where(odds >= top2[..., :1], top2[..., 1:], top2[..., :1])
        return torch.asinh(torch.cat([odds, odds - rival], dim=-1).flatten(1))

    def confident(self, observations: np.ndarray, margin: float | np.ndarray = 0.0) -> np.ndarray:
        """Rows ``(n,)`` whose persisted log-odds of their leading component pass the
        threshold, ahead of its best rival's by at least ``margin`` (one, or one per row)."""
        with torch.no_grad():
            odds = self.log_odds(torch.as_tensor(observations, dtype=torch.float32))[:, 1]
        top2 = odds.topk(2, dim=1).values.numpy()
        threshold = float(self.threshold)
        return (top2[:, 0] > threshold) & (top2[:, 0] - top2[:, 1] >= np.asarray(margin))

    def leading_actions(self, observations: np.ndarray) -> np.ndarray:
        """Rows' declarations ``(n,)`` of the component whose persisted log-odds lead (what
        the shield passes, declared with no policy: the agents' ablation)."""
        with torch.no_grad():
            odds = self.log_odds(torch.as_tensor(observations, dtype=torch.float32))[:, 1]
        return declare(odds.argmax(dim=1).numpy().astype(np.int64))

    def trained_operating_points(self, observations: np.ndarray) -> np.ndarray:
        """Rows ``(n,)`` whose operating point (the features' last entry) lies in the range
        the teacher was trained on (``standard/train``'s OP 3-9), where its features are
        not clamped."""
        op = np.asarray(observations)[:, self.features - 1]
        return (op >= float(self.teacher.low[-1])) & (op <= float(self.teacher.high[-1]))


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


def posterior_extractor(policy: Any) -> PosteriorExtractor:
    """The teacher's extractor inside a ``glr`` agent's policy (PPO's or DQN's)."""
    return next(m for m in policy.modules() if isinstance(m, PosteriorExtractor))
