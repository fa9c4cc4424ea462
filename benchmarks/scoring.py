"""Scoring stored records: an entry's metrics from its per-episode columns on a suite (one
definition for isolators, bounds and kept results), and the check that an entry shown is what
its records say (:func:`stored_metrics_hold`, :func:`bound_checksum`)."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence

import numpy as np

from fdigym.benchmarks.storage import jsonable
from fdigym.benchmarks.suites import Suite
from fdigym.envs.config import EnvConfig
from fdigym.metrics import Outcome, metrics_of_episodes

#: The per-episode columns of an entry's ``episodes``.
EPISODE_COLUMNS = ("outcome", "declared", "delay", "t_end")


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
    config = suite.config
    return metrics_of_episodes(
        [e.faults for e in suite.episodes],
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


def bound_checksum(entry: Mapping, suite: Suite, version: str) -> str:
    """SHA-256 of a bound's metrics and episodes, the suite's digest and the fdigym version:
    a bound kept from an earlier run is shown only while its checksum holds."""
    body = {k: entry.get(k) for k in ("name", "status", "metrics", "episodes")}
    text = json.dumps(
        jsonable({"entry": body, "suite": suite.digest, "version": version}),
        sort_keys=True,
        separators=(",", ":"),
    )
    return hashlib.sha256(text.encode()).hexdigest()


def usable_bound(results: Mapping, name: str = "limit") -> dict | None:
    """The suite's bound ``name`` when it was computed (not failed, not skipped), else None."""
    entry = results.get("bounds", {}).get(name)
    return entry if entry is not None and entry.get("status") == "bound" else None


def declaration_columns(
    suite: Suite,
    config: EnvConfig,
    declares: Sequence[bool],
    component: Sequence[str],
    last: Sequence[int],
) -> dict[str, list]:
    """Per-episode columns of a rule that declares ``component`` at sample ``last`` where
    ``declares`` and watches to the end elsewhere (the limits), scored as an entry's."""
    outcome, declared, delay, t_end = [], [], [], []
    for e, yes, c, k in zip(suite.episodes, declares, component, last, strict=True):
        faults = e.faults
        if not yes:
            outcome.append((Outcome.MISSED if faults else Outcome.CORRECT_REJECTION).label)
            declared.append(None)
            delay.append(np.nan)
            t_end.append(config.episode_seconds)
            continue
        t = k * config.dt
        onset = e.onset
        if t < onset:
            outcome.append(Outcome.FALSE_ALARM.label)
            delay.append(np.nan)
        else:
            right = c in {f.component for f in faults}
            outcome.append((Outcome.CORRECT if right else Outcome.WRONG).label)
            delay.append(t - onset)
        declared.append(c)
        t_end.append(t)
    return episode_columns(outcome, declared, delay, t_end)
