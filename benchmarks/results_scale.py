"""The cost of a large suite's results file: every shipped entry's per-episode records
(replicas included) on a suite of 45 000 episodes, written, loaded and validated, and read
back as a resumed run reads it (every entry's metrics recomputed from its records).

The records are those of the shipped ``standard/test`` results, repeated over a suite of the
same episodes repeated (so every record fits its episode and metrics are real); what is
measured is the file, not the isolators. ``python -m fdigym.benchmarks.results_scale
[--episodes N] [--out DIR]`` prints the figures and writes ``results_scale.json`` into ``DIR``
(default ``runs/results-scale``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from fdigym.benchmarks.records import results_header
from fdigym.benchmarks.scoring import EPISODE_COLUMNS, column_metrics
from fdigym.benchmarks.shipped import shipped_results
from fdigym.benchmarks.storage import load_results, write_json_atomic
from fdigym.benchmarks.suites import Suite, builtin_suite

#: The suite size measured by default (the size the reports were found slow at).
EPISODES = 45_000


def large_results(n: int) -> tuple[Suite, dict]:
    """A suite of ``n`` episodes (``standard/test``'s, repeated) and a results file of every
    shipped entry on it."""
    base = builtin_suite("standard/test")
    shipped = shipped_results(base)
    if shipped is None:
        raise ValueError("no shipped standard/test results for this fdigym version")
    repeats = -(-n // len(base.episodes))
    suite = Suite(f"standard-test-x{repeats}", base.env_kwargs, (base.episodes * repeats)[:n])
    results = results_header(suite, None, print)

    def grown(entry: dict) -> dict:
        columns = {k: (v * repeats)[:n] for k, v in entry["episodes"].items() if v is not None}
        us = entry["metrics"]["us_per_engine_step"]
        return {**entry, "episodes": columns, "metrics": column_metrics(suite, columns, us)}

    results["isolators"] = {
        spec: grown(e) for spec, e in shipped["isolators"].items() if e["status"] == "ok"
    }
    return suite, results


def measure(n: int, out: Path) -> dict:
    """Write, load and resume the results of :func:`large_results` (seconds, MB)."""
    suite, results = large_results(n)
    path = out / "results.json"
    start = time.perf_counter()
    write_json_atomic(path, results)
    write_s = time.perf_counter() - start
    start = time.perf_counter()
    loaded = load_results(path)
    load_s = time.perf_counter() - start
    start = time.perf_counter()
    resumed = results_header(suite, loaded, print)
    resume_s = time.perf_counter() - start
    kept = sum(e.get("origin") == "kept" for e in resumed["isolators"].values())
    return {
        "episodes": n,
        "entries": len(results["isolators"]),
        "columns": list(EPISODE_COLUMNS),
        "results_mb": path.stat().st_size / 1e6,
        "write_s": write_s,
        "load_and_validate_s": load_s,
        "resume_recompute_s": resume_s,
        "entries_kept_equal": kept,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=EPISODES)
    parser.add_argument("--out", default="runs/results-scale")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report = measure(args.episodes, out)
    (out / "results_scale.json").write_text(json.dumps(report, indent=1))
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
