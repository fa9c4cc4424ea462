"""The harness: drives batch-first isolators through the native vector env, one row per
episode, records every episode's outcome, declaration time and the isolator's compute, and
writes versioned, resumable results.

Results are one JSON file (``results.json``, schema :data:`RESULTS_SCHEMA`) written atomically
after every isolator, so an interrupted run keeps what finished and the next run resumes:
isolators already ``ok`` for the same suite (by digest) and fdigym version are skipped unless
``force``. An isolator that raises is recorded as ``failed`` with its error; the others go on.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from fdigym import __version__, cache
from fdigym.benchmarks.limit import LIMITS, limit_bounds
from fdigym.benchmarks.records import (
    LIMITS_TASK,
    bound_holds,
    record_entry,
    record_limits,
    results_header,
    to_run,
)
from fdigym.benchmarks.registry import isolator_factory, make_isolator
from fdigym.benchmarks.scoring import (
    EPISODE_COLUMNS,
    column_metrics,
    episode_columns,
)
from fdigym.benchmarks.shipped import verification_sample
from fdigym.benchmarks.storage import load_results, locked, write_json_atomic
from fdigym.benchmarks.suites import Suite
from fdigym.benchmarks.workers import run_isolated, run_watched
from fdigym.envs.config import EnvConfig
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
        isolators.append(make_isolator(spec, suite.env_kwargs))
        built.append(Counter(cache.SOURCES) - found_before)
    stop = len(suite.episodes) if stop is None else stop
    episodes = suite.episodes[start:stop]
    runs = [
        run_together(
            isolators,
            [e.get("options", {}) for e in part],
            seed=[int(e["seed"]) for e in part],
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


def run_suite(suite: Suite, specs: Sequence[str], out_dir: str | Path, **kwargs: Any) -> dict:
    """:func:`run_board` on one suite: its results (``cost_hints``, ``shipped`` and
    ``recorded`` are this suite's own)."""
    for key in ("cost_hints", "shipped", "recorded"):
        if kwargs.get(key) is not None:
            kwargs[key] = {suite.name: kwargs[key]}
    return run_board([suite], specs, [out_dir], **kwargs)[0]


def run_board(
    suites: Sequence[Suite],
    specs: Sequence[str],
    out_dirs: Sequence[str | Path],
    *,
    force: bool = False,
    progress_bar: bool = True,
    time_limit_s: float | None = 1800.0,
    log: Callable[[str], None] = print,
    chunk: int | None = None,
    bounds: bool = True,
    executor: Callable[..., dict] | None = None,
    workers: int | None = None,
    cost_hints: dict[str, dict[str, float]] | None = None,
    shipped: dict[str, dict] | None = None,
    recorded: dict[str, dict[str, dict]] | None = None,
) -> list[dict]:
    """Evaluate isolators ``specs`` on each of ``suites``; write and return each suite's
    ``results.json`` in its folder of ``out_dirs``.

    Every (suite, isolator) runs in its own worker process, ``workers`` at a time (default:
    the machine's cores), the costliest first over all suites (``cost_hints[suite][spec]``:
    seconds per episode, ``"the limits"`` for the limits), and gets at most ``time_limit_s``
    seconds (construction, calibration and the run); one that raises, returns bad actions,
    exits, crashes or runs out of time is recorded as failed, and the others go on.
    ``executor`` (default: those local workers) runs one isolator on a suite and returns its
    entry (:mod:`fdigym.benchmarks.executors`: ``ray``, which spreads each isolator's
    episodes). With ``bounds``, each suite's limits ``limit`` and ``limit@FA``
    (:mod:`fdigym.benchmarks.limit`) are computed once, as a task beside the isolators under
    the same time limit, and kept under ``results["bounds"]``: never ranked.

    ``shipped[suite]`` (:func:`fdigym.benchmarks.shipped.shipped_results`) gives the entries
    of ``specs`` it holds, each after a random sample of its episodes run here gives its
    records (``"origin": "shipped"``, ``verified_episodes``; else it is computed), and its
    limits while their checksums hold. ``recorded[suite]`` gives entries of ``specs`` read as
    they are (``"origin": "recorded"``: the caller checked their digests), not computed.
    Entries kept from an earlier run into a
    folder are shown only verified: their metrics are recomputed from their stored episodes
    (``"origin": "kept"``, or ``"corrected"`` where the stored metrics did not match), a
    bound only while its checksum holds. Results of another suite or another fdigym version
    are refused unless ``force``.
    """
    paths = [_results_path(out_dir) for out_dir in out_dirs]  # before any isolator code runs
    hints, shipped, recorded = cost_hints or {}, shipped or {}, recorded or {}
    with ExitStack() as held:
        for path in paths:
            held.enter_context(locked(path.parent))
        runs = [
            _SuiteRun.prepare(
                suite, specs, path, force, bounds, shipped.get(suite.name), log, len(suites) > 1
            )
            for suite, path in zip(suites, paths, strict=True)
        ]
        for run in runs:
            run.read_recorded(recorded.get(run.suite.name, {}), log)
        execute = partial(
            _execute,
            executor=None if executor in (None, evaluate_isolated) else executor,
            workers=workers or os.cpu_count() or 1,
            time_limit_s=time_limit_s,
            chunk=chunk or CHUNK,
        )
        if execute.keywords["executor"] is None:
            _run_readers_together(runs, time_limit_s, log)
        label = "board" if len(runs) > 1 else suites[0].name
        _run_jobs(_costliest_first(runs, hints), execute, _progress(progress_bar, 0, label), log)
        return [run.finish() for run in runs]


def _run_readers_together(
    runs: list[_SuiteRun], time_limit_s: float | None, log: Callable[[str], None]
) -> None:
    """Merge each suite's entries that declare the same shared stream into one task (the
    declarations are read in a watched worker: loading a plugin may do anything)."""
    specs = sorted({spec for run in runs for kind, spec in run.jobs if kind == ENTRY})
    if len(specs) < 2:
        return
    found = run_isolated(
        partial(stream_hints, specs), time_limit_s=time_limit_s, what="the stream declarations"
    )
    if found.get("status") != "ok":
        log(f"reading the entries' shared streams failed ({found.get('error')}): each runs alone")
        return
    for run in runs:
        run.run_together(found["hints"])


def _costliest_first(
    runs: list[_SuiteRun], hints: dict[str, dict[str, float]]
) -> list[tuple[_SuiteRun, str, Any]]:
    """Every run's tasks, the costliest first by ``hints`` (seconds per episode; a task of
    entries run together: their sum), those without a hint before all (in the order given), so
    that the last to end is a short one."""

    def cost(job: tuple[_SuiteRun, str, Any]) -> float:
        run, kind, spec = job
        suite_hints = hints.get(run.suite.name, {})
        members = spec if kind == TOGETHER else [spec or LIMITS_TASK]
        per_episode = sum(suite_hints.get(member, math.inf) for member in members)
        return -per_episode * run.episodes(kind, spec)

    return sorted(((run, kind, spec) for run in runs for kind, spec in run.jobs), key=cost)


def _run_jobs(
    jobs: list[tuple[_SuiteRun, str, str]],
    execute: Callable[..., Iterator[tuple[tuple[_SuiteRun, str, str], dict]]],
    bar: Any,
    log: Callable[[str], None],
) -> None:
    """Run ``jobs`` and record each as it ends; a shipped entry whose check failed is then
    computed."""
    if bar is not None:
        bar.total = sum(run.steps(kind, spec) for run, kind, spec in jobs)
    say = bar.write if bar is not None and log is print else log  # above the bar
    progress = bar.update if bar is not None else None
    redo = []
    try:
        for (run, kind, spec), entry in execute(jobs, progress=progress):
            for again in run.record(kind, spec, entry, say):
                redo.append((run, ENTRY, again))
                if bar is not None:
                    bar.total += run.steps(ENTRY, again)
        for (run, kind, spec), entry in execute(redo, progress=progress):
            run.record(kind, spec, entry, say)
    finally:
        if bar is not None:
            bar.close()


def _results_path(out_dir: str | Path) -> Path:
    path = Path(out_dir).resolve() / "results.json"  # resolved: isolator code may chdir
    if path.is_dir():
        raise ValueError(f"{path} is a folder, not a results file; remove it or use another --out")
    return path


#: Kinds of a suite's tasks: an entry's run, the limits, the check of a shipped entry, the
#: run of entries reading one shared stream (its spec: theirs, a tuple).
ENTRY, CHECK, TOGETHER = "entry", "check", "together"


@dataclass
class _SuiteRun:
    """One suite's part of a run: its results so far and the tasks it still needs."""

    suite: Suite
    specs: list[str]
    path: Path
    results: dict
    checks: dict[str, dict]
    samples: dict[str, list[int]]
    jobs: list[tuple[str, Any]]
    named: bool

    @classmethod
    def prepare(
        cls,
        suite: Suite,
        specs: Sequence[str],
        path: Path,
        force: bool,
        bounds: bool,
        shipped: dict | None,
        log: Callable[[str], None],
        named: bool,
    ) -> _SuiteRun:
        previous = None if force else load_results(path)
        if previous is not None and previous["suite"]["digest"] != suite.digest:
            raise ValueError(
                f"{path} holds results of suite {previous['suite']['name']!r} (another "
                f"digest); use another --out for suite {suite.name!r}, or --force to replace them"
            )
        if previous is not None and previous["fdigym_version"] != __version__:
            raise ValueError(
                f"{path} holds results of fdigym {previous['fdigym_version']}, not "
                f"{__version__}; use --force to recompute them, or another --out"
            )
        results = results_header(suite, previous, log)
        todo = [s for s in specs if to_run(results["isolators"].get(s, {}), s, log)]
        checks = {
            spec: entry
            for spec, entry in (shipped or {}).get("isolators", {}).items()
            if spec in todo and entry.get("status") == "ok"
        }
        limits = bounds and any(
            results["bounds"].get(n, {}).get("status") != "bound" for n in LIMITS
        )
        if (
            limits
            and shipped
            and all(bound_holds(suite, n, shipped["bounds"].get(n, {}), log) for n in LIMITS)
        ):
            results["bounds"] = {n: {**shipped["bounds"][n], "origin": "shipped"} for n in LIMITS}
            limits = False
        rng = np.random.default_rng()
        jobs = [(ENTRY, s) for s in todo if s not in checks] + [(CHECK, s) for s in checks]
        return cls(
            suite,
            list(specs),
            path,
            results,
            checks,
            {spec: verification_sample(len(suite.episodes), rng) for spec in checks},
            jobs + ([(LIMITS_TASK, "")] if limits else []),
            named,
        )

    def read_recorded(self, entries: dict[str, dict], log: Callable[[str], None]) -> None:
        """Record ``entries`` as they are (after the asked ones), dropping their tasks."""
        say = (lambda text: log(f"{self.suite.name}: {text}")) if self.named else log
        for spec, entry in entries.items():
            if (ENTRY, spec) in self.jobs:
                self.jobs.remove((ENTRY, spec))
            record_entry(self.results, self.specs, spec, {**entry, "origin": "recorded"}, say)
        if entries:
            write_json_atomic(self.path, self.results)

    def run_together(self, hints: dict[str, str]) -> None:
        """Merge the entries whose ``hints`` (declared shared streams) agree into one task."""
        readers: dict[str, list[str]] = {}
        for kind, spec in self.jobs:
            if kind == ENTRY and spec in hints:
                readers.setdefault(hints[spec], []).append(spec)
        together = [tuple(specs) for specs in readers.values() if len(specs) > 1]
        merged = {spec for specs in together for spec in specs}
        self.jobs = [
            (kind, spec) for kind, spec in self.jobs if kind != ENTRY or spec not in merged
        ] + [(TOGETHER, specs) for specs in together]

    def episodes(self, kind: str, spec: Any) -> int:
        """Episodes a task runs (a check: its sample; entries run together: theirs)."""
        if kind == CHECK:
            return len(self.samples[spec])
        return len(self.suite.episodes) * (len(spec) if kind == TOGETHER else 1)

    def steps(self, kind: str, spec: Any) -> int:
        """Engine-steps of a task, for the progress bar."""
        return self.episodes(kind, spec) * (_max_steps(self.suite) + 1)

    def record(self, kind: str, spec: Any, entry: dict, log: Callable[[str], None]) -> list[str]:
        """A task's result into the results file (written at once); the entries to compute
        (alone) next: a shipped entry whose check failed, entries whose run together failed."""
        say = (lambda text: log(f"{self.suite.name}: {text}")) if self.named else log
        redo = []
        if kind == LIMITS_TASK:
            record_limits(self.suite, self.results, entry, say)
        elif kind == ENTRY:
            record_entry(self.results, self.specs, spec, entry, say)
        elif kind == TOGETHER and entry.get("status") == "ok":
            for member in spec:
                record_entry(self.results, self.specs, member, entry["entries"][member], say)
        elif kind == TOGETHER:
            say(f"{', '.join(spec)} run together failed ({entry.get('error')}); each runs alone")
            redo = list(spec)
        elif entry.get("status") == "ok" and entry["records"] == _rows(
            self.checks[spec], self.samples[spec]
        ):
            # what it is here (its card's path on this installation), from the check's run
            shown = {**self.checks[spec], "origin": "shipped", "about": entry["about"]}
            record_entry(
                self.results,
                self.specs,
                spec,
                {**shown, "verified_episodes": self.samples[spec]},
                say,
            )
        else:
            say(f"{spec}: the shipped records differ from this run's on a sample; recomputing")
            redo = [spec]
        self.results["written"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        write_json_atomic(self.path, self.results)
        return redo

    def finish(self) -> dict:
        """The results file as written (the verified kept entries, even when nothing ran)."""
        write_json_atomic(self.path, self.results)
        return json.loads(self.path.read_text())


def _execute(
    jobs: list[tuple[_SuiteRun, str, str]],
    *,
    executor: Callable[..., dict] | None,
    workers: int,
    time_limit_s: float | None,
    progress: Callable[[int], None] | None,
    chunk: int,
) -> Iterator[tuple[tuple[_SuiteRun, str, str], dict]]:
    """``(job, entry)`` of each job as it ends: local jobs ``workers`` at a time, each in a
    watched worker; with an ``executor``, its entries one at a time (it spreads their
    episodes), the other jobs in a watched worker each."""

    def task(run: _SuiteRun, kind: str, spec: str) -> Callable[..., dict]:
        if kind == LIMITS_TASK:
            return partial(_limits_task, run.suite, _max_steps(run.suite) + 1)
        if kind == CHECK:
            return partial(_check_task, spec, run.suite, run.samples[spec], chunk)
        if kind == TOGETHER:
            return partial(evaluate_together, spec, run.suite, chunk=chunk)
        return partial(evaluate, spec, run.suite, chunk=chunk)

    def what(kind: str) -> str:
        names = {LIMITS_TASK: "the limits", TOGETHER: "the isolators run together"}
        return names.get(kind, "the isolator")

    if executor is None:
        for k, entry in run_watched(
            [task(*job) for job in jobs],
            workers=workers,
            time_limit_s=time_limit_s,
            progress=progress,
            what=[what(kind) for _, kind, _ in jobs],
        ):
            yield jobs[k], entry
        return
    for run, kind, spec in jobs:
        if kind == ENTRY:
            entry = executor(
                spec, run.suite, chunk=chunk, time_limit_s=time_limit_s, progress=progress
            )
        else:
            entry = run_isolated(
                task(run, kind, spec),
                time_limit_s=time_limit_s,
                progress=progress,
                what=what(kind),
            )
        yield (run, kind, spec), entry


def _rows(entry: dict, rows: list[int]) -> dict:
    return {c: [entry["episodes"][c][k] for k in rows] for c in EPISODE_COLUMNS}


def _check_task(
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


def _limits_task(
    suite: Suite, steps_per_episode: int, progress: Callable[[int], None] | None = None
) -> dict:
    start = time.perf_counter()
    found = limit_bounds(
        suite, None if progress is None else lambda n: progress(n * steps_per_episode)
    )
    return {
        "status": "bound",
        "bounds": found,
        "timings": {"wall_s": time.perf_counter() - start},
    }


def _max_steps(suite: Suite) -> int:
    return EnvConfig.from_kwargs(**suite.env_kwargs).max_steps


def _progress(enabled: bool, total: int, label: str, unit: str = "engine-step"):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=label, unit=unit, unit_scale=True, leave=False)
