"""Any model saved by stable-baselines3 or sb3-contrib (PPO, A2C, DQN, MaskablePPO,
RecurrentPPO) that was trained on a fdigym env, as a batch-first isolator
(:class:`SB3Isolator`; ``fdigym bench --model model.zip``).

The env configuration the model was trained on comes from a sidecar beside the zip,
``<model>.fdigym.json`` (``{"env_id": ..., "env_kwargs": {...}}``, :func:`write_sidecar`),
or, without one, from the observation space stored in the zip where exactly one observation
mode of ``fdigym/GE21-v0`` has it. The zip's spaces are read from its ``data`` JSON before
anything in it is unpickled, and must be those of that configuration: a model of another env
is refused with what it was trained on. Loading the model itself unpickles objects of the zip
(as ``Algorithm.load`` does): load only models you trust.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from fdigym.agents.common import torch_threads
from fdigym.cache import file_digest
from fdigym.envs.config import EnvConfig
from fdigym.envs.spaces import observation_space
from fdigym.isolation import Family

#: The env ids a model may have been trained on (their spaces are those of ``EnvConfig``).
ENV_IDS = ("fdigym/GE21-v0", "fdigym/GE21Paper-v0")
#: Observation modes tried when a zip has no sidecar.
OBS_MODES = ("raw", "gpv", "both", "innovations")
SIDECAR_SUFFIX = ".fdigym.json"


def sidecar_path(model_path: str | Path) -> Path:
    """Where the env configuration of the model at ``model_path`` is kept."""
    path = Path(model_path)
    return path.with_name(path.name.removesuffix(".zip") + SIDECAR_SUFFIX)


def write_sidecar(
    model_path: str | Path, env_id: str = "fdigym/GE21-v0", **env_kwargs: Any
) -> Path:
    """Record the env configuration a model saved at ``model_path`` was trained on (the
    ``gym.make`` id and kwargs), for :class:`SB3Isolator`; the sidecar's path."""
    if env_id not in ENV_IDS:
        raise ValueError(f"env_id {env_id!r} is not one of {list(ENV_IDS)}")
    EnvConfig.from_kwargs(**env_kwargs)  # refuses bad kwargs here, not at load
    path = sidecar_path(model_path)
    path.write_text(json.dumps({"env_id": env_id, "env_kwargs": env_kwargs}, indent=1))
    return path


def _zip_data(path: Path) -> dict:
    """The ``data`` JSON of an SB3 zip, read without unpickling anything."""
    try:
        with zipfile.ZipFile(path) as archive:
            return json.loads(archive.read("data"))
    except (zipfile.BadZipFile, KeyError, ValueError, OSError) as err:
        raise ValueError(f"{path}: not a model saved by stable-baselines3 ({err})") from None


def algorithm_of(data: dict) -> type:
    """The SB3 or sb3-contrib class that saved ``data`` (its policy's module, and PPO's
    clipping against A2C)."""
    from sb3_contrib import MaskablePPO, RecurrentPPO
    from stable_baselines3 import A2C, DQN, PPO

    module = str((data.get("policy_class") or {}).get("__module__", ""))
    if module.startswith("sb3_contrib.common.recurrent"):
        return RecurrentPPO
    if module.startswith("sb3_contrib.common.maskable"):
        return MaskablePPO
    if module.startswith("stable_baselines3.dqn"):
        return DQN
    if module.startswith("stable_baselines3.common.policies"):
        return PPO if "clip_range" in data else A2C
    raise ValueError(
        f"policy module {module!r}: not one of PPO, A2C, DQN, MaskablePPO, RecurrentPPO"
    )


def _spaces(data: dict) -> tuple[str, list[int], str]:
    """The zip's observation type and shape and its action space, as stored."""
    obs, action = data.get("observation_space") or {}, data.get("action_space") or {}
    shape = obs.get("_shape") or []
    return (
        str(obs.get(":type:", "")),
        [int(k) for k in (json.loads(shape) if isinstance(shape, str) else shape)],
        f"{action.get(':type:', '')} n={action.get('n')}",
    )


def _config_of(path: Path, data: dict) -> tuple[str, dict]:
    """The env id and kwargs the model was trained on (module docstring)."""
    side = sidecar_path(path)
    if side.is_file():
        found = json.loads(side.read_text())
        return found.get("env_id", ENV_IDS[0]), dict(found.get("env_kwargs") or {})
    kind, shape, action = _spaces(data)
    matches = [
        {"obs_mode": mode, "observe_operating_point": op}
        for mode in OBS_MODES
        for op in (False, True)
        if list(observation_space(mode, op).shape) == shape
    ]
    if len(matches) != 1:
        raise ValueError(
            f"{path}: no {side.name} beside it, and its observation space ({kind} {shape}) "
            f"{'fits several' if matches else 'fits no'} fdigym observation mode; write the "
            "sidecar with fdigym.agents.rl.write_sidecar(path, env_id, **env_kwargs)"
        )
    return ENV_IDS[0], matches[0]


def _check_spaces(path: Path, data: dict, env_id: str, env_kwargs: dict) -> None:
    """``ValueError`` naming both when the zip's spaces are not the env configuration's."""
    kind, shape, action = _spaces(data)
    config = EnvConfig.from_kwargs(**env_kwargs)
    expected = list(observation_space(config.obs_mode, config.observe_operating_point).shape)
    if (
        not kind.endswith("Box'>")
        or shape != expected
        or "Discrete" not in action
        or not action.endswith(" n=7")
    ):
        raise ValueError(
            f"{path}: trained on observations {kind} {shape} and actions {action}, not on "
            f"{env_id} with {env_kwargs} (observations Box {expected}, actions Discrete n=7)"
        )


class SB3Isolator:
    """A stable-baselines3 or sb3-contrib model as a batch-first isolator: each row's
    observation goes to ``model.predict`` (deterministic; recurrent state kept per row and
    restarted with its episode), on ``threads`` torch threads."""

    family = Family.RL

    def __init__(
        self,
        model: Any,
        *,
        name: str,
        env_kwargs: dict,
        threads: int = 1,
        checkpoint: Path | None = None,
    ):
        if int(threads) < 1:
            raise ValueError(f"threads={threads!r} must be >= 1")
        self.model, self.name, self.threads = model, name, int(threads)
        config = EnvConfig.from_kwargs(**env_kwargs)
        self.obs_mode = config.obs_mode
        self.observe_operating_point = config.observe_operating_point
        self.recurrent = hasattr(model.policy, "lstm_actor")
        self.checkpoint = checkpoint

    @classmethod
    def from_zip(
        cls, path: str | Path, name: str | None = None, env_kwargs: dict | None = None
    ) -> SB3Isolator:
        """The model saved at ``path`` (a zip of ``Algorithm.save``), checked against the env
        configuration it was trained on (module docstring); ``env_kwargs`` (the watched
        suite's) are not needed: the observations the model reads are its training ones."""
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"{path}: no such model file")
        data = _zip_data(path)
        algorithm = algorithm_of(data)
        env_id, trained = _config_of(path, data)
        _check_spaces(path, data, env_id, trained)
        model = algorithm.load(path, device="cpu")
        observations = {
            k: trained[k] for k in ("obs_mode", "observe_operating_point") if k in trained
        }
        return cls(model, name=name or path.stem, env_kwargs=observations, checkpoint=path)

    def model_card(self) -> dict:
        """Parameters and the zip's digest (:func:`fdigym.isolation.describe`)."""
        card: dict = {"parameters": sum(p.numel() for p in self.model.policy.parameters())}
        if self.checkpoint is not None:
            card["weights"] = file_digest(self.checkpoint)
        return card

    def reset(self, n_envs: int, seed: int | None = None) -> None:
        self.n = int(n_envs)
        self._state = None
        self._fresh = np.ones(self.n, dtype=bool)

    def act(self, obs: np.ndarray, done: np.ndarray) -> np.ndarray:
        starts = np.asarray(done, dtype=bool) | self._fresh
        self._fresh[:] = False
        with torch_threads(self.threads):
            if self.recurrent:
                actions, self._state = self.model.predict(
                    np.asarray(obs, dtype=np.float32),
                    state=self._state,
                    episode_start=starts,
                    deterministic=True,
                )
            else:
                actions, _ = self.model.predict(
                    np.asarray(obs, dtype=np.float32), deterministic=True
                )
        return np.asarray(actions, dtype=np.int64).reshape(self.n)
