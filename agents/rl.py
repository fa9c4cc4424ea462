"""Reinforcement-learning isolators with stable-baselines3 on ``fdigym/GE21-v0``: the SB3
``VecEnv`` adapter over the native vector env, PPO and DQN training with frame-stacked,
normalized observations, and the trained policy as a batch-first isolator.

stable-baselines3 does not take a Gymnasium ``VectorEnv``: :class:`SB3VecEnv` runs
:class:`~fdigym.envs.ge21_env.GE21VectorEnv` in same-step autoreset mode and returns what SB3
expects (``reset()`` gives observations only; ``step_wait()`` gives ``obs, rewards, dones,
infos`` with ``infos[i]["terminal_observation"]`` and ``infos[i]["TimeLimit.truncated"]``), so
agents train at vector speed.

Checkpoints hold the policy's ``state_dict`` and the normalization statistics as tensors,
loaded with ``torch.load(..., weights_only=True)``; SB3's own zip and ``VecNormalize`` pickles
are not used because loading them can run code.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.vec_env import VecEnv, VecFrameStack, VecNormalize

from fdigym import __version__
from fdigym.agents.common import read_checkpoint, write_checkpoint
from fdigym.agents.datasets import training_episodes
from fdigym.envs.ge21_env import GE21VectorEnv

RL_FORMAT = "fdigym.rl/1"
ALGORITHMS = ("ppo", "dqn")


class SB3VecEnv(VecEnv):
    """A stable-baselines3 ``VecEnv`` over ``num_envs`` engines of the native vector env."""

    def __init__(self, num_envs: int, **env_kwargs: Any):
        self.venv = GE21VectorEnv(num_envs=num_envs, autoreset_mode="same_step", **env_kwargs)
        super().__init__(
            num_envs, self.venv.single_observation_space, self.venv.single_action_space
        )
        self._actions = np.zeros(num_envs, dtype=np.int64)

    def reset(self) -> np.ndarray:
        seed = self._seeds[0] if self._seeds and self._seeds[0] is not None else None
        obs, _ = self.venv.reset(seed=seed)
        self._reset_seeds()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.int64).reshape(self.num_envs)

    def step_wait(self):
        obs, rewards, terminated, truncated, info = self.venv.step(self._actions)
        dones = terminated | truncated
        infos: list[dict] = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(dones):
            infos[i] = {
                "terminal_observation": info["final_obs"][i],
                "TimeLimit.truncated": bool(truncated[i] and not terminated[i]),
                "outcome": info["outcome"][i],
            }
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list:
        return [getattr(self.venv, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list:
        result = getattr(self.venv, method_name)(*args, **kwargs)
        return [result] * len(self._get_indices(indices))

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._get_indices(indices))


def _algorithm(name: str):
    from stable_baselines3 import DQN, PPO

    if name not in ALGORITHMS:
        raise ValueError(f"algorithm {name!r} is not one of {list(ALGORITHMS)}")
    return {"ppo": PPO, "dqn": DQN}[name]


def _build(algo: str, env: VecEnv, seed: int, tensorboard_log: str | None = None):
    cls = _algorithm(algo)
    common = {
        "policy": "MlpPolicy",
        "env": env,
        "seed": seed,
        "device": "cpu",
        "verbose": 0,
        "tensorboard_log": tensorboard_log,
    }
    if algo == "ppo":
        return cls(
            n_steps=128,
            batch_size=1024,
            n_epochs=4,
            learning_rate=3e-4,
            gamma=0.99,
            ent_coef=0.01,
            **common,
        )
    # One vector step brings num_envs transitions: train 8 batches per vector step.
    return cls(
        learning_rate=5e-4,
        buffer_size=200_000,
        learning_starts=5_000,
        batch_size=256,
        train_freq=1,
        gradient_steps=8,
        target_update_interval=2_000,
        exploration_fraction=0.3,
        exploration_final_eps=0.02,
        gamma=0.99,
        **common,
    )


@dataclass(frozen=True)
class RLSettings:
    """Training settings of an RL agent (one home for their defaults; recorded on the model
    card): environment steps, parallel envs, stacked frames, seed, validation episodes."""

    timesteps: int = 300_000
    num_envs: int = 64
    n_stack: int = 8
    seed: int = 0
    validation_episodes: int = 210


def train_rl(
    algo: str,
    out: str | Path,
    settings: RLSettings | None = None,
    *,
    progress: bool = True,
    command: str = "",
) -> dict:
    """Train PPO or DQN on ``fdigym/GE21-v0`` (frame-stacked, normalized), save a checkpoint
    and a model card, and return the card."""
    from fdigym.agents.train import validation_metrics, write_model_card

    c = settings or RLSettings()
    timesteps, num_envs, n_stack, seed = c.timesteps, c.num_envs, c.n_stack, c.seed
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    base = SB3VecEnv(num_envs)
    base.seed(seed)
    env = VecNormalize(VecFrameStack(base, n_stack=n_stack), norm_obs=True, norm_reward=False)
    model = _build(algo, env, seed, tensorboard_log=str(Path("runs") / "tensorboard" / out.stem))
    model.learn(total_timesteps=timesteps, progress_bar=progress)
    rms = env.obs_rms
    isolator = RLIsolator(
        model.policy,
        algo=algo,
        n_stack=n_stack,
        mean=rms.mean,
        var=rms.var,
        clip=env.clip_obs,
        epsilon=env.epsilon,
    )
    val_seeds, val_options = training_episodes(c.validation_episodes, first=100_000)
    metrics = validation_metrics(isolator, val_options, seed=int(val_seeds[0]))
    card = {
        "kind": algo,
        "obs_mode": "raw",
        "command": command,
        "seed": seed,
        "settings": asdict(c),
        "fdigym_version": __version__,
        "training_seconds": round(time.perf_counter() - started, 1),
        "optimisation_seconds": round(time.perf_counter() - started, 1),
        "epochs": 1,
        "timesteps": timesteps,
        "num_envs": num_envs,
        "n_stack": n_stack,
        "validation_episodes": c.validation_episodes,
        "validation_seeds": [val_seeds[0], val_seeds[-1]],
        "validation": metrics,
    }
    _save(out, algo, n_stack, env, model, card)
    write_model_card(out.with_suffix(".md"), card)
    return card


def _save(out: Path, algo: str, n_stack: int, env: VecNormalize, model: Any, card: dict) -> None:
    """The checkpoint of a trained agent: policy weights, frame stack, normalization, card."""
    write_checkpoint(
        out,
        {
            "format": RL_FORMAT,
            "algo": algo,
            "n_stack": n_stack,
            "mean": torch.as_tensor(env.obs_rms.mean),
            "var": torch.as_tensor(env.obs_rms.var),
            "clip": float(env.clip_obs),
            "epsilon": float(env.epsilon),
            "state_dict": model.policy.state_dict(),
            "info": card,
        },
    )


class RLIsolator:
    """A trained SB3 policy as a batch-first isolator, with its own frame stack and the
    normalization statistics of training (as ``VecFrameStack`` and ``VecNormalize`` did)."""

    obs_mode = "raw"

    def __init__(self, policy, *, algo: str, n_stack: int, mean, var, clip: float, epsilon: float):
        self.policy = policy
        self.name = algo
        self.n_stack = int(n_stack)
        self.mean, self.var = np.asarray(mean), np.asarray(var)
        self.clip, self.epsilon = float(clip), float(epsilon)

    @classmethod
    def from_checkpoint(cls, path: str | Path, name: str | None = None) -> RLIsolator:
        """Rebuild the policy of a checkpoint saved by :func:`train_rl`."""
        path = Path(path)
        data = read_checkpoint(path, RL_FORMAT, "RL")
        if not isinstance(data.get("n_stack"), int) or data["n_stack"] < 1:
            raise ValueError(
                f"{path}: checkpoint field 'n_stack'={data.get('n_stack')!r} must "
                "be an integer >= 1"
            )
        n_stack = int(data["n_stack"])
        env = VecFrameStack(SB3VecEnv(8), n_stack=n_stack)  # 8 x 128 steps = one PPO batch
        model = _build(data["algo"], env, seed=0)
        try:
            model.policy.load_state_dict(data["state_dict"])
        except RuntimeError as err:
            raise ValueError(f"{path}: checkpoint does not match its policy ({err})") from None
        isolator = cls(
            model.policy,
            algo=data["algo"],
            n_stack=n_stack,
            mean=data["mean"].numpy(),
            var=data["var"].numpy(),
            clip=data["clip"],
            epsilon=data["epsilon"],
        )
        isolator.name = name or data["algo"]
        return isolator

    def reset(self, n_envs: int, seed: int | None = None) -> None:
        self.n = int(n_envs)
        self._stack = np.zeros((self.n, 6 * self.n_stack), dtype=np.float32)
        self._fresh = np.ones(self.n, dtype=bool)

    def act(self, obs: np.ndarray, done: np.ndarray) -> np.ndarray:
        restart = np.asarray(done, dtype=bool) | self._fresh
        self._fresh[:] = False
        self._stack[:, :-6] = self._stack[:, 6:]
        self._stack[restart] = 0.0
        self._stack[:, -6:] = obs
        x = np.clip(
            (self._stack - self.mean) / np.sqrt(self.var + self.epsilon), -self.clip, self.clip
        ).astype(np.float32)
        actions, _ = self.policy.predict(x, deterministic=True)
        return np.asarray(actions, dtype=np.int64)
