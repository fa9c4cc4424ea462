"""Evaluating isolators on a suite inside a worker: one isolator, or several run together
(those reading one shared stream compute it once), in chunks of episodes, into the entries of
``results.json``; a shipped entry's check on a sample of its episodes; the limits' task. The
harness (:mod:`fdigym.benchmarks.harness`) schedules these and records what they return."""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import replace
from functools import partial
from typing import Any

import numpy as np

from fdigym import cache
from fdigym.benchmarks.references import reference_bounds
from fdigym.benchmarks.registry import isolator_factory, make_isolator
from fdigym.benchmarks.scoring import (
    EPISODE_COLUMNS,
    column_metrics,
    episode_columns,
)
from fdigym.benchmarks.suites import Suite
from fdigym.benchmarks.workers import run_isolated
from fdigym.envs.rollout import EpisodeRecords, run_together
from fdigym.isolation import describe

#: Episodes per vector env by default (memory stays bounded for any suite size). Every episode
#: runs with its own seed, so the outcomes do not depend on the chunk size.
CHUNK = 4096


def run_part(
    spec: str,
    suite: Suite,
    start: int = 0,
    stop: int | None = None,
    progress: Callable[[int], None] | None = None,
    chunk: int = CHUNK,
) -> dict:
    """Run one isolator on the suite's episodes ``[start, stop)``, ``chunk`` episodes per
    vector env: their :func:`episode_columns`, engine-steps, ``act`` seconds and the
    isolator's name and obs mode. Every episode runs with its own seed, so a part's records
    equal those of the same episodes in a whole run."""
    return run_parts([spec], suite, start, stop, progress, chunk)[0]


def run_parts(
    specs: Sequence[str],
    suite: Suite,
    start: int = 0,
    stop: int | None = None,
    progress: Callable[[int], None] | None = None,
    chunk: int = CHUNK,
) -> list[dict]:
    """:func:`run_part` of each of ``specs``, run together
    (:func:`~fdigym.envs.rollout.run_together`: those reading one shared stream compute it
    once; each one's records are those of a run of its own)."""
    isolators, built = [], []
    for spec in specs:
        found_before = Counter(cache.SOURCES)
        isolators.append(make_isolator(spec, suite.task))
        built.append(Counter(cache.SOURCES) - found_before)
    stop = len(suite.episodes) if stop is None else stop
    episodes = suite.episodes[start:stop]
    runs = [
        run_together(
            isolators,
            [e.options for e in part],
            seed=[e.seed for e in part],
            env_kwargs=suite.env_kwargs,
            progress=progress,
        )
        for part in (episodes[k : k + chunk] for k in range(0, len(episodes), chunk))
    ]
    return [
        _part_of(spec, isolator, [found[j] for found in runs], built[j])
        for j, (spec, isolator) in enumerate(zip(specs, isolators, strict=True))
    ]


def _part_of(spec: str, isolator: Any, parts: list[EpisodeRecords], built: Counter) -> dict:
    """One isolator's :func:`run_part` from its records of each chunk."""
    return {
        "name": getattr(isolator, "name", spec),
        "obs_mode": isolator.obs_mode,
        "episodes": episode_columns(
            np.concatenate([p.outcome for p in parts]),
            np.concatenate([p.declared for p in parts]),
            np.concatenate([p.delay for p in parts]),
            np.concatenate([p.t_end for p in parts]),
        ),
        "engine_steps": sum(p.engine_steps for p in parts),
        "act_seconds": sum(p.us_per_engine_step * p.engine_steps for p in parts) / 1e6,
        "reset_seconds": sum(p.reset_seconds for p in parts),
        "calibrations": dict(sum((Counter(p.calibrations) for p in parts), built)),
        "about": describe(isolator),
    }


def entry_from_parts(suite: Suite, parts: Sequence[dict], wall_s: float) -> dict:
    """The ``ok`` entry of ``results.json`` from the parts of a suite, in suite order."""
    columns = {c: [v for p in parts for v in p["episodes"][c]] for c in EPISODE_COLUMNS}
    steps = sum(p["engine_steps"] for p in parts)
    us = 1e6 * sum(p["act_seconds"] for p in parts) / max(steps, 1)
    metrics = column_metrics(suite, columns, us)
    return {
        "status": "ok",
        "name": parts[0]["name"],
        "obs_mode": parts[0]["obs_mode"],
        "about": parts[0]["about"],
        "metrics": metrics,
        "episodes": columns,
        "timings": {
            "wall_s": wall_s,
            "engine_steps": steps,
            # the isolators' resets: their calibrations, and how those were found
            "calibration_s": sum(p.get("reset_seconds", 0.0) for p in parts),
            "calibrations": dict(
                sum((Counter(p.get("calibrations", {})) for p in parts), Counter())
            ),
        },
    }


def evaluate(
    spec: str,
    suite: Suite,
    progress: Callable[[int], None] | None = None,
    chunk: int = CHUNK,
) -> dict:
    """Run one isolator on a whole suite, ``chunk`` episodes per vector env; the result entry
    of ``results.json``."""
    start = time.perf_counter()
    part = run_part(spec, suite, progress=progress, chunk=chunk)
    return entry_from_parts(suite, [part], time.perf_counter() - start)


def evaluate_together(
    specs: Sequence[str],
    suite: Suite,
    progress: Callable[[int], None] | None = None,
    chunk: int = CHUNK,
) -> dict:
    """:func:`evaluate` of each of ``specs``, run together (:func:`run_parts`): their entries
    under ``"entries"``, each with the wall time of the whole run and the specs it ran with."""
    start = time.perf_counter()
    parts = run_parts(specs, suite, progress=progress, chunk=chunk)
    wall = time.perf_counter() - start
    entries = {}
    for spec, part in zip(specs, parts, strict=True):
        entry = entry_from_parts(suite, [part], wall)
        entry["timings"]["run_with"] = [s for s in specs if s != spec]
        entries[spec] = entry
    return {"status": "ok", "entries": entries}


def stream_hints(specs: Sequence[str], progress: Callable[[int], None] | None = None) -> dict:
    """Per spec, the shared stream its class or factory declares (``shares_stream``), where
    one is declared (a spec that cannot be loaded declares none: its own task says why)."""
    hints = {}
    for spec in specs:
        try:
            hint = getattr(isolator_factory(spec), "shares_stream", None)
        except Exception:  # reported where the spec runs
            hint = None
        if isinstance(hint, str):
            hints[spec] = hint
    return {"status": "ok", "hints": hints}


def evaluate_isolated(
    spec: str,
    suite: Suite,
    *,
    chunk: int = CHUNK,
    time_limit_s: float | None = None,
    progress: Callable[[int], None] | None = None,
) -> dict:
    """:func:`evaluate` in a watched worker process (:func:`run_isolated`)."""
    return run_isolated(
        partial(evaluate, spec, suite, chunk=chunk), time_limit_s=time_limit_s, progress=progress
    )


def check_task(
    spec: str,
    suite: Suite,
    rows: list[int],
    chunk: int,
    progress: Callable[[int], None] | None = None,
) -> dict:
    """``spec`` on the episodes ``rows`` of ``suite``: their records, to compare with the
    shipped ones (every episode runs with its own seed, so a part's records are the whole
    run's)."""
    part = replace(suite, episodes=[suite.episodes[k] for k in rows])
    found = run_part(spec, part, progress=progress, chunk=chunk)
    records = {c: found["episodes"][c] for c in EPISODE_COLUMNS}
    return {"status": "ok", "records": records, "about": found["about"]}


def limits_task(
    suite: Suite, steps_per_episode: int, progress: Callable[[int], None] | None = None
) -> dict:
    start = time.perf_counter()
    found = reference_bounds(
        suite, None if progress is None else lambda n: progress(round(n * steps_per_episode))
    )
    return {
        "status": "bound",
        "bounds": found,
        "timings": {"wall_s": time.perf_counter() - start},
    }
