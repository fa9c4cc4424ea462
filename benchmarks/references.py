"""The references on the single-fault board: their names, what each knows, the one the board's
distance to the frontier is measured to, and their computation for a suite. References are
never ranked; each is scored like an entry from its per-episode records."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

from fdigym.benchmarks.causal_limit import CAUSAL_LIMITS, KNOWN, PROFILE, causal_bounds
from fdigym.benchmarks.limit import LIMIT, limit_bounds
from fdigym.benchmarks.ranking import RESAMPLES, percentile_interval, resampled_suite
from fdigym.benchmarks.scoring import usable_bound
from fdigym.benchmarks.seeds import replica_of
from fdigym.benchmarks.suites import Suite
from fdigym.envs.core import Episode

#: Every reference of a suite, the genie first.
REFERENCES = (LIMIT, *CAUSAL_LIMITS)
#: The reference a causal isolator can reach: the board's distances are measured to it.
FRONTIER = KNOWN
#: What each reference knows and does, for the reports.
REFERENCE_TEXT = {
    LIMIT: "a genie: knows the operating point, the engine's age and the fault's time profile "
    "and onset; declares the most probable component at the deadline, never in a fault-free "
    "episode; bounds every entry in expectation, and no causal isolator can reach it",
    KNOWN: "knows the operating point, the engine's age and the fault's time profile and "
    "amplitude, not its onset or component; reads the readings as they come (a bank of "
    "window-limited CUSUM tests at the false-alarm target): what a causal isolator can reach, "
    "the line the board's distance to the frontier is measured to",
    PROFILE: f"{KNOWN} with the amplitude unknown (a window-limited GLR over it)",
}


def reference_bounds(suite: Suite, progress: Callable[[float], None] | None = None) -> dict:
    """Every reference's entry of ``results.json`` for ``suite`` (``progress`` told the
    suite's episodes done, each computation counting for half of them)."""
    half = None if progress is None else (lambda n: progress(n / 2))
    return {LIMIT: limit_bounds(suite, half), **causal_bounds(suite, half)}


def frontier_distance(results: Mapping) -> dict | None:
    """The best ``ok`` entry (replicas aside) of one suite's results and its score's distance
    below :data:`FRONTIER`'s (negative where it scores above), or None without that
    reference."""
    bound = usable_bound(results, FRONTIER)
    scored = {
        name: entry["metrics"]["score"]
        for name, entry in results["isolators"].items()
        if entry.get("status") == "ok" and replica_of(name) is None
    }
    if bound is None or not scored:
        return None
    best = max(scored, key=lambda n: scored[n])
    line = bound["metrics"]["score"]
    return {"entry": best, "score": scored[best], "frontier": line, "distance": line - scored[best]}


def above_frontier(results: Mapping, episodes: Sequence[Episode]) -> dict[str, list[float]]:
    """The entries (replicas aside) of one suite's results that score above :data:`FRONTIER`
    beyond chance, each with the paired 95 % bootstrap interval of its score minus the
    frontier's (it lies above zero); empty without that reference."""
    bound = usable_bound(results, FRONTIER)
    names = [
        name
        for name, entry in results["isolators"].items()
        if entry.get("status") == "ok" and replica_of(name) is None
    ]
    if bound is None or not names:
        return {}
    view = {
        "suite": results["suite"],
        "isolators": {**{n: results["isolators"][n] for n in names}, FRONTIER: bound},
    }
    samples = resampled_suite(view, [*names, FRONTIER], episodes)[:, :RESAMPLES]
    found = {}
    for k, name in enumerate(names):
        interval = percentile_interval(samples[k] - samples[-1])
        if interval[0] > 0.0:
            found[name] = interval
    return found
