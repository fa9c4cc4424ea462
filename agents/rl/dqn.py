"""DQN for the RL isolators (stable-baselines3's): its model, with a policy whose action
values never exceed the largest return of the Bayes-risk reward
(:func:`fdigym.agents.rl.policies.loss_dqn_policy`)."""

from __future__ import annotations

from typing import Any

from stable_baselines3 import DQN

from fdigym.agents.rl.policies import loss_dqn_policy
from fdigym.agents.rl.settings import RLSettings


def build(c: RLSettings, policy_kwargs: dict[str, Any], common: dict[str, Any]) -> DQN:
    """DQN of settings ``c`` (``common``: the arguments of every SB3 algorithm)."""
    policy_kwargs["net_arch"] = [c.hidden, c.hidden]
    return DQN(
        loss_dqn_policy(),
        buffer_size=c.buffer_size,
        learning_starts=c.learning_starts,
        batch_size=256,
        train_freq=1,
        gradient_steps=c.gradient_steps,
        n_steps=c.n_step_returns,
        target_update_interval=c.target_update_interval,
        exploration_fraction=c.exploration_fraction,
        exploration_final_eps=c.exploration_final_eps,
        policy_kwargs=policy_kwargs,
        **common,
    )
