"""The multi-fault track: every entry on the multi-fault suites (``fdigym/GE21Multi-v0``),
scored as declared sets (:func:`fdigym.metrics.set_metrics`), ranked by the worst suite's
score with paired bootstrap intervals, into ``multi_results.json`` and the track's section
of ``board.json``.

Single-fault entries run through :class:`fdigym.isolation.DeclareOnce` (their first
declaration stands), so the board shows what an isolator built for one fault loses when a
second one comes; entries that name sets (:data:`fdigym.benchmarks.registry.SET_ISOLATORS`,
or any isolator with a true ``declares_sets``) run as they are. The track's references, its
limit (:mod:`fdigym.benchmarks.set_limit`) and its two causal references
(:mod:`fdigym.benchmarks.causal_set_limit`; ``causal-set-limit`` is the line the track's
distance to the frontier is measured to), are computed per suite beside them and never
ranked.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from fdigym import __version__
from fdigym.benchmarks.causal_set_limit import CAUSAL_SET_LIMITS, causal_set_bound
from fdigym.benchmarks.formats import MULTI_ENV_ID
from fdigym.benchmarks.ranking import RESAMPLES, paired_resamples, percentile_interval, rank_groups
from fdigym.benchmarks.records import machine_description
from fdigym.benchmarks.registry import BUILTIN_ISOLATORS, SET_ISOLATORS, make_isolator
from fdigym.benchmarks.report import TIE_ODDS
from fdigym.benchmarks.seeds import replica_of
from fdigym.benchmarks.set_limit import SET_LIMIT, set_limit_bound
from fdigym.benchmarks.shipped import verification_sample, verification_statement
from fdigym.benchmarks.storage import jsonable, write_json_atomic
from fdigym.benchmarks.suites import DESIGNED_SUITES, MULTI_BOARD_SUITES, Suite, load_suite
from fdigym.benchmarks.workers import run_watched
from fdigym.envs.rollout import run_set_episodes
from fdigym.isolation import declares_sets, describe
from fdigym.metrics import SetTally, set_metrics, set_score_hits, set_tally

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
    isolator = make_isolator(spec, suite.task)
    records = run_set_episodes(
        isolator,
        [e.options for e in suite.episodes],
        seed=[e.seed for e in suite.episodes],
        env_kwargs=suite.env_kwargs,
        progress=progress,
    )
    declared = np.where(np.isnan(records.declared_at), None, np.round(records.declared_at, 6))
    metrics = suite_set_metrics(suite, declared.tolist(), records.us_per_engine_step)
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


def suite_set_metrics(suite: Suite, declared_at: list, us_per_engine_step: float) -> dict:
    """The set metrics of stored declaration times (``None``: never declared) on ``suite``:
    one definition for computed and shipped entries."""
    return set_metrics(
        [e.faults for e in suite.episodes],
        np.array([np.nan if d is None else d for d in declared_at], dtype=float).reshape(
            len(suite.episodes), -1
        ),
        us_per_engine_step,
        deadline_s=suite.deadline_s,
        sample_s=suite.config.dt,
        horizon_s=suite.config.episode_seconds,
    )


def recomputed(suite: Suite, entry: dict, origin: str) -> dict:
    """A shipped entry with its metrics recomputed from its declaration times (those shown):
    ``origin`` where they are the stored ones, ``corrected`` (the stored score kept as
    ``stored_score``) where they are not. Stored times are rounded to 1e-6 s, so the metrics
    of a run agree with those of its stored times to rounding (:func:`_agree`)."""
    metrics = jsonable(
        suite_set_metrics(suite, entry["declared_at"], entry["metrics"]["us_per_engine_step"])
    )
    if _agree(metrics, jsonable(entry["metrics"])):
        return {**entry, "metrics": metrics, "origin": origin}
    score = entry["metrics"].get("score")
    return {**entry, "metrics": metrics, "origin": "corrected", "stored_score": score}


def _agree(a: Any, b: Any) -> bool:
    """Whether two JSON values are equal, their numbers to a relative 1e-9."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_agree(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_agree(x, y) for x, y in zip(a, b, strict=True))
    numbers = (int, float)
    if isinstance(a, numbers) and isinstance(b, numbers) and not isinstance(a, bool):
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)
    return a == b


#: The track's references, the limit first: never ranked, each scored from its records.
TRACK_REFERENCES = (SET_LIMIT, *CAUSAL_SET_LIMITS)


def limit_task(suite: Suite, name: str, progress: Callable[[int], None] | None = None) -> dict:
    """The suite's reference ``name`` of :data:`TRACK_REFERENCES` (a worker's task; progress
    counted in engine-steps)."""
    steps = suite.config.max_steps
    told = None if progress is None else lambda n: progress(n * steps)
    if name == SET_LIMIT:
        return set_limit_bound(suite, told)
    return causal_set_bound(suite, name, told)


#: Kinds of the track's tasks: an entry on a suite, a suite's limit, and the check of a
#: shipped entry (a re-run of a sample of its episodes on every suite).
ENTRY, LIMIT, CHECK = "entry", "limit", "check"


def shipped_entries(
    suites: Sequence[Suite], specs: Sequence[str], document: dict | None
) -> dict[str, dict[str, dict]]:
    """Per built-in track entry not in ``specs``, its results on each of ``suites`` in the
    shipped track ``document``: read only from a document of this fdigym version whose suites
    have the same digests, and only for an entry that ran on all of them."""
    if document is None or document.get("fdigym") != __version__:
        return {}
    found = document["suites"]
    if any(found.get(s.name, {}).get("suite", {}).get("digest") != s.digest for s in suites):
        return {}
    return {
        name: {s.name: found[s.name]["isolators"][name] for s in suites}
        for name in track_entries()
        if name not in specs
        and all(found[s.name]["isolators"].get(name, {}).get("status") == "ok" for s in suites)
    }


def check_sets(
    spec: str,
    suites: Sequence[Suite],
    rows: dict[str, list[int]],
    progress: Callable[[int], None] | None = None,
) -> dict:
    """``spec`` on the episodes ``rows[suite]`` of each suite: their declaration times, to
    compare with the shipped ones (every episode runs with its own seed, so a part's records
    are the whole run's)."""
    found = {}
    for suite in suites:
        part = replace(suite, episodes=[suite.episodes[k] for k in rows[suite.name]])
        found[suite.name] = evaluate_sets(spec, part, progress)["declared_at"]
    return {"status": "ok", "declared_at": found}


def run_track(
    suites: Sequence[Suite],
    specs: Sequence[str],
    out: str | Path,
    *,
    workers: int | None = None,
    time_limit_s: float | None = 1800.0,
    progress_bar: bool = True,
    bounds: bool = True,
    shipped: dict | None = None,
) -> dict:
    """Every entry of ``specs`` on every suite, and with ``bounds`` each suite's references
    (:data:`TRACK_REFERENCES`), at most ``workers`` at a time (each in a watched worker: one
    that fails is recorded with its reason and the others go on); ``multi_results.json``
    written to ``out``. With a ``shipped`` track document, the built-in entries it holds for
    these suites (:func:`shipped_entries`) are read from it once a random sample of their
    episodes (:func:`~fdigym.benchmarks.shipped.verification_sample` of each suite) run again
    gives the same declarations; an entry that differs is computed. Returns the results by suite
    name (the references under ``"bounds"``)."""
    from tqdm.auto import tqdm

    readable = shipped_entries(suites, specs, shipped)
    samples = {
        name: {s.name: verification_sample(len(s.episodes), s.name, name) for s in suites}
        for name in readable
    }
    jobs = [(ENTRY, suite, spec) for suite in suites for spec in specs]
    jobs += [(LIMIT, s, name) for s in suites for name in TRACK_REFERENCES] if bounds else []
    jobs += [(CHECK, None, name) for name in readable]
    results = {s.name: {"suite": s.record(), "isolators": {}, "bounds": {}} for s in suites}
    # None where the bar is asked for: off where the output is not a terminal
    bar = tqdm(total=0, unit="engine-step", unit_scale=True, disable=None if progress_bar else True)
    try:
        redo = _run_jobs(jobs, suites, results, readable, samples, bar, workers, time_limit_s)
        if redo:
            again = [(ENTRY, suite, spec) for suite in suites for spec in redo]
            _run_jobs(again, suites, results, {}, {}, bar, workers, time_limit_s)
    finally:
        bar.close()
    order = [*specs, *readable]
    for found in results.values():  # in the order asked, whatever order they ended in
        found["isolators"] = {n: found["isolators"][n] for n in order if n in found["isolators"]}
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    document = {
        "schema": RESULTS_SCHEMA,
        "fdigym": __version__,
        "machine": machine_description(),
        "suites": results,
    }
    write_json_atomic(folder / RESULTS_FILE, document)
    return results


def _run_jobs(
    jobs: list[tuple[str, Suite | None, str]],
    suites: Sequence[Suite],
    results: dict,
    readable: dict[str, dict[str, dict]],
    samples: dict[str, dict[str, list[int]]],
    bar: Any,
    workers: int | None,
    time_limit_s: float | None,
) -> list[str]:
    """Run ``jobs`` in watched workers into ``results``: the shipped entries whose check
    failed (to compute)."""
    tasks, what, total = [], [], 0
    for kind, suite, spec in jobs:
        if kind == CHECK:
            tasks.append(partial(check_sets, spec, suites, samples[spec]))
            what.append(f"the check of shipped {spec}")
            total += sum(len(samples[spec][s.name]) * s.config.max_steps for s in suites)
            continue
        task = (
            partial(limit_task, suite, spec)
            if kind == LIMIT
            else partial(evaluate_sets, spec, suite)
        )
        tasks.append(task)
        what.append(f"{spec} on {suite.name}")
        total += len(suite.episodes) * suite.config.max_steps
    bar.total += total
    bar.refresh()
    redo = []
    for k, entry in run_watched(
        tasks,
        workers=workers or os.cpu_count() or 1,
        time_limit_s=time_limit_s,
        progress=bar.update,
        what=what,
    ):
        kind, suite, spec = jobs[k]
        if kind == CHECK:
            if _check_holds(entry, readable[spec], samples[spec]):
                for suite in suites:
                    shown = recomputed(suite, readable[spec][suite.name], "shipped")
                    sample = samples[spec][suite.name]
                    shown["verification"] = verification_statement(len(suite.episodes), sample)
                    results[suite.name]["isolators"][spec] = shown
            else:
                bar.write(f"shipped {spec} differs from a re-run of a sample: computing it")
                redo.append(spec)
            continue
        results[suite.name]["bounds" if kind == LIMIT else "isolators"][spec] = entry
        if entry["status"] not in ("ok", "bound"):
            bar.write(f"{what[k]}: failed: {entry.get('error')}")
    return redo


def _check_holds(entry: dict, shipped: dict[str, dict], rows: dict[str, list[int]]) -> bool:
    if entry.get("status") != "ok":
        return False
    return all(
        entry["declared_at"][name] == [found["declared_at"][k] for k in rows[name]]
        for name, found in shipped.items()
    )


def track_board(results: dict, suites: Sequence[Suite]) -> dict:
    """The track's board: per entry its score (with a paired bootstrap interval) on every
    suite, its worst, rank and rank group by the worst score (the worst taken per resample),
    and the track's rule; entries that failed anywhere are listed apart."""
    names = [
        n
        for n in results[suites[0].name]["isolators"]
        if all(results[s.name]["isolators"].get(n, {}).get("status") == "ok" for s in suites)
    ]
    samples, scores, references = [], {}, {n: {} for n in TRACK_REFERENCES}
    for suite in suites:
        suite_samples, scores[suite.name], cells = _score_suite(results[suite.name], suite, names)
        samples.append(suite_samples)
        for name, found in cells.items():
            references[name][suite.name] = found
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
        "limit": references[SET_LIMIT],
        "causal": {n: references[n] for n in CAUSAL_SET_LIMITS},
    }


def _score_suite(
    found: dict, suite: Suite, names: Sequence[str]
) -> tuple[np.ndarray, dict, dict[str, dict]]:
    """One suite of the board: the entries' resampled scores, their scores with intervals and
    rank groups, and each reference's cell (those the suite's results hold)."""
    entries = found["isolators"]
    bounds = {n: b for n, b in found.get("bounds", {}).items() if n in TRACK_REFERENCES}
    usable = [n for n, b in bounds.items() if b.get("status") == "bound"]
    tallies = [_tally(suite, entries[n]) for n in names] + [
        _tally(suite, bounds[n]) for n in usable
    ]
    hits, classes = zip(*(set_score_hits(t, suite.deadline_s) for t in tallies), strict=True)
    # The references' rows join the same resamples (the entries' draws do not depend on them).
    designed = suite.name in DESIGNED_SUITES
    resampled = paired_resamples(np.array(hits, dtype=float), classes[0], designed)
    point = [entries[n]["metrics"]["score"] for n in names]
    ranked = rank_groups(names, point, resampled[: len(names)])["entries"]
    cells = {n: {"failed": b.get("error")} for n, b in bounds.items() if n not in usable}
    for k, name in enumerate(usable, start=len(names)):
        row = resampled[k, :RESAMPLES]
        if name == SET_LIMIT:
            mine = [*tallies[: len(names)], tallies[k]]
            cells[name] = _limit_cell(bounds[name], mine, names, point, row, suite)
        else:
            cells[name] = _causal_cell(bounds[name], names, point, resampled[: len(names)], row)
    return resampled[: len(names)], ranked, cells


def _causal_cell(
    bound: dict,
    names: Sequence[str],
    scores: Sequence[float],
    samples: np.ndarray,
    row: np.ndarray,
) -> dict[str, Any]:
    """A causal reference on one suite: its score, the best entry's (replicas aside)
    distance below it, and the entries above it beyond chance, each with the paired 95 %
    bootstrap interval of its score minus the reference's (``samples``: the entries'
    resampled scores, ``row``: the reference's)."""
    m = bound["metrics"]
    shown = [k for k, n in enumerate(names) if replica_of(n) is None]
    above = {}
    for k in shown:
        interval = percentile_interval(samples[k, :RESAMPLES] - row)
        if interval[0] > 0.0:
            above[names[k]] = interval
    best = max(shown, key=lambda k: scores[k]) if shown else None
    return {
        **_reference_summary(m, row),
        "best": None if best is None else names[best],
        "distance": None if best is None else m["score"] - scores[best],
        "above": above,
    }


def _reference_summary(metrics: dict, samples: np.ndarray) -> dict[str, Any]:
    """A reference's cell on one suite from its set metrics and its resampled scores."""
    return {
        "score": metrics["score"],
        "ci95": percentile_interval(samples),
        "exact_set_accuracy": metrics["exact_set_accuracy"],
        "jaccard": metrics["jaccard"],
        "fault_recall": metrics["fault_recall"]["value"],
        "false_alarms_per_episode": metrics["false_alarms_per_episode"],
        "exact_by_kind": {k: v["value"] for k, v in metrics["exact_by_kind"].items()},
    }


def _tally(suite: Suite, entry: dict) -> SetTally:
    declared = np.array(entry["declared_at"], dtype=float)
    return set_tally([e.faults for e in suite.episodes], declared)


def _limit_cell(
    bound: dict,
    tallies: Sequence[SetTally],
    names: Sequence[str],
    scores: Sequence[float],
    samples: np.ndarray,
    suite: Suite,
) -> dict[str, Any]:
    """The limit on one suite (``tallies``: the entries', then the limit's) and whether it
    bounds: entries scoring above it, and per entry the episodes it got exact where the limit
    did not (``confidently``: where the limit chose its outcome at odds of
    :data:`~fdigym.benchmarks.report.TIE_ODDS` to 1 or more, which a bound would not lose)."""
    m = bound["metrics"]
    exact = [t.exact_within(suite.deadline_s) for t in tallies]
    confident = np.array([(o or 0.0) >= np.log(TIE_ODDS) for o in bound["log_odds"]])
    beaten = {n: e & ~exact[-1] for n, e in zip(names, exact, strict=False)}
    return {
        **_reference_summary(m, samples),
        "above": [n for n, x in zip(names, scores, strict=True) if x > m["score"] + 1e-12],
        "beaten_episodes": {n: int(b.sum()) for n, b in beaten.items() if b.any()},
        "confidently_beaten": {
            n: int((b & confident).sum()) for n, b in beaten.items() if (b & confident).any()
        },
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
