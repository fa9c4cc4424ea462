"""The multi-fault track: every entry on the multi-fault suites (``fdigym/GE21Multi-v0``),
scored as declared sets (:func:`fdigym.metrics.set_metrics`), ranked by the worst suite's
score with paired bootstrap intervals, into ``multi_results.json`` and the track's section
of ``board.json``.

Single-fault entries run through :class:`fdigym.isolation.DeclareOnce` (their first
declaration stands), so the board shows what an isolator built for one fault loses when a
second one comes; entries that name sets (:data:`fdigym.benchmarks.registry.SET_ISOLATORS`,
or any isolator with a true ``declares_sets``) run as they are.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from fdigym import __version__
from fdigym.benchmarks.formats import MULTI_ENV_ID
from fdigym.benchmarks.ranking import RESAMPLES, SEED, rank_groups
from fdigym.benchmarks.registry import BUILTIN_ISOLATORS, SET_ISOLATORS, make_isolator
from fdigym.benchmarks.storage import write_json_atomic
from fdigym.benchmarks.suites import MULTI_BOARD_SUITES, Suite, load_suite
from fdigym.benchmarks.workers import run_watched
from fdigym.envs.rollout import run_set_episodes
from fdigym.intervals import resampled_scores
from fdigym.isolation import declares_sets, describe
from fdigym.metrics import set_metrics, set_score_hits, set_tally

RESULTS_SCHEMA = "fdigym.multi-results/1"
RESULTS_FILE = "multi_results.json"
#: The track's primary score, as ``board.json`` and the README state it.
SCORE_RULE = (
    "score: the exact-set accuracy at the deadline (every fault's component declared within "
    "5 s of its own onset, nothing declared while not faulty) averaged over the kinds of "
    "episode present (fault free, single, actuator pair, sensor pair, mixed pair); the board "
    "ranks by the worst suite's score"
)


def track_entries() -> list[str]:
    """The track's entries: every built-in single-fault entry, then the set isolators."""
    return [*BUILTIN_ISOLATORS, *SET_ISOLATORS]


def track_suites(names: Sequence[str] = MULTI_BOARD_SUITES) -> list[Suite]:
    """The track's suites, by built-in name or suite file (:func:`load_suite`); a suite of
    another env than ``fdigym/GE21Multi-v0`` is refused, naming what the track runs."""
    suites = [load_suite(name) for name in names]
    for suite in suites:
        if suite.env_id != MULTI_ENV_ID:
            raise ValueError(
                f"suite {suite.name!r} is a single-fault suite ({suite.env_id}): the multi "
                f"track runs {', '.join(MULTI_BOARD_SUITES)} or a {MULTI_ENV_ID} suite file"
            )
    return suites


def evaluate_sets(spec: str, suite: Suite, progress: Callable[[int], None] | None = None) -> dict:
    """One entry on one multi-fault suite: its per-episode declaration times, metrics and
    what it is (a worker's task)."""
    begin = time.perf_counter()
    isolator = make_isolator(spec, suite.env_kwargs)
    records = run_set_episodes(
        isolator,
        [e.options for e in suite.episodes],
        seed=[e.seed for e in suite.episodes],
        env_kwargs=suite.env_kwargs,
        progress=progress,
    )
    metrics = set_metrics(
        [e.faults for e in suite.episodes],
        records.declared_at,
        records.us_per_engine_step,
        deadline_s=suite.deadline_s,
        sample_s=suite.config.dt,
        horizon_s=suite.config.episode_seconds,
    )
    declared = np.where(np.isnan(records.declared_at), None, np.round(records.declared_at, 6))
    return {
        "status": "ok",
        "name": isolator.name,
        "about": describe(isolator),
        "adapter": not declares_sets(isolator),
        "declared_at": declared.tolist(),
        "metrics": metrics,
        "engine_steps": records.engine_steps,
        "reset_seconds": records.reset_seconds,
        "wall_s": time.perf_counter() - begin,
    }


def run_track(
    suites: Sequence[Suite],
    specs: Sequence[str],
    out: str | Path,
    *,
    workers: int | None = None,
    time_limit_s: float | None = 1800.0,
    progress_bar: bool = True,
) -> dict:
    """Every entry of ``specs`` on every suite, at most ``workers`` at a time (each in a
    watched worker: one that fails is recorded with its reason and the others go on);
    ``multi_results.json`` written to ``out``. Returns the results by suite name."""
    from tqdm.auto import tqdm

    jobs = [(suite, spec) for suite in suites for spec in specs]
    total = sum(len(s.episodes) * s.config.max_steps for s, _ in jobs)
    bar = tqdm(total=total, unit="engine-step", unit_scale=True, disable=not progress_bar)
    tasks = [partial(evaluate_sets, spec, suite) for suite, spec in jobs]
    what = [f"{spec} on {suite.name}" for suite, spec in jobs]
    results = {s.name: {"suite": _suite_header(s), "isolators": {}} for s in suites}
    try:
        for k, entry in run_watched(
            tasks,
            workers=workers or os.cpu_count() or 1,
            time_limit_s=time_limit_s,
            progress=bar.update,
            what=what,
        ):
            suite, spec = jobs[k]
            results[suite.name]["isolators"][spec] = entry
            if entry["status"] != "ok":
                bar.write(f"{what[k]}: failed: {entry.get('error')}")
    finally:
        bar.close()
    for found in results.values():  # in the order asked, whatever order they ended in
        found["isolators"] = {n: found["isolators"][n] for n in specs if n in found["isolators"]}
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    document = {"schema": RESULTS_SCHEMA, "fdigym": __version__, "suites": results}
    write_json_atomic(folder / RESULTS_FILE, document)
    return results


def _suite_header(suite: Suite) -> dict:
    return {
        "name": suite.name,
        "digest": suite.digest,
        "env": {"id": suite.env_id, "kwargs": suite.env_kwargs},
        "deadline_s": suite.deadline_s,
        "episodes": len(suite.episodes),
    }


def track_board(results: dict, suites: Sequence[Suite]) -> dict:
    """The track's board: per entry its score (with a paired bootstrap interval) on every
    suite, its worst, rank and rank group by the worst score (the worst taken per resample),
    and the track's rule; entries that failed anywhere are listed apart."""
    names = [
        n
        for n in results[suites[0].name]["isolators"]
        if all(results[s.name]["isolators"].get(n, {}).get("status") == "ok" for s in suites)
    ]
    samples, scores = [], {}
    for suite in suites:
        entries = results[suite.name]["isolators"]
        hits, classes = [], None
        for name in names:
            declared = np.array(entries[name]["declared_at"], dtype=float)
            tally = set_tally([e.faults for e in suite.episodes], declared)
            hit, classes = set_score_hits(tally, suite.deadline_s)
            hits.append(hit)
        suite_samples = resampled_scores(np.array(hits, dtype=float), classes, RESAMPLES, SEED)
        samples.append(suite_samples)
        point = [entries[n]["metrics"]["score"] for n in names]
        scores[suite.name] = rank_groups(names, point, suite_samples)["entries"]
    worst = {n: min(scores[s.name][n]["score"] for s in suites) for n in names}
    order = sorted(names, key=lambda n: -worst[n])
    index = [names.index(n) for n in order]
    ranking = rank_groups(order, [worst[n] for n in order], np.min(samples, axis=0)[index])
    first = results[suites[0].name]["isolators"]
    rows = [
        {
            "rank": k + 1,
            "entry": name,
            "family": first[name]["about"]["family"],
            "adapter": first[name]["adapter"],
            "worst": ranking["entries"][name],
            "suites": {
                s.name: _suite_cell(results[s.name]["isolators"][name], scores[s.name][name])
                for s in suites
            },
        }
        for k, name in enumerate(order)
    ]
    failed = {
        s.name: {
            n: e.get("error")
            for n, e in results[s.name]["isolators"].items()
            if e.get("status") != "ok"
        }
        for s in suites
    }
    return {
        "suites": [s.name for s in suites],
        "rule": SCORE_RULE,
        "groups_rule": ranking["rule"],
        "rows": rows,
        "failed": {s: f for s, f in failed.items() if f},
    }


def _suite_cell(entry: dict, ranked: dict) -> dict[str, Any]:
    m = entry["metrics"]
    return {
        "score": m["score"],
        "ci95": ranked["ci95"],
        "exact_set_accuracy": m["exact_set_accuracy"],
        "jaccard": m["jaccard"],
        "fault_recall": m["fault_recall"]["value"],
        "false_alarms_per_episode": m["false_alarms_per_episode"],
        "fault_free_false_alarm_rate": m["fault_free_false_alarm_rate"],
        "exact_by_kind": {k: v["value"] for k, v in m["exact_by_kind"].items()},
        "recall_by_kind": {k: v["value"] for k, v in m["recall_by_kind"].items()},
        "delays_s": {k: v["median"] for k, v in m["delays_s"].items()},
        "us_per_engine_step": m["us_per_engine_step"],
    }
