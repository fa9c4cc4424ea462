"""Reinforcement-learning isolators with stable-baselines3 and sb3-contrib on
``fdigym/GE21-v0``: their settings, training of MaskablePPO (warm-started by behaviour
cloning of a classifier, or from scratch) and DQN on the Bayes-risk reward, and the trained
policy as a batch-first isolator.

What the agents see and optimise (one readable path, as CleanRL's scripts):

* observations (:attr:`RLSettings.observations`): ``glr`` (the shipped agents), the
  statistics of the GLR test at a decision's sample and those that persisted since the
  previous decision (:class:`~fdigym.agents.rl.env.GLRObservations`), read by a frozen copy
  of the ``mlp-glr`` classifier into its log-odds
  (:class:`~fdigym.agents.rl.policies.PosteriorExtractor`), declarations allowed only where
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
  stopping rule applied to every sample of watched episodes), then fine-tunes on the reward;
  or, from scratch (``ppo-scratch``), a policy that starts watching
  (:attr:`RLSettings.declare_prior`) and declarations held to the false-alarm specification
  (:attr:`RLSettings.false_alarm_calibration`);
* the entries' settings: ``hyperparams.yml``, in the style of RL Zoo's files
  (:func:`~fdigym.agents.rl.settings.load_hyperparams`).

One module per piece, as stable-baselines3 has one package per algorithm: the settings
(:mod:`~fdigym.agents.rl.settings`), the env adapter (:mod:`~fdigym.agents.rl.env`), the
episodes and the cloning data (:mod:`~fdigym.agents.rl.data`), the policies' pieces
(:mod:`~fdigym.agents.rl.policies`), each algorithm's model (:mod:`~fdigym.agents.rl.ppo`,
:mod:`~fdigym.agents.rl.dqn`, built by :mod:`~fdigym.agents.rl.models`), training
(:mod:`~fdigym.agents.rl.train`) and the deployed isolator (:mod:`~fdigym.agents.rl.isolator`).
The multi-fault track's agent ``ppo-sets`` is three more modules: its recorded episodes and
their replay env (:mod:`~fdigym.agents.rl.set_replay`), its settings, decision rule and
isolator (:mod:`~fdigym.agents.rl.set_agent`) and its training
(:mod:`~fdigym.agents.rl.set_training`).
Checkpoints hold the policy's ``state_dict`` and the training settings, loaded with
``torch.load(..., weights_only=True)``; SB3's own zip is not used because loading it can run
code (a model saved by SB3 itself, trained by a user, loads as
:class:`~fdigym.agents.rl.sb3_zip.SB3Isolator`).
"""

from fdigym.agents.rl.env import OBSERVATIONS, GLRObservations, SB3VecEnv
from fdigym.agents.rl.isolator import RLIsolator
from fdigym.agents.rl.sb3_zip import SB3Isolator, write_sidecar
from fdigym.agents.rl.settings import ALGORITHMS, RL_FORMAT, RLSettings
from fdigym.agents.rl.train import train_rl

__all__ = [
    "ALGORITHMS",
    "OBSERVATIONS",
    "RL_FORMAT",
    "GLRObservations",
    "RLIsolator",
    "RLSettings",
    "SB3Isolator",
    "SB3VecEnv",
    "train_rl",
    "write_sidecar",
]
