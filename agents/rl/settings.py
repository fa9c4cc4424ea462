"""Training settings of the RL agents (:class:`RLSettings`, one home for their defaults,
recorded on the model card and in TensorBoard) and the hyperparameter files that set them per
entry, in the style of RL Baselines3 Zoo (:func:`load_hyperparams`): the shipped entries' in
``hyperparams.yml`` beside this module, with the measurements that chose them."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import yaml

from fdigym.agents.rl.env import (
    OBSERVATIONS,
    GLRObservations,
    SB3VecEnv,
    checked_declaration_rewards,
)
from fdigym.checks import Range, numeric_fields, real
from fdigym.envs.config import BayesRisk
from fdigym.envs.task import Task

RL_FORMAT = "fdigym.rl/2"
ALGORITHMS = ("ppo", "dqn")
#: The shipped entries' hyperparameters (``fdigym train rl --config`` takes a file like it).
HYPERPARAMS = Path(__file__).with_name("hyperparams.yml")
#: What an entry of a hyperparameter file names besides :class:`RLSettings` fields: the env
#: and policy it trains (the only ones the trainer builds), and RL Zoo's names of two fields.
ZOO_FIXED = {"env": "fdigym/GE21-v0", "policy": "MlpPolicy"}
ZOO_NAMES = {"n_envs": "num_envs", "n_timesteps": "timesteps"}
#: First seed index (in ``standard/train``) of the agents' validation episodes.
VALIDATION_FIRST = 100_000
#: What each bounded numeric setting may take (SB3's own meaning of each).
SETTING_RANGES = {
    "shield_margin": Range(0.0),
    "shield_margin_off_envelope": Range(0.0),
    "timesteps": Range(1),
    "num_envs": Range(1),
    "action_repeat": Range(1),
    "episodes": Range(1, VALIDATION_FIRST),
    "fault_free_episodes": Range(0),
    "bc_fault_free": Range(0),
    "curriculum_fraction": Range(0.0, 1.0),
    "curriculum_magnitude": Range(0.0, low_open=True),
    "bc_episodes": Range(0),
    "bc_epochs": Range(0),
    "critic_warm_up": Range(0),
    "declare_prior": Range(0.0, 1.0, low_open=True),
    "persistence": Range(1),
    "learning_rate": Range(0.0, 1.0, low_open=True),
    "gamma": Range(0.0, 1.0),
    "hidden": Range(1),
    "n_steps": Range(1),
    "batch_size": Range(1),
    "n_epochs": Range(1),
    "clip_range": Range(0.0, 1.0, low_open=True),
    "ent_coef": Range(0.0),
    "target_kl": Range(0.0, low_open=True),
    "buffer_size": Range(1),
    "learning_starts": Range(0),
    "gradient_steps": Range(1),
    "target_update_interval": Range(1),
    "n_step_returns": Range(1),
    "exploration_fraction": Range(0.0, 1.0),
    "exploration_final_eps": Range(0.0, 1.0),
    "threads": Range(1),
    "validation_episodes": Range(1),
    "curve_points": Range(1),
    "curve_episodes": Range(1),
}


@dataclass(frozen=True)
class RLSettings:
    """Training settings of an RL agent: one home for their defaults, recorded on the model
    card and in TensorBoard (``of_entry`` gives an entry's own)."""

    algo: str = "ppo"
    observations: str = "innovations"  # one of OBSERVATIONS
    # ``glr``: declarations only where the persisted evidence passes the teacher's calibrated
    # threshold (PosteriorExtractor.confident); without it the fine-tuned PPO false-alarmed in
    # 7 of nominal's 3000 engines (its teacher in 1) and in 4.1 % of shift's fault-free ones
    shield: bool = False
    # Log-odds by which the shield's persisted leader must beat its best rival: at 0 the
    # shipped agents false-alarmed on open-loop engines below OP 3 (outside training) where
    # their teacher, whose stopping rule asks ln 100, did not
    shield_margin: float = 0.0
    # The margin outside the teacher's training envelope (a loop other than training's, or
    # an operating point outside the teacher's trained range), None: ``shield_margin``.
    # Inside, a declaration on a smaller lead is one the Bayes risk was trained on; outside,
    # the teacher's evidence on an ambiguous lead is what open-loop wander reads as a fault
    shield_margin_off_envelope: float | None = None
    # Training protocol. None: a declaration ends the episode (the env's, and the board's).
    # (correct, wrong, false_alarm): a declaration earns these and the engine goes on
    # (SB3VecEnv's declaration_rewards), so that every decision's declaration is judged,
    # not one per episode. Deployed, the first declaration ends the episode.
    declaration_rewards: tuple[float, float, float] | None = None
    timesteps: int = 800_000  # decisions (each ``action_repeat`` engine samples)
    num_envs: int = 128
    action_repeat: int = 5
    seed: int = 0
    episodes: int = 50_000  # standard/train episodes fed in turn
    # Fault-free engines over the whole envelope (the classifiers' calibration seeds, OP 1-9,
    # ages 0-1) mixed in: without them the agent false-alarmed in 6 % of fault-free engines
    # below OP 3, which standard/train does not reach (46 of its 50 false alarms on nominal).
    fault_free_episodes: int = 5000
    bc_fault_free: int = 2000
    deterioration: tuple[float, float] = (0.0, 1.0)
    bayes_risk: dict = field(default_factory=lambda: asdict(BayesRisk()))
    curriculum_fraction: float = 0.25
    curriculum_magnitude: float = 0.02
    # PPO: the shipped classifier it first imitates; with ``glr`` observations (PPO and DQN)
    # the one whose log-odds the policy reads
    warm_start: str | None = "mlp-innov"
    bc_episodes: int = 8000
    bc_epochs: int = 8
    critic_warm_up: int = 100_000  # PPO: decisions that train the critic alone, actor frozen
    # PPO without a warm start: the initial policy's probability of declaring at a decision
    # (the action head's bias; None: SB3's uniform initial policy, which declares at 6 of 7
    # decisions, so that every episode ends in a false alarm at its first allowed decision
    # and watching one decision longer changes nothing the critic can see)
    declare_prior: float | None = None
    # Declarations need the policy's log-odds of its declaration against watching above the
    # level that fault-free engines of the watched configuration pass at the rate of the
    # task's false-alarm specification (never below 0, its own choice): the target every
    # entry is held to, for an agent without a shield
    false_alarm_calibration: bool = False
    # With false_alarm_calibration: decisions in a row that must rank the same declaration
    # first above the level (calibrated with it): a fault's evidence persists, a fault-free
    # engine's noise peaks do not, so the level can be lower
    persistence: int = 1
    learning_rate: float = 3e-5
    gamma: float = 1.0
    hidden: int = 256
    # PPO
    n_steps: int = 64
    batch_size: int = 2048
    n_epochs: int = 4
    clip_range: float = 0.1
    ent_coef: float = 0.0
    target_kl: float | None = 0.01
    # DQN
    buffer_size: int = 300_000
    learning_starts: int = 20_000
    gradient_steps: int = 2  # per vector step (num_envs transitions)
    target_update_interval: int = 10_000
    # One-step targets: 10-step returns of a behaviour policy that declares made watching
    # look as bad as declaring (measured: a false alarm in every validation episode).
    n_step_returns: int = 1
    exploration_fraction: float = 0.1
    # One random action per 200-decision episode: at 0.02 (4, 6 of 7 of them declarations)
    # few episodes lived to their fault's onset (validation balanced accuracy 0.18).
    exploration_final_eps: float = 0.005
    # torch threads of training and inference (more made small batches far slower on a
    # busy 2-core machine)
    threads: int = 1
    # Evaluation
    validation_episodes: int = 700
    curve_points: int = 8
    curve_episodes: int = 420

    def __post_init__(self) -> None:
        numeric_fields(self, SETTING_RANGES)
        if self.algo not in ALGORITHMS:
            raise ValueError(f"algo={self.algo!r} is not one of {list(ALGORITHMS)}")
        if self.observations not in OBSERVATIONS:
            raise ValueError(
                f"observations={self.observations!r} is not one of {list(OBSERVATIONS)}"
            )
        if self.observations == "glr" and not self.warm_start:
            raise ValueError("observations='glr' needs warm_start: the GLR classifier it reads")
        if self.declare_prior is not None and not (
            0.0 < self.declare_prior < 1.0 and self.algo == "ppo" and not self.warm_start
        ):
            raise ValueError(
                f"declare_prior={self.declare_prior!r}: a probability in (0, 1), for PPO "
                "without a warm start (a cloned policy has its own)"
            )
        if self.false_alarm_calibration and (self.shield or self.algo != "ppo"):
            raise ValueError(
                "false_alarm_calibration is for PPO without a shield (a shielded agent's "
                "shield is calibrated already)"
            )
        object.__setattr__(
            self, "declaration_rewards", checked_declaration_rewards(self.declaration_rewards)
        )
        if self.shield and self.observations != "glr":
            raise ValueError("shield=True needs observations='glr' (the teacher's evidence)")
        if self.persistence > 1 and not self.false_alarm_calibration:
            raise ValueError(
                f"persistence={self.persistence!r} is of the false-alarm calibration: set "
                "false_alarm_calibration too"
            )
        if self.curriculum_fraction == 1.0:
            raise ValueError("curriculum_fraction=1.0: use [0, 1) (some episodes unscaled)")
        ages = tuple(self.deterioration)
        if len(ages) != 2 or real("deterioration", ages[0], low=0.0, high=1.0) > real(
            "deterioration", ages[1], low=0.0, high=1.0
        ):
            raise ValueError(f"deterioration={ages!r}: (low, high) in [0, 1] with low <= high")
        BayesRisk.from_kwargs(self.bayes_risk)

    @classmethod
    def of_entry(cls, name: str, config: str | Path = HYPERPARAMS, **overrides: Any) -> RLSettings:
        """The settings of entry ``name`` of the hyperparameter file ``config`` (the shipped
        entries' by default), with ``overrides`` (None: keep)."""
        entries = load_hyperparams(config)
        if name not in entries:
            raise ValueError(f"{config}: no entry {name!r}; entries: {sorted(entries)}")
        return replace(entries[name], **{k: v for k, v in overrides.items() if v is not None})

    @property
    def family(self) -> str:
        """The family of an agent of these settings, the name it ships under: its algorithm,
        ``<algo>-scratch`` where it has no teacher (no warm start)."""
        return self.algo if self.warm_start else f"{self.algo}-scratch"

    @property
    def env_kwargs(self) -> dict:
        """The env kwargs of training (and of the checkpoint's policy spaces)."""
        if self.observations == "glr":
            return {
                "obs_mode": "raw",
                "observe_operating_point": True,
                "bayes_risk": dict(self.bayes_risk),
            }
        return {"obs_mode": "innovations", "bayes_risk": dict(self.bayes_risk)}

    def make_observations(self, task: Task | dict | None = None) -> GLRObservations | None:
        """The agent's observations of ``task``'s env configuration (training's by default)
        where it computes them itself (``glr``); ``None`` where the env does."""
        if self.observations != "glr":
            return None
        return GLRObservations(self.env_kwargs if task is None else task)

    def training_env(self, num_envs: int, **kwargs: Any) -> SB3VecEnv:
        """The SB3 env of training with ``num_envs`` rows (``kwargs``: the adapter's)."""
        return SB3VecEnv(
            num_envs,
            observations=self.make_observations(),
            declaration_rewards=self.declaration_rewards,
            **kwargs,
            **self.env_kwargs,
        )


def load_hyperparams(path: str | Path) -> dict[str, RLSettings]:
    """The entries of a hyperparameter file (YAML: entry name -> ``algo``, ``env``, ``policy``
    and :class:`RLSettings` fields, RL Zoo's ``n_envs`` and ``n_timesteps`` for ``num_envs``
    and ``timesteps``) as validated settings; ``ValueError`` naming the file, the entry, the
    key and what is allowed."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
        raise ValueError(f"{path}: not a readable hyperparameter file ({err})") from None
    if not isinstance(data, dict) or not data:
        raise ValueError(f"{path}: must map entry names to their hyperparameters")
    return {str(name): _entry_settings(path, str(name), given) for name, given in data.items()}


def _entry_settings(path: Path, name: str, given: object) -> RLSettings:
    where = f"{path}: entry {name!r}"
    if not isinstance(given, dict):
        raise ValueError(f"{where}: must be a mapping of hyperparameters, got {given!r}")
    allowed = {f.name for f in fields(RLSettings)} | set(ZOO_FIXED) | set(ZOO_NAMES)
    unknown = sorted(set(given) - allowed)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")
    for key, value in ZOO_FIXED.items():
        if given.get(key, value) != value:
            raise ValueError(f"{where}: {key}={given[key]!r}; the trainer builds {value!r} only")
    if "algo" not in given:
        raise ValueError(f"{where}: needs algo, one of {list(ALGORITHMS)}")
    settings = {ZOO_NAMES.get(k, k): v for k, v in given.items() if k not in ZOO_FIXED}
    for f in fields(RLSettings):  # YAML's 1.5e6 is a float: a whole one counts as an int
        value = settings.get(f.name)
        if f.type == "int" and isinstance(value, float) and value.is_integer():
            settings[f.name] = int(value)
    if isinstance(settings.get("deterioration"), list):
        settings["deterioration"] = tuple(settings["deterioration"])
    try:
        return RLSettings(**settings)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{where}: {err}") from None
