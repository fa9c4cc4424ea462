"""The harness: drives a batch-first isolator through the native vector env, one row per
episode, and records every episode's outcome, declaration time and the isolator's compute."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fdigym.envs.ge21_env import GE21VectorEnv
from fdigym.isolation import Isolator


@dataclass
class EpisodeRecords:
    """Per-episode results of one isolator on a list of episodes (arrays of equal length)."""

    outcome: np.ndarray  # object: correct, wrong, false_alarm, missed, correct_rejection
    declared: np.ndarray  # object: component name or None
    delay: np.ndarray  # float seconds (NaN where no declaration after onset)
    true_components: list[list[str]]
    us_per_engine_step: float
    engine_steps: int


def run_episodes(
    isolator: Isolator,
    options: Sequence[Mapping[str, Any]],
    *,
    seed: int,
    env_kwargs: Mapping[str, Any] | None = None,
) -> EpisodeRecords:
    """Run ``isolator`` on the forced episodes ``options`` (one vector-env row each).

    Rows keep stepping after their episode ends (the batch moves as one array) but only the
    first episode of each row is recorded; the run stops when every row has ended.
    """
    n = len(options)
    venv = GE21VectorEnv(num_envs=n, **{**dict(env_kwargs or {}), "obs_mode": isolator.obs_mode})
    obs, _ = venv.reset(seed=seed, options={"per_env": list(options)})
    isolator.reset(n, seed=seed)
    outcome = np.full(n, None, dtype=object)
    declared = np.full(n, None, dtype=object)
    delay = np.full(n, np.nan)
    done = np.zeros(n, dtype=bool)
    finished = np.zeros(n, dtype=bool)
    compute, steps = 0.0, 0
    while not finished.all():
        start = time.perf_counter()
        actions = np.asarray(isolator.act(obs, done), dtype=np.int64)
        compute += time.perf_counter() - start
        steps += 1
        actions[finished] = 0
        obs, _, terminated, truncated, info = venv.step(actions)
        done = terminated | truncated
        new = done & ~finished
        if new.any():
            outcome[new] = info["outcome"][new]
            declared[new] = info["declared"][new]
            delay[new] = info["delay"][new]
            finished |= new
    true_components = [[f["component"] for f in (o.get("faults") or [])] for o in options]
    return EpisodeRecords(outcome, declared, delay, true_components,
                          1e6 * compute / max(steps * n, 1), steps * n)  # fmt: skip
