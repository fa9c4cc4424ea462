"""What a results file holds and how a finished task enters it: the header (suite, version,
commit, machine), the entries and bounds kept from an earlier run (shown only verified), an
isolator's or the limits' result recorded in the order the entries were asked for."""

from __future__ import annotations

import os
import platform
import subprocess
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from fdigym import __version__
from fdigym._blas import blas_kernels
from fdigym.benchmarks.formats import RESULTS_SCHEMA
from fdigym.benchmarks.references import LIMIT, REFERENCES
from fdigym.benchmarks.scoring import bound_checksum, column_metrics, stored_metrics_hold
from fdigym.benchmarks.suites import Suite
from fdigym.checks import shorten

#: The name of the limits' task among the isolators' (never a spec: it has a space).
LIMITS_TASK = "the limits"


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
        "blas": blas_kernels(),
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


def cost_per_episode(results: dict) -> dict[str, float]:
    """Seconds per episode of each computed entry of ``results`` (and of its limits, under
    :data:`LIMITS_TASK`): what :func:`run_suite` orders another suite's tasks by."""
    episodes = max(int(results["suite"]["episodes"]), 1)
    entries = {**results["isolators"], LIMITS_TASK: results.get("bounds", {}).get(LIMIT, {})}
    return {
        name: entry["timings"]["wall_s"] / episodes
        for name, entry in entries.items()
        if "wall_s" in entry.get("timings", {})
    }


def to_run(done: dict, spec: str, log: Callable[[str], None]) -> bool:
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


def record_entry(
    results: dict, specs: Sequence[str], spec: str, entry: dict, log: Callable[[str], None]
) -> None:
    """``entry`` into ``results``, the isolators kept in the order they were asked for."""
    entry.setdefault("origin", "computed")
    entries = {**results["isolators"], spec: entry}
    order = [s for s in specs if s in entries] + [s for s in entries if s not in specs]
    results["isolators"] = {s: entries[s] for s in order}
    log(
        f"{spec}: {entry['status']}"
        + (f" ({shorten(entry['error'], 300)})" if "error" in entry else "")
    )


def results_header(suite: Suite, previous: dict | None, log: Callable[[str], None]) -> dict:
    """A results file for ``suite``, keeping the verified entries and bounds of ``previous``
    (same suite and fdigym version: :func:`run_suite` refuses others)."""
    return {
        "schema": RESULTS_SCHEMA,
        "fdigym_version": __version__,
        "commit": git_commit(),
        "machine": machine_description(),
        "suite": suite.record(),
        # the episodes every entry's columns are of, with their faults: a report needs no suite
        "episodes": [e.to_dict() for e in suite.episodes],
        "isolators": {
            spec: verified(suite, entry)
            for spec, entry in (previous or {}).get("isolators", {}).items()
        },
        "bounds": {
            name: {**entry, "origin": "kept"}
            for name, entry in (previous or {}).get("bounds", {}).items()
            if bound_holds(suite, name, entry, log)
        },
    }


def verified(suite: Suite, entry: dict, origin: str = "kept") -> dict:
    """An entry read from a file (kept, shipped or recorded) with its metrics recomputed from
    its stored episodes: ``origin`` where they equal the stored ones, ``corrected`` where
    they did not (the recomputed ones replace them, and ``stored_score`` keeps what the file
    said)."""
    if entry.get("status") != "ok":
        return {**entry, "origin": origin}
    if stored_metrics_hold(suite, entry):
        return {**entry, "origin": origin}
    try:
        metrics = column_metrics(suite, entry["episodes"], entry["metrics"]["us_per_engine_step"])
    except (KeyError, TypeError, ValueError):
        return {
            "status": "failed",
            "origin": "corrected",
            "error": "its stored episodes do not fit the suite (damaged results file)",
        }
    stored = (entry.get("metrics") or {}).get("score")
    return {**entry, "metrics": metrics, "origin": "corrected", "stored_score": stored}


def bound_holds(suite: Suite, name: str, entry: dict, log: Callable[[str], None]) -> bool:
    if entry.get("status") != "bound":
        return False  # a failed bound is tried again
    if entry.get("checksum") == bound_checksum(entry, suite, __version__):
        return True
    log(
        f"{name} bound: stored records do not match their checksum (edited or damaged); recomputing"
    )
    return False


def record_limits(suite: Suite, results: dict, found: dict, log: Callable[[str], None]) -> None:
    """The limits' task's result into ``results``; a failure (time limit, memory, crash) is
    recorded for both, as for an isolator."""
    for name in REFERENCES:
        entry = found["bounds"][name] if found["status"] == "bound" else dict(found)
        if entry["status"] == "bound":
            entry["timings"] = found["timings"]
            entry["origin"] = "computed"
            entry["checksum"] = bound_checksum(entry, suite, __version__)
            log(f"{name}: score {entry['metrics']['score']:.3f}")
        else:
            log(f"{name}: failed ({shorten(entry['error'], 300)})")
        results["bounds"][name] = entry
