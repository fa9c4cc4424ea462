"""The user's loop in seconds: :func:`check` an isolator against the protocol on a few
episodes (every problem named), :func:`evaluate` an isolator (an object or a spec) on a suite
in memory (its metrics; no files, no shipped entries, no references), what ``fdigym check``
and ``fdigym bench --quick`` print. The full board stays the default of ``fdigym bench``."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from fdigym.benchmarks.formats import MULTI_ENV_ID
from fdigym.benchmarks.multi_track import suite_set_metrics
from fdigym.benchmarks.ranking import score_interval
from fdigym.benchmarks.registry import make_isolator
from fdigym.benchmarks.scoring import suite_metrics
from fdigym.benchmarks.suites import DESIGNED_SUITES, Suite, builtin_suite, load_suite
from fdigym.envs.config import OBS_MODES
from fdigym.envs.ge21 import COMPONENTS
from fdigym.envs.rollout import run_episodes, run_set_episodes
from fdigym.envs.task import Task
from fdigym.isolation import Isolator, declares_sets, describe

#: The suite ``fdigym bench --quick`` scores on: a development suite (never the board's), its
#: first :data:`QUICK_EPISODES` episodes.
QUICK_SUITE = "standard/dev"
QUICK_EPISODES = 700
#: The onset and size of the check's faults: one large bias per component, 2 s in.
CHECK_ONSET_S, CHECK_MAGNITUDE = 2.0, 0.1


def evaluate(
    isolator: Isolator | str,
    suite: Suite | str = QUICK_SUITE,
    *,
    size: int | None = None,
    progress: Callable[[int], None] | None = None,
) -> dict:
    """The metrics of ``isolator`` (an isolator, or a spec that
    :func:`~fdigym.benchmarks.registry.make_isolator` builds for the suite's task) on
    ``suite`` (a :class:`~fdigym.benchmarks.suites.Suite`, a built-in's name or a suite file's
    path; ``size``: a built-in's first episodes), computed in memory as the board computes an
    entry's: ``score`` and its 95 % interval ``score_ci95`` (the board's), the balanced
    accuracy, false alarms, delays and their ``intervals`` (a multi-fault suite: the set
    metrics, with their own ``ci95``)."""
    if isinstance(suite, str):
        suite = builtin_suite(suite, size) if size is not None else load_suite(suite)
    if isinstance(isolator, str):
        isolator = make_isolator(isolator, suite.task)
    options, seeds = [e.options for e in suite.episodes], [e.seed for e in suite.episodes]
    if suite.env_id == MULTI_ENV_ID:
        found = run_set_episodes(
            isolator, options, seed=seeds, env_kwargs=suite.env_kwargs, progress=progress
        )
        declared = np.where(np.isnan(found.declared_at), None, found.declared_at)
        return suite_set_metrics(suite, declared.tolist(), found.us_per_engine_step)
    found = run_episodes(
        isolator, options, seed=seeds, env_kwargs=suite.env_kwargs, progress=progress
    )
    metrics = suite_metrics(
        suite, found.outcome, found.declared, found.delay, found.t_end, found.us_per_engine_step
    )
    columns = {"outcome": found.outcome, "declared": found.declared, "delay": found.delay}
    if suite.name not in DESIGNED_SUITES:
        metrics["score_ci95"] = score_interval(suite.episodes, columns, suite.deadline_s)
    return metrics


@dataclass
class CheckReport:
    """What :func:`check` found: ``problems`` (each breaks the protocol or the board's
    reproducibility; none means the isolator can go on the board), ``notes`` (what it did on
    the check's episodes) and the seconds each step took."""

    name: str
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return not self.problems

    def text(self) -> str:
        """The report as lines for a terminal."""
        lines = [f"fdigym check {self.name}: {'passed' if self.passed else 'FAILED'}"]
        lines += [f"  problem: {p}" for p in self.problems]
        lines += [f"  {n}" for n in self.notes]
        lines.append("  seconds: " + ", ".join(f"{k} {v:.1f}" for k, v in self.seconds.items()))
        return "\n".join(lines)


def check_episodes(task: Task) -> list[dict]:
    """The check's episodes: one large bias on each component, then as many fault-free
    engines, across the operating envelope (reset options, seeded ``0, 1, ...``)."""
    points = np.linspace(3.0, 9.0, len(COMPONENTS))
    bias = {"shape": "bias", "magnitude": CHECK_MAGNITUDE, "onset": CHECK_ONSET_S}
    faulty = [
        {"operating_point": float(op), "faults": [{"component": c, **bias}]}
        for op, c in zip(points, COMPONENTS, strict=True)
    ]
    return faulty + [{"operating_point": float(op), "faults": []} for op in points]


def check(
    isolator: Isolator | str,
    task: Task | None = None,
    build: Callable[[], Isolator] | None = None,
) -> CheckReport:
    """Check ``isolator`` (or the spec that builds it for ``task``, the defaults' by
    default) as the board will run it: the protocol's attributes and their values, its
    ``family`` and model card, its actions on the check's episodes (:func:`check_episodes`),
    the same records when run again (a fresh build, from ``build`` where given) and the same
    records of an episode whatever the other rows of its batch. Every problem is named;
    nothing raised by the isolator escapes."""
    task = Task.of(task)
    spec = isolator if isinstance(isolator, str) else None
    report = CheckReport(spec or str(getattr(isolator, "name", type(isolator).__name__)))
    begin = time.perf_counter()
    if spec is not None:
        build = build or (lambda: make_isolator(spec, task))
        try:
            isolator = build()
        except Exception as err:  # a plugin may raise anything: named, not raised
            report.problems.append(f"building it raised {type(err).__name__}: {err}")
            return report
    report.seconds["build"] = time.perf_counter() - begin
    report.problems += _attribute_problems(isolator)
    if report.problems:
        return report
    suite = Suite(
        "check",
        dict(task.env_kwargs),
        [{"seed": k, "options": o} for k, o in enumerate(check_episodes(task))],
        false_alarms=task.false_alarms,
        deadline_s=task.deadline_s,
    )
    first = _run(isolator, suite, report, "run")
    if first is None:
        return report
    report.notes.append(_behaviour(first, suite))
    again = _run(build() if build else isolator, suite, report, "run again")
    if again is not None and not _same(first, again):
        report.problems.append(
            "a second run of the same episodes gave other records: an entry's records must "
            "be a function of its episodes (seed the isolator's randomness from reset's seed)"
        )
    half = replace(suite, episodes=suite.episodes[::2])
    alone = _run(build() if build else isolator, half, report, "run a subset")
    if alone is not None and not _same(alone, _rows(first, slice(None, None, 2))):
        report.problems.append(
            "an episode's records changed with the other episodes of its batch: a row's "
            "actions must depend only on its own observations (the board runs episodes in "
            "chunks of any size)"
        )
    return report


def _attribute_problems(isolator: Any) -> list[str]:
    problems = []
    for attribute in ("name", "obs_mode"):
        if not isinstance(getattr(isolator, attribute, None), str):
            problems.append(f"{attribute}={getattr(isolator, attribute, None)!r}: a string")
    for method in ("reset", "act"):
        if not callable(getattr(isolator, method, None)):
            problems.append(f"no {method}() method")
    mode = getattr(isolator, "obs_mode", None)
    if isinstance(mode, str) and mode not in OBS_MODES:
        problems.append(f"obs_mode={mode!r} is not one of {list(OBS_MODES)}")
    point = getattr(isolator, "observe_operating_point", False)
    if not isinstance(point, (bool, np.bool_)):
        problems.append(f"observe_operating_point={point!r}: True or False")
    try:
        describe(isolator)
    except Exception as err:  # the family's or the model card's own error
        problems.append(f"{type(err).__name__}: {err}")
    return problems


def _run(isolator: Isolator, suite: Suite, report: CheckReport, what: str) -> Any:
    begin = time.perf_counter()
    options, seeds = [e.options for e in suite.episodes], [e.seed for e in suite.episodes]
    runner = run_set_episodes if declares_sets(isolator) else run_episodes
    try:
        found = runner(isolator, options, seed=seeds, env_kwargs=suite.env_kwargs)
    except Exception as err:  # its reset's or act's error, or the harness's on its actions
        report.problems.append(f"{what}: {type(err).__name__}: {err}")
        return None
    report.seconds[what] = time.perf_counter() - begin
    return found


def _rows(records: Any, rows: slice) -> dict:
    columns = ("declared_at",) if hasattr(records, "declared_at") else ("outcome", "delay")
    return {c: np.asarray(getattr(records, c))[rows] for c in columns}


def _same(a: Any, b: Any) -> bool:
    a = a if isinstance(a, dict) else _rows(a, slice(None))
    b = b if isinstance(b, dict) else _rows(b, slice(None))
    return all(
        np.array_equal(np.asarray(a[c], dtype=object), np.asarray(b[c], dtype=object))
        if c == "outcome"
        else np.array_equal(np.asarray(a[c], float), np.asarray(b[c], float), equal_nan=True)
        for c in a
    )


def _behaviour(records: Any, suite: Suite) -> str:
    """One line on what the isolator did on the check's episodes."""
    n = len(COMPONENTS)
    if hasattr(records, "declared_at"):
        named = int(np.sum(np.isfinite(records.declared_at[:n])))
        quiet = int(np.sum(np.isfinite(records.declared_at[n:])))
        return (
            f"{named} declaration(s) in the {n} episodes of one large bias each, {quiet} in "
            f"the {n} fault-free ones; {records.us_per_engine_step:.1f} us per engine-step"
        )
    outcome = list(records.outcome)
    correct = sum(o == "correct" for o in outcome[:n])
    alarms = sum(o == "false_alarm" for o in outcome[n:])
    return (
        f"{correct} of {n} large biases isolated (one per component, {CHECK_ONSET_S:g} s in), "
        f"{alarms} false alarm(s) on {n} fault-free engines; "
        f"{records.us_per_engine_step:.1f} us per engine-step"
    )


def quick_line(metrics: dict) -> str:
    """One line of :func:`evaluate`'s metrics: the score and its interval, false alarms,
    median delay and cost (a multi-fault suite's: its score and interval)."""
    interval = metrics.get("score_ci95") or metrics.get("ci95")
    text = f"score {metrics['score']:.3f}"
    if interval is not None:
        text += f" [{interval[0]:.3f}, {interval[1]:.3f}]"
    if "false_alarm_rate" in metrics:
        delay = metrics.get("median_delay_s")
        text += (
            f", false alarms {metrics['false_alarm_rate']:.3f} per fault-free episode, median "
            f"delay {'-' if delay is None else f'{delay:.2f} s'}"
        )
    return text + f", {metrics['us_per_engine_step']:.1f} us per engine-step"
