"""Finding isolators by name: the built-ins, the ``fdigym.isolators`` entry-point group of
installed packages, or a ``module:Class`` string."""

from __future__ import annotations

import importlib
import inspect
import os
import sys
from functools import partial
from importlib.metadata import entry_points
from typing import Any

from fdigym.checks import shorten
from fdigym.envs.task import Task
from fdigym.isolation import Isolator

#: Built-in isolators: name -> "module:Class".
BUILTIN_ISOLATORS: dict[str, str] = {
    "gps-direction": "fdigym.baselines.gps:GPSDirection",
    "gps-subspace": "fdigym.baselines.gps:GPSSubspace",
    "gps-voting": "fdigym.baselines.gps:GPSVoting",
    "fica": "fdigym.baselines.kalman:FICA",
    "kalman-bank": "fdigym.baselines.kalman:KalmanBank",
    "kalman-bank-scheduled": "fdigym.baselines.kalman:ScheduledKalmanBank",
    "cusum-gpv": "fdigym.baselines.kalman:CusumGPV",
    "glr-bank": "fdigym.baselines.glr:GLRBank",
    "mlp-gpv": "fdigym.agents.pretrained:mlp_gpv",
    "cnn-raw": "fdigym.agents.pretrained:cnn_raw",
    "tcn-both": "fdigym.agents.pretrained:tcn_both",
    "mlp-innov": "fdigym.agents.pretrained:mlp_innov",
    "minirocket-raw": "fdigym.agents.pretrained:minirocket_raw",
    "mlp-glr": "fdigym.agents.pretrained:mlp_glr",
    "ppo": "fdigym.agents.pretrained:ppo",
    "dqn": "fdigym.agents.pretrained:dqn",
    "ppo-scratch": "fdigym.agents.pretrained:ppo_scratch",
    # Ablations: the agents' shield and teacher without their policy.
    "ppo-no-policy": "fdigym.agents.pretrained:ppo_no_policy",
    "dqn-no-policy": "fdigym.agents.pretrained:dqn_no_policy",
}
#: Built-in isolators of the multi-fault track that name sets (``fdigym/GE21Multi-v0``): the
#: track runs them beside every entry of :data:`BUILTIN_ISOLATORS` (through the adapter).
SET_ISOLATORS: dict[str, str] = {
    "gps-voting-sets": "fdigym.baselines.gps:GPSVotingSets",
    "glr-sets": "fdigym.baselines.glr_sets:GLRSetBank",
    "mlp-glr-sets": "fdigym.agents.pretrained:mlp_glr_sets",
    "ppo-sets": "fdigym.agents.pretrained:ppo_sets",
    "ppo-sets-no-policy": "fdigym.agents.pretrained:ppo_sets_no_policy",
}
ENTRY_POINT_GROUP = "fdigym.isolators"


def _load(target: str) -> Any:
    module, _, attr = target.partition(":")
    if not module or not attr:
        raise ValueError(
            f"isolator {target!r} must be a built-in name, an entry point or "
            f"'module:Class'; built-ins: {sorted(BUILTIN_ISOLATORS)}"
        )
    # Modules in the current directory are found, as ``python -m`` finds them.
    if os.getcwd() not in sys.path and "" not in sys.path:
        sys.path.append(os.getcwd())
    try:
        obj = importlib.import_module(module)
    except ImportError as err:
        raise ValueError(f"isolator {target!r}: cannot import {module!r} ({err})") from None
    except Exception as err:  # a plugin's module may raise anything while it is imported
        raise ValueError(
            f"isolator {target!r}: importing {module!r} raised {type(err).__name__}: "
            f"{shorten(str(err), 300)}"
        ) from None
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"isolator {target!r}: {module!r} has no {attr!r}")
        obj = getattr(obj, part)
    return obj


#: What marks a shipped model's replica of another training seed (``mlp-glr@seed1``).
REPLICA_MARK = "@seed"
#: Prefix of a spec naming a checkpoint written by ``fdigym train`` (``fdigym bench --model``).
CHECKPOINT_PREFIX = "checkpoint:"


def checkpoint_factory(path: str) -> Any:
    """A factory of the isolator saved in a checkpoint of ``fdigym train`` (a classifier or an
    RL agent, told apart by the checkpoint's format), named after the file."""
    from pathlib import Path

    import torch

    from fdigym.agents.classifiers import CHECKPOINT_FORMAT, LearnedIsolator
    from fdigym.agents.rl import RL_FORMAT, RLIsolator

    file = Path(path)
    if not file.is_file():
        raise ValueError(f"--model {path!r}: no such checkpoint file")
    if file.suffix == ".zip":  # saved by stable-baselines3 or sb3-contrib
        from fdigym.agents.rl import SB3Isolator

        return lambda task=None: SB3Isolator.from_zip(file, task=task)
    try:
        fmt = torch.load(file, map_location="cpu", weights_only=True).get("format")
    except Exception as err:  # the loaders below give the full reason
        fmt = f"unreadable ({type(err).__name__})"
    loaders = {
        CHECKPOINT_FORMAT: LearnedIsolator.from_checkpoint,
        RL_FORMAT: RLIsolator.from_checkpoint,
    }
    if fmt not in loaders:
        raise ValueError(
            f"--model {path!r}: not a checkpoint of fdigym train (format {fmt!r}; "
            f"allowed: {sorted(loaders)})"
        )
    loader = loaders[fmt]
    return lambda task=None: loader(file, name=file.stem, task=task)


def isolator_factory(spec: str) -> Any:
    """The class (or factory) named by ``spec``."""
    if spec.startswith(CHECKPOINT_PREFIX):
        return checkpoint_factory(spec[len(CHECKPOINT_PREFIX) :])
    if REPLICA_MARK in spec:
        from fdigym.agents.pretrained import replica, replicas

        if spec not in replicas():
            raise ValueError(f"unknown replica {spec!r}; shipped: {sorted(replicas())}")
        factory = partial(replica, *replicas()[spec])
        # a replica reads what its entry reads
        hint = getattr(isolator_factory(replicas()[spec][0]), "shares_stream", None)
        if hint is not None:
            factory.shares_stream = hint  # type: ignore[attr-defined]
        return factory
    if spec in BUILTIN_ISOLATORS or spec in SET_ISOLATORS:
        return _load({**BUILTIN_ISOLATORS, **SET_ISOLATORS}[spec])
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == spec:
            try:
                return ep.load()
            except Exception as err:  # as for a module:Class, whatever the plugin raises
                raise ValueError(
                    f"isolator {spec!r}: loading entry point {ep.value!r} raised "
                    f"{type(err).__name__}: {shorten(str(err), 300)}"
                ) from None
    if ":" in spec:
        return _load(spec)
    plugins = sorted(ep.name for ep in entry_points(group=ENTRY_POINT_GROUP))
    raise ValueError(
        f"unknown isolator {spec!r}; built-ins: {sorted(BUILTIN_ISOLATORS)}, for sets: "
        f"{sorted(SET_ISOLATORS)}"
        + (f", plugins: {plugins}" if plugins else "")
        + "; or give 'module:Class'"
    )


def make_isolator(spec: str, task: Task | None = None) -> Isolator:
    """Build the isolator ``spec`` for a suite's task (``None``: the env's defaults).

    Factories that take a ``task`` keyword (or ``**kwargs``) get the suite's
    :class:`~fdigym.envs.task.Task` (what they watch, for calibration); others are called
    without arguments. The result must follow :class:`fdigym.isolation.Isolator`.
    """
    task = Task.of(task)
    factory = isolator_factory(spec)
    try:
        parameters = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        parameters = {}
    variadic = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values())
    if "env_kwargs" in parameters and "task" not in parameters:
        raise ValueError(
            f"isolator {spec!r} takes env_kwargs: a factory takes task (a "
            "fdigym.envs.task.Task: its env_kwargs, config, false_alarms and deadline_s)"
        )
    isolator = factory(task=task) if "task" in parameters or variadic else factory()
    missing = [a for a in ("name", "obs_mode", "reset", "act") if not hasattr(isolator, a)]
    if missing:
        raise ValueError(f"isolator {spec!r} lacks {missing} of the Isolator protocol")
    return isolator
