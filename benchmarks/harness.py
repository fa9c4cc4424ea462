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
import multiprocessing
import os
import platform
import signal
import subprocess
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fdigym import __version__
from fdigym.benchmarks.formats import RESULTS_SCHEMA
from fdigym.benchmarks.registry import make_isolator
from fdigym.benchmarks.storage import jsonable, load_results, locked, write_json_atomic
from fdigym.benchmarks.suites import Suite
from fdigym.envs.config import EnvConfig
from fdigym.envs.rollout import run_episodes
from fdigym.metrics import metrics_of_episodes

#: The per-episode columns of an entry's ``episodes``.
EPISODE_COLUMNS = ("outcome", "declared", "delay", "t_end")
#: Episodes per vector env by default (memory stays bounded for any suite size). Every episode
#: runs with its own seed, so the outcomes do not depend on the chunk size.
CHUNK = 4096


def episode_columns(
    outcome: Sequence, declared: Sequence, delay: Sequence[float], t_end: Sequence[float]
) -> dict[str, list]:
    """Per-episode records as columns (:data:`EPISODE_COLUMNS`, one list each, in suite
    order): a million episodes stay a few tens of MB and load in a second."""
    return {
        "outcome": [str(o) for o in outcome],
        "declared": [None if d is None else str(d) for d in declared],
        "delay": [None if x is None or np.isnan(x) else float(x) for x in delay],
        "t_end": [float(t) for t in t_end],
    }


def suite_metrics(
    suite: Suite,
    outcome: Sequence,
    declared: Sequence,
    delay: Sequence[float],
    t_end: Sequence[float],
    us_per_engine_step: float,
) -> dict:
    """The metrics of per-episode records on ``suite`` (its faults, deadline and timing)."""
    config = EnvConfig.from_kwargs(**suite.env_kwargs)
    return metrics_of_episodes(
        [e.get("options", {}) for e in suite.episodes],
        outcome,
        declared,
        delay,
        t_end,
        us_per_engine_step,
        deadline_s=suite.deadline_s,
        sample_s=config.dt,
        horizon_s=config.episode_seconds,
    )


def column_metrics(
    suite: Suite, columns: Mapping[str, Sequence], us_per_engine_step: float
) -> dict:
    """:func:`suite_metrics` of per-episode records stored as :func:`episode_columns`."""
    return suite_metrics(
        suite,
        columns["outcome"],
        columns["declared"],
        [np.nan if x is None else x for x in columns["delay"]],
        columns["t_end"],
        us_per_engine_step,
    )


def stored_metrics_hold(suite: Suite, entry: dict) -> bool:
    """Whether an ``ok`` entry's stored metrics are those of its stored episodes (an edited
    results file, or one whose episodes were lost, fails)."""
    try:
        episodes = entry["episodes"]
        if any(len(episodes[c]) != len(suite.episodes) for c in EPISODE_COLUMNS):
            return False
        metrics = entry["metrics"]
        again = column_metrics(suite, episodes, metrics["us_per_engine_step"])
    except (KeyError, TypeError, ValueError):
        return False
    return json.dumps(jsonable(again), sort_keys=True) == json.dumps(
        jsonable(metrics), sort_keys=True
    )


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
        "timings": {"wall_s": wall_s, "engine_steps": steps},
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
    """``Type: message`` of an exception, even one whose ``__str__`` raises."""
    try:
        text = str(err)
    except Exception:  # a hostile __str__ must not kill the harness's own handler
        text = f"<unprintable {type(err).__name__}>"
    return f"{type(err).__name__}: {text}"


def _worker(spec: str, suite: Suite, chunk: int, counter: Any, pipe: Any) -> None:
    """The isolator's process: evaluate, then send the entry (or the failure) to the parent."""

    def progress(n: int) -> None:
        with counter.get_lock():
            counter.value += n

    try:
        entry = evaluate(spec, suite, progress=progress, chunk=chunk)
    except BaseException as err:  # everything the isolator does wrong is a result
        entry = {
            "status": "failed",
            "error": describe_error(err),
            "traceback": traceback.format_exc(limit=8),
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


def evaluate_isolated(
    spec: str,
    suite: Suite,
    *,
    chunk: int = CHUNK,
    time_limit_s: float | None = None,
    progress: Callable[[int], None] | None = None,
) -> dict:
    """:func:`evaluate` in a worker process, watched from here: a time limit enforced by
    killing the worker, and exits, crashes, signals and hangs recorded as ``failed`` with the
    reason, whatever the isolator does to its own process (``sys.exit``, ``os._exit``,
    ignoring signals, changing directory)."""
    context = _worker_context()
    counter = context.Value("q", 0)
    receive, send = context.Pipe(duplex=False)
    worker = context.Process(target=_worker, args=(spec, suite, chunk, counter, send), daemon=True)
    worker.start()
    send.close()
    start, reported, entry = time.monotonic(), 0, None
    try:
        while entry is None:
            if receive.poll(0.2):
                try:
                    entry = receive.recv()
                except (EOFError, OSError):
                    break
            elif not worker.is_alive() and not receive.poll(0.2):
                break
            if progress is not None and counter.value > reported:
                progress(counter.value - reported)
                reported = counter.value
            if time_limit_s is not None and time.monotonic() - start > time_limit_s:
                worker.kill()
                worker.join()
                return {
                    "status": "failed",
                    "error": f"ran past its time limit of {time_limit_s:g} s (killed)",
                }
    finally:
        receive.close()
    worker.join(5.0)
    if entry is not None:
        return entry
    if worker.exitcode is None:
        worker.kill()
        worker.join()
    code = worker.exitcode
    reason = (
        f"killed by signal {signal.Signals(-code).name}"
        if code is not None and code < 0
        else f"exited with status {code}"
    )
    return {
        "status": "failed",
        "error": f"the isolator's process {reason} before returning a result",
    }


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
) -> dict:
    """Evaluate isolators ``specs`` on ``suite``; write and return ``out_dir/results.json``.

    Each isolator runs in its own worker process (:func:`evaluate_isolated`) and gets at most
    ``time_limit_s`` seconds (construction, calibration and the run); one that raises,
    returns bad actions, exits, crashes or runs out of time is recorded as failed, and the
    others go on. ``executor`` (default :func:`evaluate_isolated`) runs one isolator on the
    suite and returns its entry (:mod:`fdigym.benchmarks.executors`: ``ray``).
    With ``bounds``, the suite's ``genie`` bound (:mod:`fdigym.benchmarks.genie`) is computed
    once and kept under ``results["bounds"]``: never ranked.
    """
    out_dir = Path(out_dir).resolve()  # before any isolator code runs (it may chdir)
    path = out_dir / "results.json"
    with locked(out_dir):
        previous = None if force else load_results(path)
        if previous is not None and previous["suite"]["digest"] != suite.digest:
            raise ValueError(
                f"{path} holds results of suite {previous['suite']['name']!r} (another "
                f"digest); use another --out for suite {suite.name!r}, or --force to replace them"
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
            executor or evaluate_isolated,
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
    executor: Callable[..., dict],
) -> dict:
    results = _results_header(suite, previous)
    steps_per_episode = _max_steps(suite)
    for spec in specs:
        done = results["isolators"].get(spec, {})
        if done.get("status") == "ok" and not stored_metrics_hold(suite, done):
            log(
                f"{spec}: stored metrics do not match its stored episodes (edited or damaged "
                "results file); rerunning it"
            )
            done = {}
        if done.get("status") == "ok":
            log(f"{spec}: done earlier, skipped (use --force to rerun)")
            continue
        bar = _progress(progress_bar, len(suite.episodes) * (steps_per_episode + 1), spec)
        try:
            entry = executor(
                spec,
                suite,
                chunk=chunk or CHUNK,
                time_limit_s=time_limit_s,
                progress=bar.update if bar else None,
            )
        finally:
            if bar:
                bar.close()
        results["isolators"][spec] = entry
        results["written"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        write_json_atomic(path, results)
        log(f"{spec}: {entry['status']}" + (f" ({entry['error']})" if "error" in entry else ""))
    if bounds and "genie" not in results["bounds"]:
        _add_genie(suite, results, path, progress_bar, log)
    return json.loads(path.read_text()) if path.exists() else results


def _results_header(suite: Suite, previous: dict | None) -> dict:
    """A results file for ``suite``, keeping the entries and bounds of ``previous`` when it
    holds the same suite and fdigym version."""
    same = (
        previous is not None
        and previous["suite"]["digest"] == suite.digest
        and previous.get("fdigym_version") == __version__
    )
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
        "isolators": dict(previous["isolators"]) if same else {},
        "bounds": dict(previous.get("bounds", {})) if same else {},
    }


def _add_genie(
    suite: Suite, results: dict, path: Path, progress_bar: bool, log: Callable[[str], None]
) -> None:
    """Compute the genie bound of ``suite`` into ``results`` and write them."""
    from fdigym.benchmarks.genie import genie_bound

    bar = _progress(progress_bar, len(suite.episodes), "genie bound", unit="episode")
    results["bounds"]["genie"] = genie_bound(suite, progress=bar.update if bar else None)
    if bar:
        bar.close()
    write_json_atomic(path, results)
    log(f"genie bound: score {results['bounds']['genie']['metrics']['score']:.3f}")


def _max_steps(suite: Suite) -> int:
    return EnvConfig.from_kwargs(**suite.env_kwargs).max_steps


def _progress(enabled: bool, total: int, label: str, unit: str = "engine-step"):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=label, unit=unit, unit_scale=True, leave=False)
