"""Watched worker processes: each task (an isolator's evaluation, the limits, a check) runs in
a process of its own, started from a fork server, at most ``workers`` at a time, and is
watched from the parent: a time limit enforced by killing the worker's process group, and
exits, crashes, signals and hangs recorded as ``failed`` with the reason, whatever the task
does to its own process. A worker never outlives its parent: an interrupted parent kills its
workers' groups, and each worker watches a pipe only the parent holds, killing its own group
when the pipe closes (the parent gone, even by ``kill -9``)."""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from threadpoolctl import threadpool_limits

from fdigym.checks import shorten


def describe_error(err: BaseException) -> str:
    """``Type: message`` of an exception, even one whose ``__str__`` raises; a message past
    :data:`fdigym.checks.MAX_ERROR_CHARS` is cut, saying how much was left out."""
    try:
        text = str(err)
    except Exception:  # a hostile __str__ must not kill the harness's own handler
        text = f"<unprintable {type(err).__name__}>"
    return shorten(f"{type(err).__name__}: {text}")


def _watch_parent(alive: Any) -> None:
    """Kill this worker's process group once ``alive`` (a pipe whose other end only the
    parent holds) closes: the parent is gone, whatever ended it."""
    try:
        alive.recv()
    except (EOFError, OSError):
        pass
    os.killpg(os.getpgrp(), signal.SIGKILL)


def _worker(task: Callable[..., dict], counter: Any, pipe: Any, alive: Any) -> None:
    """A watched job's process: run ``task``, then send its entry (or the failure) to the
    parent. It leads a process group of its own, so that whatever it starts ends with it, and
    that group ends when the parent does (:func:`_watch_parent`)."""
    try:
        os.setsid()
    except OSError:  # already a group leader: its group is still its own
        pass
    threading.Thread(target=_watch_parent, args=(alive,), daemon=True).start()

    def progress(n: int) -> None:
        with counter.get_lock():
            counter.value += n

    # The workers share the cores: one BLAS/OpenMP thread each, or they oversubscribe them.
    threadpool_limits(1)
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


#: What the fork server imports once for every worker: the harness (and with it the compiled
#: kernel), the learned entries (torch, stable-baselines3) and MiniRocket's aeon, about 2-4 s
#: a worker would otherwise spend importing, and the kernels run once
#: (:mod:`fdigym.benchmarks.warmup`); a module that fails to import is left out.
PRELOAD = (
    "fdigym.benchmarks.harness",
    "fdigym.agents.pretrained",
    "fdigym.agents.rl",
    "aeon.transformations.collection.convolution_based",
    "fdigym.benchmarks.warmup",
)


def _worker_context() -> Any:
    """Worker processes forked from a fork server that has imported :data:`PRELOAD` once:
    fast to start, and clean of the caller's threads (a plain fork after torch ran in the
    caller can deadlock the child in torch's thread pool; importing it starts none)."""
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(list(PRELOAD))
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
    """One watched worker process and what the parent knows of it (``alive``: the end of
    the worker's watchdog pipe that only the parent holds)."""

    worker: Any
    receive: Any
    counter: Any
    started: float
    alive: Any
    reported: int = 0


def _start(context: Any, task: Callable[..., dict]) -> _Job:
    counter = context.Value("q", 0)
    receive, send = context.Pipe(duplex=False)
    watched, alive = context.Pipe(duplex=False)
    worker = context.Process(target=_worker, args=(task, counter, send, watched), daemon=True)
    worker.start()
    send.close()
    watched.close()
    return _Job(worker, receive, counter, time.monotonic(), alive)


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
    job.alive.close()


def _abandon(job: _Job) -> None:
    """End a job that is still running (the parent is stopping): its group killed now."""
    _end_group(job.worker)
    job.receive.close()
    job.alive.close()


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

    def fill() -> None:
        while waiting and len(running) < max(int(workers), 1):
            k = waiting.pop(0)
            running[k] = _start(context, tasks[k])

    try:
        while waiting or running:
            fill()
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
            fill()  # the next task starts before the caller records this one
            yield ended
    finally:
        for job in running.values():
            _abandon(job)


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
