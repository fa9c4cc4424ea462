"""Driving a batch-first isolator through the native vector env, one row per episode: the
loop the harness, the training scripts' validation and the tests share."""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fdigym.envs.ge21_env import GE21VectorEnv
from fdigym.isolation import Isolator, observation_kwargs


@dataclass
class EpisodeRecords:
    """Per-episode results of one isolator on a list of episodes (arrays of equal length)."""

    outcome: np.ndarray  # object: correct, wrong, false_alarm, missed, correct_rejection
    declared: np.ndarray  # object: component name or None
    delay: np.ndarray  # seconds (NaN where no declaration after onset)
    t_end: np.ndarray  # seconds at the end of the episode
    us_per_engine_step: float
    engine_steps: int
    reset_seconds: float = 0.0  # the isolator's reset (where it calibrates), not in the above


def run_episodes(
    isolator: Isolator,
    options: Sequence[Mapping[str, Any]],
    *,
    seed: int | Sequence[int],
    env_kwargs: Mapping[str, Any] | None = None,
    progress: Callable[[int], None] | None = None,
) -> EpisodeRecords:
    """Run ``isolator`` on the episodes ``options`` (one vector-env row each); episode ``i``
    has seed ``seed[i]`` (or ``seed + i``), so its engine and noise are those of
    ``gym.make(...).reset(seed=seed[i], options=options[i])`` whatever the batch.

    The isolator's :meth:`reset` (where it may calibrate) and its ``act`` calls are timed apart.
    Rows keep stepping after their episode ends (the batch moves as one array) but only the
    first episode of each row counts; the run stops when every row has ended.
    """
    n = len(options)
    venv = GE21VectorEnv(num_envs=n, **{**dict(env_kwargs or {}), **observation_kwargs(isolator)})
    obs, _ = venv.reset(seed=seed, options={"per_env": list(options)})
    start = time.perf_counter()
    isolator.reset(n, seed=seed if np.ndim(seed) == 0 else int(seed[0]))
    reset_seconds = time.perf_counter() - start
    outcome = np.full(n, None, dtype=object)
    declared = np.full(n, None, dtype=object)
    delay = np.full(n, np.nan)
    t_end = np.full(n, np.nan)
    done = np.zeros(n, dtype=bool)
    finished = np.zeros(n, dtype=bool)
    compute, steps = 0.0, 0
    retire = getattr(isolator, "retire", None)
    while not finished.all():
        start = time.perf_counter()
        actions = np.asarray(isolator.act(obs, done))
        compute += time.perf_counter() - start
        _check_actions(actions, n)
        steps += 1
        actions = np.where(finished, 0, actions)
        obs, _, terminated, truncated, info = venv.step(actions)
        done = terminated | truncated
        new = done & ~finished
        if new.any():
            outcome[new] = info["outcome"][new]
            declared[new] = info["declared"][new]
            delay[new] = info["delay"][new]
            t_end[new] = info["t"][new]
            finished |= new
            if retire is not None:
                retire(finished.copy())
        if progress is not None:
            progress(n)
    return EpisodeRecords(
        outcome,
        declared,
        delay,
        t_end,
        1e6 * compute / max(steps * n, 1),
        steps * n,
        reset_seconds,
    )


def _check_actions(actions: np.ndarray, n: int) -> None:
    """``ValueError`` naming what ``act`` returned unless it is ``n`` integer actions 0-6."""
    if actions.shape != (n,) or not np.issubdtype(actions.dtype, np.integer):
        raise ValueError(
            f"act() returned {actions.dtype} {actions.shape}, expected {n} integer actions"
        )
    if actions.min() < 0 or actions.max() > 6:
        bad = actions[(actions < 0) | (actions > 6)][:3].tolist()
        raise ValueError(f"act() returned actions {bad} outside 0..6")
