"""Where an isolator's episodes run: ``local`` (one worker process per isolator, watched by
the harness: :func:`fdigym.benchmarks.evaluation.evaluate_isolated`) or ``ray`` (tasks of
(isolator, chunk of episodes) on a Ray cluster, :class:`RayExecutor`).

Both return the same entry of ``results.json``: every episode runs with its own seed, so the
per-episode records do not depend on how the suite is split. Failures behave alike: an
isolator that raises, exits, crashes or runs past the time limit is recorded as ``failed``
with the reason, and the other isolators go on. Ray is an optional extra (``pip install
fdigym[ray]``); workers need only the installed package (and, for ``module:Class`` plugins,
the project folders on the driver's path, passed to local workers as ``PYTHONPATH``).
"""

from __future__ import annotations

import os
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from fdigym.benchmarks.evaluation import CHUNK, entry_from_parts, evaluate_isolated, run_part
from fdigym.benchmarks.suites import Suite
from fdigym.benchmarks.workers import describe_error

EXECUTORS = ("local", "ray")


def _part_task(spec: str, part: Suite, chunk: int) -> dict:
    """One Ray task: the isolator on a part of a suite (only its episodes travel, so a
    worker's memory is bounded by the chunk, whatever the suite's size)."""
    return run_part(spec, part, chunk=chunk)


def project_paths() -> list[str]:
    """The folders a worker needs on its import path to import what the driver imports from
    outside the installed packages (``module:Class`` plugins): the current folder, every
    ``PYTHONPATH`` entry, and the driver's other path entries inside the current folder."""
    here = Path.cwd().resolve()
    paths = [str(here)]
    for entry in os.environ.get("PYTHONPATH", "").split(os.pathsep):
        if entry and Path(entry).is_dir():
            paths.append(str(Path(entry).resolve()))
    for entry in sys.path:
        if entry and Path(entry).is_dir() and Path(entry).resolve().is_relative_to(here):
            paths.append(str(Path(entry).resolve()))
    return list(dict.fromkeys(paths))


@dataclass
class RayExecutor:
    """Run each isolator as Ray tasks of ``chunk`` episodes, on the cluster at ``address``
    (``None``: a local instance with ``workers`` CPUs, all of the machine's by default)."""

    address: str | None = None
    workers: int | None = None

    def start(self) -> None:
        """Connect to (or start) Ray once."""
        import ray

        if ray.is_initialized():
            return
        _check_reachable(self.address)
        try:
            ray.init(
                address=self.address,
                num_cpus=self.workers if self.address is None else None,
                include_dashboard=False,
                log_to_driver=False,
                configure_logging=False,
                runtime_env={"env_vars": {"PYTHONPATH": os.pathsep.join(project_paths())}},
            )
        except Exception as err:  # Ray raises a bare Exception when a node's start-up times out
            first = str(err).splitlines()[0] if str(err) else type(err).__name__
            where = "start a local Ray node" if self.address is None else "join a Ray cluster"
            raise ValueError(f"--address {self.address!r}: cannot {where} ({first})") from None

    def __call__(
        self,
        spec: str,
        suite: Suite,
        *,
        chunk: int = CHUNK,
        time_limit_s: float | None = None,
        progress: Callable[[int], None] | None = None,
    ) -> dict:
        """The entry of ``spec`` on ``suite``, its chunks run as tasks."""
        import ray

        self.start()
        started = time.monotonic()
        remote = ray.remote(max_retries=0, num_cpus=1)(_part_task)
        n = len(suite.episodes)
        ranges = [(a, min(a + chunk, n)) for a in range(0, n, chunk)]
        index = {
            remote.remote(spec, replace(suite, episodes=suite.episodes[a:b]), chunk): k
            for k, (a, b) in enumerate(ranges)
        }
        pending, parts = list(index), [None] * len(ranges)
        steps = _steps_per_episode(suite)
        while pending:
            left = None if time_limit_s is None else time_limit_s - (time.monotonic() - started)
            ready, pending = ray.wait(
                pending, num_returns=1, timeout=None if left is None else max(left, 0.0)
            )
            if not ready:
                _cancel(pending)
                return {
                    "status": "failed",
                    "error": f"ran past its time limit of {time_limit_s:g} s (tasks cancelled)",
                }
            k = index[ready[0]]
            try:
                parts[k] = ray.get(ready[0])
            except Exception as err:
                _cancel(pending)
                return {"status": "failed", "error": _task_error(err)}
            if progress is not None:
                a, b = ranges[k]
                progress((b - a) * steps)
        return entry_from_parts(suite, parts, time.monotonic() - started)


def _check_reachable(address: str | None) -> None:
    """``ValueError`` when ``host:port`` has nothing listening (Ray itself would report a
    misleading authentication error); other forms (``auto``, ``ray://``) are left to Ray."""
    if address is None or address == "auto" or "://" in address:
        return
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"--address {address!r} must be host:port, auto or ray://host:port")
    try:
        socket.create_connection((host, int(port)), timeout=5.0).close()
    except OSError as err:
        reason = err.strerror or type(err).__name__
        raise ValueError(
            f"--address {address!r}: no Ray cluster answers there ({reason}); start one with "
            "`ray start --head`, or leave --address out to run a local instance"
        ) from None


def _steps_per_episode(suite: Suite) -> int:
    return suite.config.max_steps + 1


def _cancel(refs: list) -> None:
    import ray

    for ref in refs:
        ray.cancel(ref, force=True)


def _task_error(err: BaseException) -> str:
    """The reason a task failed: the isolator's own exception where Ray carries it, else what
    happened to its worker."""
    import ray.exceptions

    if isinstance(err, ray.exceptions.RayTaskError):
        cause = getattr(err, "cause", None)
        if cause is not None:
            return describe_error(cause)
    if isinstance(err, ray.exceptions.WorkerCrashedError):
        return "the isolator's Ray worker died before returning a result (exited or crashed)"
    return describe_error(err)


def make_executor(name: str, address: str | None = None, workers: int | None = None) -> Any:
    """The executor ``name`` (one of :data:`EXECUTORS`)."""
    if name == "local":
        if address is not None:
            raise ValueError("--address needs --executor ray")
        return evaluate_isolated
    if name == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise ValueError("--executor ray needs Ray: pip install 'fdigym[ray]'") from None
        return RayExecutor(address=address, workers=workers)
    raise ValueError(f"--executor {name!r} is not one of {list(EXECUTORS)}")
