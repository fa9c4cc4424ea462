"""Driving batch-first isolators through the native vector env, one row per episode: the
loop the harness, the training scripts' validation and the tests share.

Isolators run together (:func:`run_together`) when several read the same stream of the
same observations (their ``shared_stream``, :class:`fdigym.isolation.SharedStream`, with
equal keys): the stream is computed once per sample for all of them, and each reads it
through a view that counts its own episodes, so every isolator's records equal those of a
run of its own.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fdigym import cache
from fdigym.envs.ge21_env import GE21VectorEnv
from fdigym.envs.multi_env import GE21MultiVectorEnv
from fdigym.isolation import (
    DeclareOnce,
    Isolator,
    SharedStream,
    declares_sets,
    observation_kwargs,
)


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
    calibrations: dict = field(default_factory=dict)  # how the reset's calibrations were found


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
    return run_together([isolator], options, seed=seed, env_kwargs=env_kwargs, progress=progress)[0]


def run_together(
    isolators: Sequence[Isolator],
    options: Sequence[Mapping[str, Any]],
    *,
    seed: int | Sequence[int],
    env_kwargs: Mapping[str, Any] | None = None,
    progress: Callable[[int], None] | None = None,
) -> list[EpisodeRecords]:
    """:func:`run_episodes` of each of ``isolators`` on the same episodes, in lockstep: those
    whose ``shared_stream`` keys and observations agree read one computation of it (module
    docstring); each one's compute includes the whole of the stream it reads, as alone."""
    runs = [_Run(iso, options, seed, env_kwargs) for iso in isolators]
    groups = _shared_groups(runs)
    try:
        while not all(run.finished.all() for run in runs):
            for group in groups:
                group.advance()
            for run in runs:
                if not run.finished.all():
                    run.step(progress)
    finally:
        for group in groups:
            group.restore()
    return [run.records(sum(g.seconds for g in groups if run in g.runs)) for run in runs]


class _Run:
    """One isolator's env and records in a run."""

    def __init__(
        self,
        isolator: Isolator,
        options: Sequence[Mapping[str, Any]],
        seed: int | Sequence[int],
        env_kwargs: Mapping[str, Any] | None,
    ):
        n = len(options)
        self.isolator, self.n = isolator, n
        self.observations = observation_kwargs(isolator)
        venv = GE21VectorEnv(num_envs=n, **{**dict(env_kwargs or {}), **self.observations})
        self.venv = venv
        self.obs, _ = venv.reset(seed=seed, options={"per_env": list(options)})
        start, found = time.perf_counter(), Counter(cache.SOURCES)
        isolator.reset(n, seed=seed if np.ndim(seed) == 0 else int(seed[0]))
        self.reset_seconds = time.perf_counter() - start
        self.calibrations = dict(Counter(cache.SOURCES) - found)
        self.outcome = np.full(n, None, dtype=object)
        self.declared = np.full(n, None, dtype=object)
        self.delay = np.full(n, np.nan)
        self.t_end = np.full(n, np.nan)
        self.done = np.zeros(n, dtype=bool)
        self.finished = np.zeros(n, dtype=bool)
        self.compute, self.steps = 0.0, 0
        self._retire = getattr(isolator, "retire", None)

    def step(self, progress: Callable[[int], None] | None) -> None:
        start = time.perf_counter()
        actions = np.asarray(self.isolator.act(self.obs, self.done))
        self.compute += time.perf_counter() - start
        _check_actions(actions, self.n)
        self.steps += 1
        actions = np.where(self.finished, 0, actions)
        self.obs, _, terminated, truncated, info = self.venv.step(actions)
        self.done = terminated | truncated
        new = self.done & ~self.finished
        if new.any():
            self.outcome[new] = info["outcome"][new]
            self.declared[new] = info["declared"][new]
            self.delay[new] = info["delay"][new]
            self.t_end[new] = info["t"][new]
            self.finished |= new
            if self._retire is not None:
                self._retire(self.finished.copy())
        if progress is not None:
            progress(self.n)

    def records(self, shared_seconds: float) -> EpisodeRecords:
        steps = self.steps * self.n
        return EpisodeRecords(
            self.outcome,
            self.declared,
            self.delay,
            self.t_end,
            1e6 * (self.compute + shared_seconds) / max(steps, 1),
            steps,
            self.reset_seconds,
            self.calibrations,
        )


@dataclass
class SetRecords:
    """Per-episode results of one isolator on multi-fault episodes."""

    declared_at: np.ndarray  # (episodes, 6) seconds of each component's declaration, NaN: never
    us_per_engine_step: float
    engine_steps: int
    reset_seconds: float = 0.0
    calibrations: dict = field(default_factory=dict)


def run_set_episodes(
    isolator: Isolator,
    options: Sequence[Mapping[str, Any]],
    *,
    seed: int | Sequence[int],
    env_kwargs: Mapping[str, Any] | None = None,
    progress: Callable[[int], None] | None = None,
) -> SetRecords:
    """Run ``isolator`` on the multi-fault episodes ``options`` of ``fdigym/GE21Multi-v0``
    (one vector-env row each, episode ``i`` seeded ``seed[i]`` or ``seed + i``) to their
    horizon; an isolator that does not declare sets runs through
    :class:`~fdigym.isolation.DeclareOnce`. Its reset and its ``act`` calls are timed apart."""
    if not declares_sets(isolator):
        isolator = DeclareOnce(isolator)
    n = len(options)
    kwargs = {**dict(env_kwargs or {}), **observation_kwargs(isolator)}
    venv = GE21MultiVectorEnv(num_envs=n, **kwargs)
    obs, _ = venv.reset(seed=seed, options={"per_env": list(options)})
    start, found = time.perf_counter(), Counter(cache.SOURCES)
    isolator.reset(n, seed=seed if np.ndim(seed) == 0 else int(seed[0]))
    reset_seconds = time.perf_counter() - start
    calibrations = dict(Counter(cache.SOURCES) - found)
    done = np.zeros(n, dtype=bool)
    compute = 0.0
    for _ in range(venv.config.max_steps):
        start = time.perf_counter()
        actions = np.asarray(isolator.act(obs, done))
        compute += time.perf_counter() - start
        _check_actions(actions, n)
        obs, _, terminated, truncated, info = venv.step(actions)
        done = terminated | truncated
        if progress is not None:
            progress(n)
    steps = venv.config.max_steps * n
    return SetRecords(
        info["declared_at"], 1e6 * compute / max(steps, 1), steps, reset_seconds, calibrations
    )


class _StreamView:
    """What one reader sees of a shared stream: this sample's values of the stream, and which
    of the reader's rows are ready, counted over its own episodes (its restarts and retired
    rows, as its own stream would count them). Values of rows whose episode ended for the
    reader (and restarted in its env) are those of the first episode: it ignores them."""

    def __init__(self, group: _SharedGroup):
        self.group = group
        self.key = group.stream.key

    def reset(self, n: int) -> None:
        self._samples = np.zeros(n, dtype=np.int64)
        self._retired = np.zeros(n, dtype=bool)
        self._fresh = np.ones(n, dtype=bool)

    def retire(self, rows: np.ndarray) -> None:
        self._retired = np.asarray(rows, dtype=bool).copy()

    def ready_after(self, samples: np.ndarray) -> np.ndarray:
        return self.group.stream.ready_after(samples)

    def update(self, obs: np.ndarray, restart: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        restart = np.asarray(restart, dtype=bool) | self._fresh
        self._fresh[:] = False
        self._samples[restart] = 0
        self._samples[~self._retired] += 1
        return self.group.values.copy(), self.ready_after(self._samples)


class _SharedGroup:
    """Isolators reading one stream: it advances once per sample on each row's first episode
    (the observations of a reader for which that episode goes on), until it has ended for
    every reader."""

    def __init__(self, runs: list[_Run]):
        self.runs = runs
        self.own = [run.isolator.shared_stream for run in runs]
        self.stream: SharedStream = self.own[0]
        self.seconds = 0.0
        self._first = True
        self.stream.reset(runs[0].n)
        for run in runs:
            view = _StreamView(self)
            view.reset(run.n)
            run.isolator.shared_stream = view

    def advance(self) -> None:
        obs = self.runs[0].obs.copy()
        going = ~self.runs[0].finished
        for run in self.runs[1:]:
            take = ~run.finished & ~going
            obs[take] = run.obs[take]
            going |= take
        start = time.perf_counter()
        if not self._first:
            self.stream.retire(~going)
        self.values, _ = self.stream.update(obs, np.full(len(obs), self._first))
        self.seconds += time.perf_counter() - start
        self._first = False

    def restore(self) -> None:
        """Give each reader its own stream back."""
        for run, stream in zip(self.runs, self.own, strict=True):
            run.isolator.shared_stream = stream


def _shared_groups(runs: list[_Run]) -> list[_SharedGroup]:
    """The groups of at least two runs whose isolators' shared streams have one key and whose
    observations agree."""
    by_key: dict[tuple, list[_Run]] = {}
    for run in runs:
        stream = getattr(run.isolator, "shared_stream", None)
        if stream is not None:
            key = (stream.key, tuple(sorted(run.observations.items())))
            by_key.setdefault(key, []).append(run)
    return [_SharedGroup(group) for group in by_key.values() if len(group) > 1]


def _check_actions(actions: np.ndarray, n: int) -> None:
    """``ValueError`` naming what ``act`` returned unless it is ``n`` integer actions 0-6."""
    if actions.shape != (n,) or not np.issubdtype(actions.dtype, np.integer):
        raise ValueError(
            f"act() returned {actions.dtype} {actions.shape}, expected {n} integer actions"
        )
    if actions.min() < 0 or actions.max() > 6:
        bad = actions[(actions < 0) | (actions > 6)][:3].tolist()
        raise ValueError(f"act() returned actions {bad} outside 0..6")
