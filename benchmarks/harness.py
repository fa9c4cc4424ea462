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
import multiprocessing
import os
import platform
import signal
import subprocess
import time
import traceback
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from fdigym import __version__, cache
from fdigym.benchmarks.formats import RESULTS_SCHEMA
from fdigym.benchmarks.limit import LIMITS, limit_bounds
from fdigym.benchmarks.registry import make_isolator
from fdigym.benchmarks.scoring import (
    EPISODE_COLUMNS,
    bound_checksum,
    column_metrics,
    episode_columns,
    stored_metrics_hold,
)
from fdigym.benchmarks.storage import load_results, locked, shorten, write_json_atomic
from fdigym.benchmarks.suites import Suite
from fdigym.envs.config import EnvConfig
from fdigym.envs.rollout import run_episodes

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
    isolator = make_isolator(spec, suite.env_kwargs)
    found_before = Counter(cache.SOURCES)
    stop = len(suite.episodes) if stop is None else stop
    episodes = suite.episodes[start:stop]
    parts = []
    for k in range(0, len(episodes), chunk):
        part = episodes[k : k + chunk]
        parts.append(
            run_episodes(
                isolator,
                [e.get("options", {}) for e in part],
                seed=[int(e["seed"]) for e in part],
                env_kwargs=suite.env_kwargs,
                progress=progress,
            )
        )
    steps = sum(p.engine_steps for p in parts)
    return {
        "name": getattr(isolator, "name", spec),
        "obs_mode": isolator.obs_mode,
        "episodes": episode_columns(
            np.concatenate([p.outcome for p in parts]),
            np.concatenate([p.declared for p in parts]),
            np.concatenate([p.delay for p in parts]),
            np.concatenate([p.t_end for p in parts]),
        ),
        "engine_steps": steps,
        "act_seconds": sum(p.us_per_engine_step * p.engine_steps for p in parts) / 1e6,
        "reset_seconds": sum(p.reset_seconds for p in parts),
        "calibrations": dict(Counter(cache.SOURCES) - found_before),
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


def machine_description() -> dict:
    """CPU, cores and library versions of this machine (for results and perf reports)."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "platform": platform.platform(),
    }


def git_commit() -> str | None:
    """The commit of the fdigym checkout, if it is one."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).parent,
            capture_output=True,
            text=True,
            timeout=5,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def describe_error(err: BaseException) -> str:
    """``Type: message`` of an exception, even one whose ``__str__`` raises; a message past
    :data:`fdigym.benchmarks.storage.MAX_ERROR_CHARS` is cut, saying how much was left out."""
    try:
        text = str(err)
    except Exception:  # a hostile __str__ must not kill the harness's own handler
        text = f"<unprintable {type(err).__name__}>"
    return shorten(f"{type(err).__name__}: {text}")


def _worker(task: Callable[..., dict], counter: Any, pipe: Any) -> None:
    """A watched job's process: run ``task``, then send its entry (or the failure) to the
    parent. It leads a process group of its own, so that whatever it starts ends with it."""
    try:
        os.setsid()
    except OSError:  # already a group leader: its group is still its own
        pass

    def progress(n: int) -> None:
        with counter.get_lock():
            counter.value += n

    try:
        entry = task(progress=progress)
    except BaseException as err:  # everything the isolator does wrong is a result
        entry = {
            "status": "failed",
            "error": describe_error(err),
            # The frames only: the message is stored once, in ``error``.
            "traceback": "".join(traceback.format_tb(err.__traceback__, limit=8)),
        }
    pipe.send(entry)
    pipe.close()


def _worker_context() -> Any:
    """Worker processes forked from a fork server that has imported the harness (and with it
    the compiled kernel) once: fast to start, and clean of the caller's threads (a plain fork
    after torch ran in the caller can deadlock the child in torch's thread pool)."""
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(["fdigym.benchmarks.harness"])
    return context


def _end_group(worker: Any) -> None:
    """Kill the worker and every process of its group (what a plugin started and left)."""
    if worker.pid is None:
        return
    try:
        os.killpg(worker.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    worker.join(5.0)


@dataclass
class _Job:
    """One watched worker process and what the parent knows of it."""

    worker: Any
    receive: Any
    counter: Any
    started: float
    reported: int = 0


def _start(context: Any, task: Callable[..., dict]) -> _Job:
    counter = context.Value("q", 0)
    receive, send = context.Pipe(duplex=False)
    worker = context.Process(target=_worker, args=(task, counter, send), daemon=True)
    worker.start()
    send.close()
    return _Job(worker, receive, counter, time.monotonic())


def _poll(job: _Job, time_limit_s: float | None, what: str) -> dict | None:
    """The job's entry once it has one (a result, or the failure that ended it); None while
    it runs."""
    entry = None
    if job.receive.poll(0):
        try:
            entry = job.receive.recv()
        except (EOFError, OSError):
            entry = _exit_failure(job, what)
    elif not job.worker.is_alive() and not job.receive.poll(0.2):
        entry = _exit_failure(job, what)
    elif time_limit_s is not None and time.monotonic() - job.started > time_limit_s:
        entry = {
            "status": "failed",
            "error": f"ran past its time limit of {time_limit_s:g} s (killed)",
        }
    return entry


def _exit_failure(job: _Job, what: str) -> dict:
    job.worker.join(5.0)
    code = job.worker.exitcode
    reason = (
        f"killed by signal {signal.Signals(-code).name}"
        if code is not None and code < 0
        else f"exited with status {code}"
    )
    return {"status": "failed", "error": f"{what}'s process {reason} before returning a result"}


def _finish(job: _Job) -> None:
    job.worker.join(5.0)
    job.receive.close()
    _end_group(job.worker)


def run_watched(
    tasks: Sequence[Callable[..., dict]],
    *,
    workers: int = 1,
    time_limit_s: float | None = None,
    progress: Callable[[int], None] | None = None,
    what: Sequence[str] | None = None,
) -> Iterator[tuple[int, dict]]:
    """``(k, entry)`` of each ``tasks[k](progress=...)`` (an isolator's or a bound's
    evaluation) as it ends, at most ``workers`` at a time, each in a worker process watched
    from here: a time limit per task enforced by killing the worker's process group, and
    exits, crashes, signals and hangs recorded as ``failed`` with the reason, whatever the
    task does to its own process (``sys.exit``, ``os._exit``, ignoring signals, changing
    directory, starting children). ``what[k]`` names task ``k`` in those reasons."""
    names = list(what) if what is not None else ["the isolator"] * len(tasks)
    context = _worker_context()
    waiting = list(range(len(tasks)))
    running: dict[int, _Job] = {}
    try:
        while waiting or running:
            while waiting and len(running) < max(int(workers), 1):
                k = waiting.pop(0)
                running[k] = _start(context, tasks[k])
            ended = None
            for k, job in running.items():
                if progress is not None and job.counter.value > job.reported:
                    progress(job.counter.value - job.reported)
                    job.reported = job.counter.value
                entry = _poll(job, time_limit_s, names[k])
                if entry is not None:
                    ended = k, entry
                    break
            if ended is None:
                time.sleep(0.1)
                continue
            _finish(running.pop(ended[0]))
            yield ended
    finally:
        for job in running.values():
            _finish(job)


def run_isolated(
    task: Callable[..., dict],
    *,
    time_limit_s: float | None = None,
    progress: Callable[[int], None] | None = None,
    what: str = "the isolator",
) -> dict:
    """``task(progress=...)`` in a watched worker process (:func:`run_watched`): its entry."""
    ((_, entry),) = run_watched([task], time_limit_s=time_limit_s, progress=progress, what=[what])
    return entry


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


def run_suite(
    suite: Suite,
    specs: Sequence[str],
    out_dir: str | Path,
    *,
    force: bool = False,
    progress_bar: bool = True,
    time_limit_s: float | None = 1800.0,
    log: Callable[[str], None] = print,
    chunk: int | None = None,
    bounds: bool = True,
    executor: Callable[..., dict] | None = None,
    workers: int | None = None,
    cost_hints: dict[str, float] | None = None,
) -> dict:
    """Evaluate isolators ``specs`` on ``suite``; write and return ``out_dir/results.json``.

    Each isolator runs in its own worker process, ``workers`` at a time (default: the
    machine's cores), and gets at most ``time_limit_s`` seconds (construction, calibration
    and the run); one that raises, returns bad actions, exits, crashes or runs out of time is
    recorded as failed, and the others go on. ``executor`` (default: those local workers)
    runs one isolator on the suite and returns its entry (:mod:`fdigym.benchmarks.executors`:
    ``ray``, which spreads each isolator's episodes). With ``bounds``, the suite's limits
    ``limit`` and ``limit@FA`` (:mod:`fdigym.benchmarks.limit`) are computed once, as a task
    beside the isolators under the same time limit, and kept under ``results["bounds"]``:
    never ranked. ``cost_hints`` (seconds per episode by spec, ``"the limits"`` for the
    limits) start the costliest first.

    Entries kept from an earlier run into ``out_dir`` are shown only verified: their metrics
    are recomputed from their stored episodes (``"origin": "kept"``, or ``"corrected"``
    where the stored metrics did not match), a bound only while its checksum holds. Results
    of another suite or another fdigym version are refused unless ``force``.
    """
    out_dir = Path(out_dir).resolve()  # before any isolator code runs (it may chdir)
    path = out_dir / "results.json"
    if path.is_dir():
        raise ValueError(f"{path} is a folder, not a results file; remove it or use another --out")
    with locked(out_dir):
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
        return _run_suite(
            suite,
            specs,
            path,
            previous,
            progress_bar,
            time_limit_s,
            log,
            chunk,
            bounds,
            None if executor in (None, evaluate_isolated) else executor,
            workers or os.cpu_count() or 1,
            dict(cost_hints or {}),
        )


def _run_suite(
    suite: Suite,
    specs: Sequence[str],
    path: Path,
    previous: dict | None,
    progress_bar: bool,
    time_limit_s: float | None,
    log: Callable[[str], None],
    chunk: int | None,
    bounds: bool,
    executor: Callable[..., dict] | None,
    workers: int,
    cost_hints: dict[str, float],
) -> dict:
    results = _results_header(suite, previous, log)
    todo = [spec for spec in specs if _to_run(results["isolators"].get(spec, {}), spec, log)]
    limits = bounds and any(results["bounds"].get(n, {}).get("status") != "bound" for n in LIMITS)
    # The costliest first (by the hints: seconds per episode elsewhere), so that the last to
    # end is a short one; the limits are a task like the others.
    names = sorted(
        [*todo, *([LIMITS_TASK] if limits else [])],
        key=lambda name: -cost_hints.get(name, math.inf),
    )
    steps = len(suite.episodes) * (_max_steps(suite) + 1)
    bar = _progress(progress_bar, steps * len(names), suite.name)
    if bar is not None and log is print:
        log = bar.write  # lines above the bar instead of through it
    tasks = [
        partial(_limits_task, suite, _max_steps(suite) + 1)
        if name == LIMITS_TASK
        else partial(evaluate, name, suite, chunk=chunk or CHUNK)
        for name in names
    ]
    try:
        if executor is None:  # local: watched worker processes, ``workers`` at a time
            ended = run_watched(
                tasks,
                workers=workers,
                time_limit_s=time_limit_s,
                progress=bar.update if bar else None,
                what=["the limits" if n == LIMITS_TASK else "the isolator" for n in names],
            )
        else:  # one isolator at a time, the executor spreading its episodes
            ended = (
                (
                    k,
                    run_isolated(
                        tasks[k],
                        time_limit_s=time_limit_s,
                        progress=bar.update if bar else None,
                        what="the limits",
                    )
                    if name == LIMITS_TASK
                    else executor(
                        name,
                        suite,
                        chunk=chunk or CHUNK,
                        time_limit_s=time_limit_s,
                        progress=bar.update if bar else None,
                    ),
                )
                for k, name in enumerate(names)
            )
        for k, entry in ended:
            if names[k] == LIMITS_TASK:
                _record_limits(suite, results, entry, log)
            else:
                _record(results, specs, names[k], entry, log)
            results["written"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
            write_json_atomic(path, results)
    finally:
        if bar:
            bar.close()
    write_json_atomic(path, results)  # the verified kept entries, even when nothing ran
    return json.loads(path.read_text())


def cost_per_episode(results: dict) -> dict[str, float]:
    """Seconds per episode of each computed entry of ``results`` (and of its limits, under
    :data:`LIMITS_TASK`): what :func:`run_suite` orders another suite's tasks by."""
    episodes = max(int(results["suite"]["episodes"]), 1)
    entries = {**results["isolators"], LIMITS_TASK: results.get("bounds", {}).get(LIMITS[0], {})}
    return {
        name: entry["timings"]["wall_s"] / episodes
        for name, entry in entries.items()
        if "wall_s" in entry.get("timings", {})
    }


def _to_run(done: dict, spec: str, log: Callable[[str], None]) -> bool:
    if done.get("origin") == "corrected":
        log(
            f"{spec}: stored metrics do not match its stored episodes (edited or damaged "
            "results file); rerunning it"
        )
        return True
    if done.get("status") == "ok":
        log(f"{spec}: done earlier, skipped (use --force to rerun)")
        return False
    return True


def _record(
    results: dict, specs: Sequence[str], spec: str, entry: dict, log: Callable[[str], None]
) -> None:
    """``entry`` into ``results``, the isolators kept in the order they were asked for."""
    entry["origin"] = "computed"
    entries = {**results["isolators"], spec: entry}
    order = [s for s in specs if s in entries] + [s for s in entries if s not in specs]
    results["isolators"] = {s: entries[s] for s in order}
    log(
        f"{spec}: {entry['status']}"
        + (f" ({shorten(entry['error'], 300)})" if "error" in entry else "")
    )


def _results_header(suite: Suite, previous: dict | None, log: Callable[[str], None]) -> dict:
    """A results file for ``suite``, keeping the verified entries and bounds of ``previous``
    (same suite and fdigym version: :func:`run_suite` refuses others)."""
    return {
        "schema": RESULTS_SCHEMA,
        "fdigym_version": __version__,
        "commit": git_commit(),
        "machine": machine_description(),
        "suite": {
            "name": suite.name,
            "digest": suite.digest,
            "episodes": len(suite.episodes),
            "deadline_s": suite.deadline_s,
            "env": {"id": suite.env_id, "kwargs": suite.env_kwargs},
        },
        "isolators": {
            spec: _verified(suite, entry)
            for spec, entry in (previous or {}).get("isolators", {}).items()
        },
        "bounds": {
            name: entry
            for name, entry in (previous or {}).get("bounds", {}).items()
            if _bound_holds(suite, name, entry, log)
        },
    }


def _verified(suite: Suite, entry: dict) -> dict:
    """A kept entry with its metrics recomputed from its stored episodes: ``origin``
    ``kept`` where they equal the stored ones, ``corrected`` where they did not (the
    recomputed ones replace them)."""
    if entry.get("status") != "ok":
        return {**entry, "origin": "kept"}
    if stored_metrics_hold(suite, entry):
        return {**entry, "origin": "kept"}
    try:
        metrics = column_metrics(suite, entry["episodes"], entry["metrics"]["us_per_engine_step"])
    except (KeyError, TypeError, ValueError):
        return {
            "status": "failed",
            "origin": "corrected",
            "error": "its stored episodes do not fit the suite (damaged results file)",
        }
    return {**entry, "metrics": metrics, "origin": "corrected"}


def _bound_holds(suite: Suite, name: str, entry: dict, log: Callable[[str], None]) -> bool:
    if entry.get("status") != "bound":
        return False  # a failed bound is tried again
    if entry.get("checksum") == bound_checksum(entry, suite, __version__):
        return True
    log(
        f"{name} bound: stored records do not match their checksum (edited or damaged); recomputing"
    )
    return False


def _record_limits(suite: Suite, results: dict, found: dict, log: Callable[[str], None]) -> None:
    """The limits' task's result into ``results``; a failure (time limit, memory, crash) is
    recorded for both, as for an isolator."""
    for name in LIMITS:
        entry = found["bounds"][name] if found["status"] == "bound" else dict(found)
        if entry["status"] == "bound":
            entry["timings"] = found["timings"]
            entry["checksum"] = bound_checksum(entry, suite, __version__)
            log(f"{name}: score {entry['metrics']['score']:.3f}")
        else:
            log(f"{name}: failed ({shorten(entry['error'], 300)})")
        results["bounds"][name] = entry


#: The name of the limits' task among an isolator's (never a spec: it has a space).
LIMITS_TASK = "the limits"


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
