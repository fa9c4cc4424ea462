"""The harness: schedules a board's tasks (each entry on each suite, entries reading one
shared stream together, the checks of shipped entries, the limits) on watched workers, the
costliest first, runs them (:mod:`fdigym.benchmarks.evaluation`) and records what they return
into versioned, resumable results.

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
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

from fdigym import __version__
from fdigym.benchmarks.evaluation import (
    CHUNK,
    check_task,
    evaluate,
    evaluate_isolated,
    evaluate_together,
    limits_task,
    stream_hints,
)
from fdigym.benchmarks.records import (
    LIMITS_TASK,
    bound_holds,
    record_entry,
    record_limits,
    results_header,
    to_run,
    verified,
)
from fdigym.benchmarks.references import REFERENCES
from fdigym.benchmarks.scoring import (
    EPISODE_COLUMNS,
)
from fdigym.benchmarks.shipped import verification_sample, verification_statement
from fdigym.benchmarks.storage import load_results, locked, write_json_atomic
from fdigym.benchmarks.suites import Suite
from fdigym.benchmarks.workers import run_isolated, run_watched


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
    episodes). With ``bounds``, each suite's references (``limit``, ``causal-limit``,
    ``causal-limit@profile``: :mod:`fdigym.benchmarks.references`) are computed once, as a
    task beside the isolators under the same time limit, and kept under
    ``results["bounds"]``: never ranked.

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
    with ExitStack() as held:
        for path in paths:
            held.enter_context(locked(path.parent))
        runs = _prepare_runs(suites, specs, paths, force, bounds, shipped, recorded, log)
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
        jobs = _costliest_first(runs, cost_hints or {})
        _run_jobs(jobs, execute, _progress(progress_bar, 0, label), log)
        return [run.finish() for run in runs]


def _prepare_runs(
    suites: Sequence[Suite],
    specs: Sequence[str],
    paths: list[Path],
    force: bool,
    bounds: bool,
    shipped: dict[str, dict] | None,
    recorded: dict[str, dict[str, dict]] | None,
    log: Callable[[str], None],
) -> list[_SuiteRun]:
    """Each suite's part of a run (:class:`_SuiteRun`), its recorded entries read."""
    runs = [
        _SuiteRun.prepare(
            suite, specs, path, force, bounds, (shipped or {}).get(suite.name), log, len(suites) > 1
        )
        for suite, path in zip(suites, paths, strict=True)
    ]
    for run in runs:
        run.read_recorded((recorded or {}).get(run.suite.name, {}), log)
    return runs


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
            results["bounds"].get(n, {}).get("status") != "bound" for n in REFERENCES
        )
        if (
            limits
            and shipped
            and all(bound_holds(suite, n, shipped["bounds"].get(n, {}), log) for n in REFERENCES)
        ):
            results["bounds"] = {
                n: {**shipped["bounds"][n], "origin": "shipped"} for n in REFERENCES
            }
            limits = False
        jobs = [(ENTRY, s) for s in todo if s not in checks] + [(CHECK, s) for s in checks]
        return cls(
            suite,
            list(specs),
            path,
            results,
            checks,
            {spec: verification_sample(len(suite.episodes), suite.name, spec) for spec in checks},
            jobs + ([(LIMITS_TASK, "")] if limits else []),
            named,
        )

    def read_recorded(self, entries: dict[str, dict], log: Callable[[str], None]) -> None:
        """Record ``entries`` as they are (after the asked ones), dropping their tasks."""
        say = (lambda text: log(f"{self.suite.name}: {text}")) if self.named else log
        for spec, entry in entries.items():
            if (ENTRY, spec) in self.jobs:
                self.jobs.remove((ENTRY, spec))
            shown = verified(self.suite, entry, "recorded")
            record_entry(self.results, self.specs, spec, shown, say)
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
            shown = {**self.checks[spec], "about": entry["about"]}
            sample = self.samples[spec]
            shown["verified_episodes"] = sample
            shown["verification"] = verification_statement(len(self.suite.episodes), sample)
            record_entry(
                self.results, self.specs, spec, verified(self.suite, shown, "shipped"), say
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
            return partial(limits_task, run.suite, _max_steps(run.suite) + 1)
        if kind == CHECK:
            return partial(check_task, spec, run.suite, run.samples[spec], chunk)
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


def _max_steps(suite: Suite) -> int:
    return suite.config.max_steps


def _progress(enabled: bool, total: int, label: str, unit: str = "engine-step"):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    # disable=None: off where the output is not a terminal (a log file keeps no bar frames)
    return tqdm(total=total, desc=label, unit=unit, unit_scale=True, leave=False, disable=None)
