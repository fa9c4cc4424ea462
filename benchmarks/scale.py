"""Scale-out measurements: the Ray executor against the local one on ``standard/test``
(identical per-episode outcomes, wall times, throughput with 1 and 2 workers), and a suite of
a million short fault-free episodes through Ray (driver memory, results size and load time).

``python -m fdigym.benchmarks.scale [--out DIR] [--episodes N] [--isolator NAME]`` writes
``scale.json`` and ``scale.md`` into ``DIR`` (default ``runs/scale``).
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path

from fdigym.benchmarks.evaluation import evaluate_isolated
from fdigym.benchmarks.executors import RayExecutor
from fdigym.benchmarks.harness import run_suite
from fdigym.benchmarks.storage import load_results
from fdigym.benchmarks.suites import Suite, builtin_suite
from fdigym.splits import SEED_RANGES

#: The short fault-free episodes of the large suite (seconds).
SHORT_EPISODE_S = 0.2


def large_fault_free_suite(n: int) -> Suite:
    """``n`` fault-free episodes of ``SHORT_EPISODE_S`` seconds on ``nominal`` seeds' range
    neighbours (``standard/train`` seeds, so no held-out seed is spent), sharing one fully
    specified options object so that the suite itself stays small in memory."""
    first = SEED_RANGES["standard/train"][0]
    options: dict = {"operating_point": 9.0, "deterioration": 0.0, "faults": []}
    episodes = [{"seed": first + k, "options": options} for k in range(n)]
    return Suite("fault-free-large", {"episode_seconds": SHORT_EPISODE_S}, episodes)


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def compare_executors(spec: str, chunk: int) -> dict:
    """``spec`` on ``standard/test`` locally and on Ray with 1 and 2 workers."""
    import ray

    suite = builtin_suite("standard/test")
    out: dict = {"isolator": spec, "episodes": len(suite.episodes), "chunk": chunk}
    start = time.perf_counter()
    local = evaluate_isolated(spec, suite, chunk=chunk)
    out["local_wall_s"] = time.perf_counter() - start
    for workers in (1, 2):
        executor = RayExecutor(workers=workers)
        executor.start()
        start = time.perf_counter()
        remote = executor(spec, suite, chunk=chunk)
        wall = time.perf_counter() - start
        ray.shutdown()
        steps = remote["timings"]["engine_steps"]
        out[f"ray_{workers}"] = {
            "wall_s": wall,
            "engine_steps_per_s": steps / wall,
            "identical_outcomes": remote["episodes"] == local["episodes"],
        }
    return out


def large_suite_run(spec: str, n: int, out_dir: Path) -> dict:
    """A suite of ``n`` short fault-free episodes through Ray (2 workers)."""
    import ray

    suite = large_fault_free_suite(n)
    rss_before = _peak_rss_mb()
    executor = RayExecutor(workers=2)
    executor.start()
    start = time.perf_counter()
    run_suite(
        suite,
        [spec],
        out_dir,
        force=True,
        progress_bar=True,
        log=print,
        chunk=8192,
        bounds=False,
        executor=executor,
        time_limit_s=None,
    )
    wall = time.perf_counter() - start
    ray.shutdown()
    path = out_dir / "results.json"
    start = time.perf_counter()
    results = load_results(path)
    load_s = time.perf_counter() - start
    entry = results["isolators"][spec]
    return {
        "episodes": n,
        "episode_seconds": SHORT_EPISODE_S,
        "wall_s": wall,
        "results_mb": path.stat().st_size / 1e6,
        "load_s": load_s,
        "driver_peak_rss_mb": _peak_rss_mb(),
        "driver_rss_before_mb": rss_before,
        "false_alarm_rate": entry["metrics"]["false_alarm_rate"],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="runs/scale")
    parser.add_argument("--episodes", type=int, default=1_000_000)
    parser.add_argument("--isolator", default="gps-direction")
    parser.add_argument("--chunk", type=int, default=300)
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report = {"executors": compare_executors(args.isolator, args.chunk)}
    print(json.dumps(report, indent=1))
    report["large_suite"] = large_suite_run(args.isolator, args.episodes, out / "large")
    print(json.dumps(report["large_suite"], indent=1))
    (out / "scale.json").write_text(json.dumps(report, indent=1))
    e, big = report["executors"], report["large_suite"]
    lines = [
        f"# Scale-out ({e['isolator']}, standard/test: {e['episodes']} episodes, "
        f"chunk {e['chunk']})",
        "",
        "| run | wall s | engine-steps/s | outcomes equal local |",
        "|---|---|---|---|",
        f"| local (one worker process) | {e['local_wall_s']:.1f} | - | - |",
    ]
    for w in (1, 2):
        r = e[f"ray_{w}"]
        lines.append(
            f"| ray, {w} worker(s) | {r['wall_s']:.1f} | {r['engine_steps_per_s']:.0f} | "
            f"{r['identical_outcomes']} |"
        )
    lines += [
        "",
        f"Large suite: {big['episodes']} fault-free episodes of {big['episode_seconds']} s through "
        f"Ray (2 workers) in {big['wall_s']:.0f} s; results {big['results_mb']:.1f} MB, loaded "
        f"and validated in {big['load_s']:.2f} s; driver peak RSS "
        f"{big['driver_peak_rss_mb']:.0f} MB.",
    ]
    (out / "scale.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
