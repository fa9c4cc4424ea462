"""Reinforcement-learning isolators with stable-baselines3 and sb3-contrib on
``fdigym/GE21-v0``: their settings, training of MaskablePPO (warm-started by behaviour
cloning of a classifier) and DQN on the Bayes-risk reward, and the trained policy as a
batch-first isolator.

What the agents see and optimise (one readable path, as CleanRL's scripts):

* observations (:attr:`RLSettings.observations`): ``glr`` (the shipped agents), the
  statistics of the GLR test at a decision's sample and those that persisted since the
  previous decision (:class:`~fdigym.agents.rl_env.GLRObservations`), read by a frozen copy
  of the ``mlp-glr`` classifier into its log-odds
  (:class:`~fdigym.agents.rl_policies.PosteriorExtractor`), declarations allowed only where
  those pass ``mlp-glr``'s calibrated threshold with the leading component ahead of its best
  rival by :attr:`RLSettings.shield_margin` (the shield): the agent learns when to stop
  and what to declare from the classifier's evidence; or ``innovations``, the env's mode
  (whitened innovations of the scheduled Kalman filter and their multi-scale statistics,
  z-scores by construction: no running normalization, which set its scale by dead and stuck
  faults and normalized the small-fault signatures away), through ``asinh`` in the policy
  (linear over the fault-free range, logarithmic beyond);
* reward: the env's ``bayes_risk`` option, undiscounted (``gamma = 1``): the return of an
  episode is minus the risk of the agent's stopping rule;
* decisions every :attr:`RLSettings.action_repeat` samples (the persistence of the
  classifiers' stopping rule), none during the start-up reference (MaskablePPO's masks; a
  declaration there, or one the shield refuses, is taken as watching, for DQN too);
* episodes: ``standard/train`` seeds and options only, engine ages drawn over [0, 1], mixed
  with fault-free engines over the whole envelope, fed to the rows in turn; a curriculum from
  large to small faults (the first :attr:`RLSettings.curriculum_fraction` of the steps sees
  faults of size at least :attr:`RLSettings.curriculum_magnitude` only);
* PPO's warm start: the policy first imitates a shipped classifier's declarations (its
  stopping rule applied to every sample of watched episodes), then fine-tunes on the reward.

The env adapter is :mod:`fdigym.agents.rl_env`, the episodes and the cloning
:mod:`fdigym.agents.rl_data`, the policies' pieces :mod:`fdigym.agents.rl_policies`.
Checkpoints hold the policy's ``state_dict`` and the training settings, loaded with
``torch.load(..., weights_only=True)``; SB3's own zip is not used because loading it can run
code.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv, VecMonitor

from fdigym import __version__
from fdigym.agents.common import (
    check_family,
    read_checkpoint,
    torch_threads,
    write_checkpoint,
)
from fdigym.agents.datasets import training_episodes
from fdigym.agents.rl_data import (
    behaviour_cloning,
    constant_features,
    curriculum_episodes,
    teacher_decisions,
    training_mix,
)
from fdigym.agents.rl_env import OBSERVATIONS, GLRObservations, SB3VecEnv
from fdigym.agents.rl_policies import AsinhExtractor, PosteriorExtractor, loss_dqn_policy
from fdigym.agents.train import ClassifierSettings
from fdigym.checks import numeric_fields
from fdigym.envs.config import BayesRisk, EnvConfig
from fdigym.isolation import FIRST_DECLARATION, KEEP_WATCHING
from fdigym.splits import SEED_RANGES

RL_FORMAT = "fdigym.rl/2"
ALGORITHMS = ("ppo", "dqn")
#: First seed index (in ``standard/train``) of the agents' validation episodes.
VALIDATION_FIRST = 100_000


@dataclass(frozen=True)
class RLSettings:
    """Training settings of an RL agent: one home for their defaults, recorded on the model
    card and in TensorBoard (``for_algo`` gives each algorithm's own)."""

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
        numeric_fields(self)
        if self.algo not in ALGORITHMS:
            raise ValueError(f"algo={self.algo!r} is not one of {list(ALGORITHMS)}")
        if self.observations not in OBSERVATIONS:
            raise ValueError(
                f"observations={self.observations!r} is not one of {list(OBSERVATIONS)}"
            )
        if self.observations == "glr" and not self.warm_start:
            raise ValueError("observations='glr' needs warm_start: the GLR classifier it reads")
        if self.shield and self.observations != "glr":
            raise ValueError("shield=True needs observations='glr' (the teacher's evidence)")
        for name in ("shield_margin", "shield_margin_off_envelope"):
            value = getattr(self, name)
            if not (value is None and name == "shield_margin_off_envelope") and not value >= 0:
                raise ValueError(f"{name}={value!r} must be a number >= 0")
        for name in ("timesteps", "num_envs", "action_repeat", "episodes", "threads"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name}={getattr(self, name)!r} must be >= 1")
        if not 0.0 <= self.curriculum_fraction < 1.0:
            raise ValueError(f"curriculum_fraction={self.curriculum_fraction!r}: use [0, 1)")
        if VALIDATION_FIRST < self.episodes:
            raise ValueError(
                f"episodes={self.episodes} would reach the validation seeds at "
                f"{VALIDATION_FIRST}: use fewer"
            )
        BayesRisk.from_kwargs(self.bayes_risk)

    @classmethod
    def for_algo(cls, algo: str, **overrides: Any) -> RLSettings:
        """The settings of ``algo``'s shipped agent, with ``overrides`` (None: keep)."""
        if algo not in ALGORITHMS:
            raise ValueError(f"algorithm {algo!r} is not one of {list(ALGORITHMS)}")
        base = cls(algo=algo, **ALGO_SETTINGS[algo])
        return replace(base, **{k: v for k, v in overrides.items() if v is not None})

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

    def make_observations(self, env_kwargs: dict | None = None) -> GLRObservations | None:
        """The agent's observations of the env configuration ``env_kwargs`` (training's by
        default) where it computes them itself (``glr``); ``None`` where the env does."""
        if self.observations != "glr":
            return None
        return GLRObservations(self.env_kwargs if env_kwargs is None else env_kwargs)

    def training_env(self, num_envs: int, **kwargs: Any) -> SB3VecEnv:
        """The SB3 env of training with ``num_envs`` rows (``kwargs``: the adapter's)."""
        return SB3VecEnv(
            num_envs, observations=self.make_observations(), **kwargs, **self.env_kwargs
        )


#: The shipped agents' shield margin: the isolation odds of the classifiers' stopping rule
#: (ln 100, their teacher's). On 700 shift-like development episodes (open loop, twice the
#: noise, OP 1-3, standard/train seeds 1,900,000 up) the shipped agents of margin 0 declared in
#: 2 (ppo) and 8 (dqn) of the 100 fault-free ones, and at ln 100 (same policies) in none;
#: ln 10 and 3.4 left ppo's 2. Tried and not kept: glr-bank's rule instead (the leader's
#: persisted GLR statistic 2 ln 100 above every rival's): PPO retrained behind it reached
#: standard/test 0.985 (score 0.896) but shift 0.881 with 5 of 171 fault-free false alarms.
ISOLATION_MARGIN = ClassifierSettings().margin
#: Each algorithm's own settings (the shipped agents'): both read ``mlp-glr``'s log-odds
#: behind its shield. DQN learns from scratch, without imitation (``_train`` clones for PPO
#: only), and bootstraps from a target network updated every 10k transitions (on the
#: innovations it reached validation balanced accuracy 0.674 in 3 M decisions, on the
#: log-odds 0.957); 1.5 M decisions behind the margin (validation 0.971, 410 s) did as well as
#: 3 M (0.970, 774 s: over the 10 minutes of a shipped model's budget). PPO's shield asks the
#: margin only outside its teacher's envelope (validation 0.976 against 0.971 behind it
#: everywhere); DQN's everywhere (0.970 against 0.957 at margin 0). PPO fine-tunes its cloned
#: policy with a small step (3e-5, KL target 0.01): at 1e-4 and no critic warm-up (innovations,
#: cloned from ``mlp-innov``) its validation balanced accuracy fell from 0.981 to 0.929 in 600k
#: decisions.
ALGO_SETTINGS: dict[str, dict[str, Any]] = {
    "ppo": {
        "observations": "glr",
        "warm_start": "mlp-glr",
        "shield": True,
        "shield_margin": 0.0,
        "shield_margin_off_envelope": ISOLATION_MARGIN,
    },
    "dqn": {
        "observations": "glr",
        "warm_start": "mlp-glr",
        "shield": True,
        "shield_margin": ISOLATION_MARGIN,
        "critic_warm_up": 0,
        "timesteps": 1_500_000,
        "learning_rate": 1e-4,
        "buffer_size": 1_000_000,
        "learning_starts": 50_000,
    },
}


def _build(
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
    if c.algo == "ppo":
        from sb3_contrib import MaskablePPO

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
    else:
        from stable_baselines3 import DQN

        policy_kwargs["net_arch"] = [c.hidden, c.hidden]
        model = DQN(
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
    if c.observations == "glr" and teacher_weights:
        for module in model.policy.modules():
            if isinstance(module, PosteriorExtractor):
                module.load_teacher(c.warm_start, teachers)
    return model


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
        from fdigym.agents.train import validation_metrics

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
    c = settings if settings is not None else RLSettings.for_algo(algo)
    if c.algo != algo:
        c = replace(c, algo=algo)
    folder = None if teachers is None else Path(teachers)
    with torch_threads(c.threads):
        return _train(c, Path(out), progress=progress, command=command, teachers=folder)


def _train(
    c: RLSettings, out: Path, *, progress: bool, command: str, teachers: Path | None
) -> dict:
    from fdigym.agents.classifiers import CHECKPOINT_FORMAT
    from fdigym.agents.pretrained import checkpoint
    from fdigym.agents.train import CALIBRATION_SEED, validation_metrics, write_model_card

    out.parent.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    full = training_mix(c.episodes, c.fault_free_episodes, c)
    first = curriculum_episodes(full, c.curriculum_magnitude) if c.curriculum_fraction else full
    base = c.training_env(c.num_envs, action_repeat=c.action_repeat, episodes=first)
    constant = constant_features(full, c) if c.observations == "innovations" else ()
    model = _build(
        c,
        VecMonitor(base),
        str(Path("runs/tensorboard") / out.stem),
        constant=constant,
        teachers=teachers,
    )
    base.shield = shield_of(model.policy, c)
    card: dict[str, Any] = {"constant_features": list(constant)}
    if c.warm_start:
        path = checkpoint(c.warm_start, teachers)
        digest = read_checkpoint(path, CHECKPOINT_FORMAT, "classifier")["sha256"]
        card["teacher_checkpoint"] = {"path": str(path), "sha256": digest}
    if c.algo == "ppo" and c.warm_start:
        card["behaviour_cloning"] = _clone(model, c, progress, teachers)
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
    train0 = SEED_RANGES["standard/train"][0]
    card.update(
        {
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
            "curve_seeds": [curve_episodes[0][0], curve_episodes[0][-1]],
            "validation": validation_metrics(
                RLIsolator(model.policy, c, name=c.algo),
                val_options,
                seed=val_seeds,
                risk=BayesRisk(**c.bayes_risk),
            ),
            "learning_curve": curve.points,
        }
    )
    _save(out, c, model, card)
    write_model_card(out.with_suffix(".md"), card)
    return card


def _clone(model: Any, c: RLSettings, progress: bool, teachers: Path | None) -> dict:
    """PPO's warm start: the policy imitates the shipped classifier ``c.warm_start`` (from
    the folder ``teachers``); what the card records of it."""
    from fdigym.agents.pretrained import load

    started = time.perf_counter()
    x, y = teacher_decisions(load(c.warm_start, folder=teachers), c, progress=progress)
    return {
        "teacher": c.warm_start,
        "samples": int(len(y)),
        "declaring_share": round(float(np.mean(y >= FIRST_DECLARATION)), 4),
        "final_loss": round(behaviour_cloning(model, x, y, c), 4),
        "seconds": round(time.perf_counter() - started, 1),
    }


def _learn(model: Any, c: RLSettings, curve: LearningCurve, progress: bool) -> None:
    """The reward phase: PPO's critic warm-up, then ``c.timesteps`` decisions; the policy of
    least validation risk along the curve is kept."""
    warm_up = c.algo == "ppo" and c.critic_warm_up > 0
    if warm_up:
        _warm_up_critic(model, c.critic_warm_up, curve, progress)
    model.learn(
        total_timesteps=c.timesteps,
        progress_bar=progress,
        callback=curve,
        reset_num_timesteps=not warm_up,
    )
    curve.points.append(curve.measure(model.num_timesteps))
    model.policy.load_state_dict(curve.best_state)


def _warm_up_critic(model: Any, decisions: int, callback: BaseCallback, progress: bool) -> None:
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


def posterior_extractor(policy: Any) -> PosteriorExtractor:
    """The teacher's extractor inside a ``glr`` agent's policy (PPO's or DQN's)."""
    return next(m for m in policy.modules() if isinstance(m, PosteriorExtractor))


def shield_of(
    policy: Any, settings: RLSettings, env_kwargs: dict | None = None
) -> Callable[[np.ndarray], np.ndarray] | None:
    """Where the agent of ``settings`` may declare on the env configuration ``env_kwargs``
    (training's by default), as a function of its observations (its extractor's
    :meth:`~fdigym.agents.rl_policies.PosteriorExtractor.confident`, with
    :attr:`RLSettings.shield_margin` inside the teacher's training envelope and
    :attr:`RLSettings.shield_margin_off_envelope` outside it), or ``None`` without a shield."""
    if not settings.shield:
        return None
    extractor = posterior_extractor(policy)
    inside, outside = settings.shield_margin, settings.shield_margin_off_envelope
    if outside is None or outside == inside:
        return partial(extractor.confident, margin=inside)
    watched = settings.env_kwargs if env_kwargs is None else env_kwargs
    if EnvConfig.from_kwargs(**watched).loop != EnvConfig.from_kwargs(**settings.env_kwargs).loop:
        return partial(extractor.confident, margin=outside)

    def shield(observations: np.ndarray) -> np.ndarray:
        trained = extractor.trained_operating_points(observations)
        return extractor.confident(observations, margin=np.where(trained, inside, outside))

    return shield


class RLIsolator:
    """A trained SB3 policy as a batch-first isolator: it reads the observations it was
    trained on (the env's ``innovations``, or ``glr`` observations it computes from the raw
    readings and operating point for the env configuration ``env_kwargs``), decides every
    ``action_repeat`` samples of a row's episode once the start-up reference is learned (as in
    training) and watches in between; inference on ``threads`` torch threads.

    With ``without_policy`` (a shielded agent only), the policy is not asked: the teacher's
    leading component is declared wherever the shield passes. It is the agent's ablation,
    what its shield and teacher achieve without reinforcement learning."""

    def __init__(
        self,
        policy: Any,
        settings: RLSettings,
        *,
        name: str,
        threads: int = 1,
        env_kwargs: dict | None = None,
        without_policy: bool = False,
    ):
        if int(threads) < 1:
            raise ValueError(f"threads={threads!r} must be >= 1")
        if without_policy and not settings.shield:
            raise ValueError("without_policy needs a shielded agent (its shield decides when)")
        self.policy, self.settings, self.name = policy, settings, name
        self.without_policy = bool(without_policy)
        self.threads = int(threads)
        self.action_repeat = int(settings.action_repeat)
        self.observations = settings.make_observations(dict(env_kwargs or {}))
        self.obs_mode = "innovations" if self.observations is None else "raw"
        self.observe_operating_point = self.observations is not None
        self.shield = shield_of(policy, settings, env_kwargs)

    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path,
        name: str | None = None,
        env_kwargs: dict | None = None,
        without_policy: bool = False,
    ) -> RLIsolator:
        """Rebuild the policy of a checkpoint saved by :func:`train_rl`, for the env
        configuration ``env_kwargs`` (``without_policy``: its ablation)."""
        path = Path(path)
        data = read_checkpoint(path, RL_FORMAT, "RL")
        try:
            raw = dict(data["settings"])
            raw["deterioration"] = tuple(raw["deterioration"])
            settings = RLSettings(**raw)
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"{path}: checkpoint field 'settings' is not valid ({err})") from None
        check_family(path, name, settings.algo)
        model = _build(settings, settings.training_env(1), teacher_weights=False)
        try:
            model.policy.load_state_dict(data["state_dict"])
        except RuntimeError as err:
            raise ValueError(f"{path}: checkpoint does not match its policy ({err})") from None
        return cls(
            model.policy,
            settings,
            name=name or settings.algo,
            env_kwargs=env_kwargs,
            without_policy=without_policy,
        )

    def reset(self, n_envs: int, seed: int | None = None) -> None:
        self.n = int(n_envs)
        self._since_ready = np.full(self.n, -1, dtype=np.int64)
        self._samples = np.zeros(self.n, dtype=np.int64)
        if self.observations is not None:
            self.observations.reset(self.n)

    def act(self, obs: np.ndarray, done: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs)
        done = np.asarray(done, dtype=bool)
        if self.observations is None:
            self._since_ready[done] = -1
            # The features are zero, but the power setting, until the reference is learned.
            ready = (self._since_ready >= 0) | np.any(obs[:, :-1] != 0, axis=1)
            self._since_ready = np.where(ready, self._since_ready + 1, -1)
            decide = ready & (self._since_ready % self.action_repeat == 0)
        else:
            # As in training: decisions every action_repeat samples from the episode's start.
            self._samples = np.where(done, 0, self._samples)
            self.observations.update(obs, done | (self._samples == 0))
            decide = self.observations.ready & (self._samples % self.action_repeat == 0)
            self._samples += 1
        actions = np.full(self.n, KEEP_WATCHING, dtype=np.int64)
        if decide.any():
            rows = np.flatnonzero(decide)
            seen = obs[rows] if self.observations is None else self.observations.observe(rows)
            with torch_threads(self.threads):
                if self.without_policy:
                    chosen = posterior_extractor(self.policy).leading_actions(seen)
                else:
                    chosen, _ = self.policy.predict(
                        np.asarray(seen, dtype=np.float32), deterministic=True
                    )
                if self.shield is not None:
                    chosen = np.where(self.shield(seen), chosen, KEEP_WATCHING)
            actions[rows] = chosen
        return actions

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """DQN's action values ``(n, 7)`` of the agent's observations (the expected returns)."""
        with torch_threads(self.threads), torch.no_grad():
            return self.policy.q_net(torch.as_tensor(obs, dtype=torch.float32)).numpy()
