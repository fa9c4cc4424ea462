"""Any model saved by stable-baselines3 or sb3-contrib (PPO, A2C, DQN, MaskablePPO,
RecurrentPPO) that was trained on a fdigym env, as a batch-first isolator
(:class:`SB3Isolator`; ``fdigym bench --model model.zip``).

The env configuration the model was trained on comes from a sidecar beside the zip,
``<model>.fdigym.json`` (``{"env_id": ..., "env_kwargs": {...}}``, :func:`write_sidecar`),
or, without one, from the observation space stored in the zip where exactly one observation
mode of ``fdigym/GE21-v0`` has it. The zip's spaces are read from its ``data`` JSON and
must be those of that configuration: a model of another env is refused with what it was
trained on.

Nothing in the zip is unpickled. ``Algorithm.load`` would unpickle every ``:serialized:``
field of ``data`` (cloudpickle: a crafted field runs code); here each one is rebuilt through
SB3's own ``custom_objects`` from what the JSON shows (:func:`safe_objects`): the spaces from
the env configuration, the policy class and its keyword classes from a list of known
SB3 / sb3-contrib / torch classes, the training schedules and buffers (unused by an
isolator) as constants. A field that cannot be rebuilt so is refused by name. The weights
load through ``torch.load(weights_only=True)`` (SB3's own reader).
"""

from __future__ import annotations

import json
import re
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from fdigym.agents.common import TrainedIsolator, torch_threads
from fdigym.checks import shorten
from fdigym.envs.config import OBS_MODES, EnvConfig
from fdigym.envs.ge21 import COMPONENTS
from fdigym.envs.spaces import observation_space
from fdigym.envs.task import Task
from fdigym.isolation import Family

#: The env ids a model may have been trained on (their spaces are those of ``EnvConfig``).
ENV_IDS = ("fdigym/GE21-v0", "fdigym/GE21Paper-v0")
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
    Task(env_kwargs)  # refuses bad kwargs here, not at load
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


def read_sidecar(path: Path) -> tuple[str, dict]:
    """The env id and kwargs of a sidecar file: ``ValueError`` naming the file when it is not
    a JSON object of ``env_id`` (one of :data:`ENV_IDS`) and ``env_kwargs`` (an object)."""
    try:
        found = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise ValueError(f"{path}: not a JSON sidecar ({err})") from None
    if not isinstance(found, dict) or set(found) - {"env_id", "env_kwargs"}:
        raise ValueError(
            f"{path}: a sidecar is a JSON object of 'env_id' and 'env_kwargs', not "
            f"{shorten(repr(found), 200)}"
        )
    env_id, env_kwargs = found.get("env_id", ENV_IDS[0]), found.get("env_kwargs") or {}
    if env_id not in ENV_IDS:
        raise ValueError(
            f"{path}: env_id {shorten(repr(env_id), 200)} is not one of {list(ENV_IDS)}"
        )
    if not isinstance(env_kwargs, dict):
        raise ValueError(
            f"{path}: env_kwargs must be a JSON object, not {type(env_kwargs).__name__}"
        )
    return env_id, dict(env_kwargs)


def _config_of(path: Path, data: dict) -> tuple[str, Task]:
    """The env id and task the model was trained on (module docstring)."""
    side = sidecar_path(path)
    if side.is_file():
        env_id, env_kwargs = read_sidecar(side)
        try:
            return env_id, Task(env_kwargs)
        except ValueError as err:
            raise ValueError(f"{side}: {err}") from None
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
    return ENV_IDS[0], Task(matches[0])


def _check_spaces(path: Path, data: dict, env_id: str, trained: Task) -> None:
    """``ValueError`` naming both when the zip's spaces are not the env configuration's."""
    kind, shape, action = _spaces(data)
    config = trained.config
    expected = list(observation_space(config.obs_mode, config.observe_operating_point).shape)
    if (
        not kind.endswith("Box'>")
        or shape != expected
        or "Discrete" not in action
        or not action.endswith(" n=7")
    ):
        raise ValueError(
            f"{path}: trained on observations {kind} {shape} and actions {action}, not on "
            f"{env_id} with {trained.env_kwargs} (observations Box {expected}, actions "
            "Discrete n=7)"
        )


#: ``data`` fields only training reads, rebuilt as constants (an isolator never trains).
TRAINING_ONLY = {
    "lr_schedule": lambda _: 0.0,
    "learning_rate": 0.0,
    "clip_range": 0.0,
    "clip_range_vf": None,
    "exploration_schedule": None,
    "rollout_buffer_class": None,
    "replay_buffer_class": None,
    "train_freq": 1,
    "action_noise": None,
    "_last_obs": None,
    "_last_original_obs": None,
    "_last_episode_starts": None,
    "_last_lstm_states": None,
    "ep_info_buffer": None,
    "ep_success_buffer": None,
}
_CLASS_TEXT = re.compile(r"^<class '([A-Za-z_][\w.]*)'>$")


def _known_classes() -> dict[str, type]:
    """The classes a policy's keywords may name, by their qualified names: torch's
    activations and optimizers and SB3's feature extractors."""
    import torch
    from stable_baselines3.common import torch_layers

    found = {}
    for module, base in (
        (torch.nn.modules.activation, torch.nn.Module),
        (torch.optim, torch.optim.Optimizer),
        (torch_layers, torch_layers.BaseFeaturesExtractor),
    ):
        for value in vars(module).values():
            if isinstance(value, type) and issubclass(value, base):
                found[f"{value.__module__}.{value.__qualname__}"] = value
    return found


def _policy_class(path: Path, stored: dict, algorithm: type) -> type:
    """The policy class ``stored`` (the JSON view of a pickled class) describes, among the
    algorithm's own (``policy_aliases``)."""
    init = str(stored.get("__init__", ""))
    for candidate in dict.fromkeys(algorithm.policy_aliases.values()):
        if (
            stored.get("__module__") == candidate.__module__
            and init.startswith(f"<function {candidate.__init__.__qualname__} ")
            and stored.get("__doc__") == candidate.__doc__
        ):
            return candidate
    raise ValueError(
        f"{path}: field 'policy_class' ({stored.get('__module__')}, {shorten(init, 120)}) is "
        f"not one of {algorithm.__name__}'s policies "
        f"({', '.join(sorted(algorithm.policy_aliases))}); a custom policy class cannot be "
        "loaded without unpickling it"
    )


def _policy_kwargs(path: Path, stored: dict) -> dict:
    """The policy's keywords from their JSON view: JSON values as they are, classes by name
    from :func:`_known_classes`."""
    known, kwargs = _known_classes(), {}
    for key, value in stored.items():
        if key.startswith(":"):
            continue
        named = _CLASS_TEXT.match(value) if isinstance(value, str) else None
        if named is not None:
            if named.group(1) not in known:
                raise ValueError(
                    f"{path}: field 'policy_kwargs.{key}' names class {named.group(1)!r}, not "
                    "a torch activation, torch optimizer or SB3 feature extractor"
                )
            value = known[named.group(1)]
        kwargs[key] = value
    return kwargs


def safe_objects(path: Path, data: dict, algorithm: type, config: EnvConfig) -> dict:
    """SB3 ``custom_objects`` replacing every ``:serialized:`` field of the zip's ``data``
    (module docstring), so that ``Algorithm.load`` unpickles nothing; ``ValueError`` naming a
    field that cannot be rebuilt."""
    from gymnasium.spaces import Discrete

    objects: dict[str, Any] = {}
    for key, value in data.items():
        if not (isinstance(value, dict) and ":serialized:" in value):
            continue
        if key == "observation_space":
            objects[key] = observation_space(config.obs_mode, config.observe_operating_point)
        elif key == "action_space":
            objects[key] = Discrete(len(COMPONENTS) + 1)
        elif key == "policy_class":
            objects[key] = _policy_class(path, value, algorithm)
        elif key == "policy_kwargs":
            objects[key] = _policy_kwargs(path, value)
        elif key in TRAINING_ONLY:
            objects[key] = TRAINING_ONLY[key]
        else:
            raise ValueError(
                f"{path}: field {shorten(repr(key), 100)} of its data is a pickled "
                f"{shorten(str(value.get(':type:')), 100)}, which is not loaded (pickles run "
                f"code); the fields rebuilt without unpickling: observation_space, "
                f"action_space, policy_class, policy_kwargs, {', '.join(TRAINING_ONLY)}"
            )
    return objects


class SB3Isolator(TrainedIsolator):
    """A stable-baselines3 or sb3-contrib model as a batch-first isolator (a
    :class:`~fdigym.agents.common.TrainedIsolator` of the task it was trained on, whose
    observations it reads): each row's observation goes to ``model.predict`` (deterministic;
    recurrent state kept per row and restarted with its episode), on ``threads`` torch
    threads."""

    family = Family.RL

    def __init__(
        self,
        model: Any,
        *,
        name: str,
        task: Task | dict | None = None,
        threads: int = 1,
        checkpoint: Path | None = None,
    ):
        super().__init__(name=name, task=task, threads=threads, checkpoint=checkpoint)
        self.model = model
        self.obs_mode = self.task.config.obs_mode
        self.observe_operating_point = self.task.config.observe_operating_point
        self.recurrent = hasattr(model.policy, "lstm_actor")

    @classmethod
    def from_zip(
        cls, path: str | Path, name: str | None = None, task: Task | None = None
    ) -> SB3Isolator:
        """The model saved at ``path`` (a zip of ``Algorithm.save``), checked against the env
        configuration it was trained on (module docstring); ``task`` (the watched suite's)
        is not needed: the observations the model reads are its training ones."""
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"{path}: no such model file")
        data = _zip_data(path)
        algorithm = algorithm_of(data)
        env_id, trained = _config_of(path, data)
        _check_spaces(path, data, env_id, trained)
        objects = safe_objects(path, data, algorithm, trained.config)
        try:
            model = algorithm.load(path, device="cpu", custom_objects=objects)
        except (RuntimeError, ValueError, KeyError, TypeError, AttributeError) as err:
            # torch's size mismatch, a missing tensor, a keyword the policy does not take
            raise ValueError(
                f"{path}: its weights do not fit the {algorithm.__name__} policy it names "
                f"({shorten(str(err).splitlines()[0] if str(err) else type(err).__name__, 300)})"
            ) from None
        return cls(model, name=name or path.stem, task=trained, checkpoint=path)

    @property
    def network(self) -> Any:
        return self.model.policy

    def _start(self, n: int) -> None:
        self.n = n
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
