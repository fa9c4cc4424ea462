"""The small pretrained learned isolators shipped with fdigym, produced by its own training
command (``fdigym train pretrained``); each ``<name>.pt`` has a model card ``<name>.md`` with
the exact command, seed, training time and validation metrics."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from fdigym.agents.classifiers import LearnedIsolator, shipped_classifier
from fdigym.agents.common import (
    PRETRAINED_FOLDER,
    SHIPPED,
    SHIPPED_AGENTS,
    SHIPPED_CLASSIFIERS,
    read_checkpoint,
    shipped_checkpoint,
)
from fdigym.agents.features import GLR_FEATURES_STREAM
from fdigym.agents.multi_label import SetClassifier
from fdigym.agents.rl import RL_FORMAT, RLIsolator
from fdigym.agents.rl.set_agent import SetAgent
from fdigym.envs.task import Task

CLASSIFIERS = SHIPPED_CLASSIFIERS
Factory = TypeVar("Factory", bound=Callable)
AGENTS = SHIPPED_AGENTS
#: Replicas of the shipped models trained with other seeds (the shipped ones are seed 0), in
#: ``seeds/<name>-seed<k>.pt`` with their cards: the board's training-seed spread.
REPLICA_FOLDER = PRETRAINED_FOLDER / "seeds"
REPLICA_SEEDS = (1, 2)


def replica_name(name: str, seed: int) -> str:
    """The board name of shipped model ``name``'s replica of training seed ``seed``."""
    return f"{name}@seed{seed}"


def replicas() -> dict[str, tuple[str, int]]:
    """The shipped replicas present: board name -> (model name, training seed)."""
    return {
        replica_name(name, seed): (name, seed)
        for name in SHIPPED
        for seed in REPLICA_SEEDS
        if (REPLICA_FOLDER / f"{name}-seed{seed}.pt").is_file()
    }


def replica(name: str, seed: int, task: Task | None = None) -> LearnedIsolator | RLIsolator:
    """Shipped model ``name``'s replica trained with ``seed`` (see :data:`REPLICA_FOLDER`)."""
    path = REPLICA_FOLDER / f"{name}-seed{seed}.pt"
    if not path.is_file():
        raise ValueError(f"no replica {path}; replicas: {sorted(replicas())}")
    loader = LearnedIsolator if name in CLASSIFIERS else RLIsolator
    return loader.from_checkpoint(path, name=replica_name(name, seed), task=task)


def learning_curves(names: list[str]) -> dict[str, list[dict]]:
    """The training curves on the model cards of the shipped RL agents among ``names``."""
    curves = {}
    for name in names:
        if name in AGENTS and (PRETRAINED_FOLDER / f"{name}.pt").is_file():
            card = read_checkpoint(PRETRAINED_FOLDER / f"{name}.pt", RL_FORMAT, "RL")["info"]
            curves[name] = card.get("learning_curve", [])
    return curves


def load(
    name: str,
    task: Task | None = None,
    folder: str | Path | None = None,
    without_policy: bool = False,
) -> LearnedIsolator | RLIsolator:
    """The shipped isolator ``name`` (one of :data:`SHIPPED`) for ``task`` (the classifiers'
    streams design their filters for its env configuration), from ``folder``
    (see :func:`~fdigym.agents.common.shipped_checkpoint`); ``without_policy``: an RL agent's
    ablation (its shield and teacher, no policy)."""
    if name in CLASSIFIERS:
        return shipped_classifier(name, folder, task)
    return RLIsolator.from_checkpoint(
        shipped_checkpoint(name, folder),
        name=f"{name}-no-policy" if without_policy else name,
        task=task,
        without_policy=without_policy,
    )


def _reads(stream: str) -> Callable[[Factory], Factory]:
    """Declare that a factory's isolator reads the shared stream ``stream``
    (``shares_stream``: the harness runs such entries together)."""

    def declare(factory: Factory) -> Factory:
        factory.shares_stream = stream  # type: ignore[attr-defined]
        return factory

    return declare


def mlp_gpv(task: Task | None = None) -> LearnedIsolator:
    """Shipped ``mlp-gpv``."""
    return load("mlp-gpv", task)


def cnn_raw(task: Task | None = None) -> LearnedIsolator:
    """Shipped ``cnn-raw``."""
    return load("cnn-raw", task)


def tcn_both(task: Task | None = None) -> LearnedIsolator:
    """Shipped ``tcn-both``."""
    return load("tcn-both", task)


def mlp_innov(task: Task | None = None) -> LearnedIsolator:
    """Shipped ``mlp-innov``."""
    return load("mlp-innov", task)


def minirocket_raw(task: Task | None = None) -> LearnedIsolator:
    """Shipped ``minirocket-raw``."""
    return load("minirocket-raw", task)


@_reads(GLR_FEATURES_STREAM)
def mlp_glr(task: Task | None = None) -> LearnedIsolator:
    """Shipped ``mlp-glr``."""
    return load("mlp-glr", task)


@_reads(GLR_FEATURES_STREAM)
def ppo(task: Task | None = None) -> RLIsolator:
    """Shipped ``ppo``."""
    return load("ppo", task)


@_reads(GLR_FEATURES_STREAM)
def dqn(task: Task | None = None) -> RLIsolator:
    """Shipped ``dqn``."""
    return load("dqn", task)


def ppo_scratch(task: Task | None = None) -> RLIsolator:
    """Shipped ``ppo-scratch``: RL from scratch on the env's innovations (no teacher, no
    shield)."""
    return load("ppo-scratch", task)


@_reads(GLR_FEATURES_STREAM)
def ppo_no_policy(task: Task | None = None) -> RLIsolator:
    """``ppo``'s ablation: its shield declaring its teacher's leading component."""
    return load("ppo", task, without_policy=True)


@_reads(GLR_FEATURES_STREAM)
def dqn_no_policy(task: Task | None = None) -> RLIsolator:
    """``dqn``'s ablation: its shield declaring its teacher's leading component."""
    return load("dqn", task, without_policy=True)


def mlp_glr_sets(task: Task | None = None) -> SetClassifier:
    """Shipped ``mlp-glr-sets``, the multi-fault track's classifier."""
    return SetClassifier.from_checkpoint(shipped_checkpoint("mlp-glr-sets"), task)


def ppo_sets(task: Task | None = None) -> SetAgent:
    """Shipped ``ppo-sets``, the multi-fault track's RL agent (on shipped ``mlp-glr-sets``)."""
    return SetAgent.from_checkpoint(shipped_checkpoint("ppo-sets"), mlp_glr_sets(task), task=task)


def ppo_sets_no_policy(task: Task | None = None) -> SetAgent:
    """``ppo-sets``' ablation: its rule on its teacher's logits, no policy."""
    return SetAgent.from_checkpoint(
        shipped_checkpoint("ppo-sets"),
        mlp_glr_sets(task),
        task=task,
        without_policy=True,
    )
