"""Training settings of the RL agents (:class:`RLSettings`, one home for their defaults,
recorded on the model card and in TensorBoard) and each algorithm's own, the hyperparameters
of the shipped agents with the measurements that chose them (:data:`ALGO_SETTINGS`)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any

from fdigym.agents.rl.env import OBSERVATIONS, GLRObservations, SB3VecEnv
from fdigym.agents.train import ClassifierSettings
from fdigym.checks import numeric_fields
from fdigym.envs.config import BayesRisk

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
