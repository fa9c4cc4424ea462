"""The bench's own cost: the whole board (every built-in entry and the limits on the four board
suites, as ``make bench`` computes them) with 1 and with 2 local workers and through the Ray
executor on this machine, each run in a fresh folder, with per-episode records compared across
the runs.

``python -m fdigym.benchmarks.board_scale [--out DIR] [--fraction F] [--runs local-1,...]``
writes ``board_scale.json`` and ``board_scale.md`` into ``DIR`` (default
``runs/board-scale``). ``--fraction`` runs each seeded suite on its first share of episodes
(the paper suite whole), so that the three runs fit a short session; the default, 1, is the
board itself.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from fdigym.benchmarks.executors import RayExecutor
from fdigym.benchmarks.harness import run_board
from fdigym.benchmarks.registry import BUILTIN_ISOLATORS
from fdigym.benchmarks.scoring import EPISODE_COLUMNS
from fdigym.benchmarks.suites import BOARD_SUITES, SUITE_SIZES, Suite, builtin_suite

#: The runs measured: local workers 1 and 2, and Ray with the machine's cores.
RUNS = ("local-1", "local-2", "ray")


def board_suites(fraction: float) -> list[Suite]:
    """The board suites, each seeded one on its first ``fraction`` of episodes."""
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"--fraction {fraction!r} must be in (0, 1]")
    return [
        builtin_suite(name)
        if name == "paper"
        else builtin_suite(name, max(1, round(fraction * SUITE_SIZES[name])))
        for name in BOARD_SUITES
    ]


def timed_board(run: str, suites: list[Suite], out: Path) -> dict:
    """One run of the board (``run`` one of :data:`RUNS`): its wall seconds and results."""
    executor, workers = None, None
    if run == "ray":
        executor = RayExecutor(workers=os.cpu_count())
        executor.start()
    else:
        workers = int(run.split("-")[1])
    folders = [out / run / s.name.replace("/", "-") for s in suites]
    start = time.perf_counter()
    results = run_board(
        suites,
        list(BUILTIN_ISOLATORS),
        folders,
        force=True,
        progress_bar=False,
        log=lambda _: None,
        executor=executor,
        workers=workers,
    )
    wall = time.perf_counter() - start
    if run == "ray":
        import ray

        ray.shutdown()
    return {"wall_s": wall, "results": results}


def _records(results: list[dict]) -> dict:
    return {
        (r["suite"]["name"], spec): {c: entry.get("episodes", {}).get(c) for c in EPISODE_COLUMNS}
        for r in results
        for spec, entry in r["isolators"].items()
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="runs/board-scale")
    parser.add_argument("--fraction", type=float, default=1.0)
    parser.add_argument("--runs", default=",".join(RUNS))
    args = parser.parse_args(argv)
    runs = args.runs.split(",")
    unknown = sorted(set(runs) - set(RUNS))
    if unknown:
        parser.error(f"--runs {unknown} not among {list(RUNS)}")
    suites = board_suites(args.fraction)
    out = Path(args.out)
    found = {}
    for run in runs:
        found[run] = timed_board(run, suites, out)
        print(f"{run}: {found[run]['wall_s']:.0f} s", flush=True)
    reference = _records(found[runs[0]]["results"])
    report = {
        "fraction": args.fraction,
        "episodes": {s.name: len(s.episodes) for s in suites},
        "entries": len(BUILTIN_ISOLATORS),
        "cores": os.cpu_count(),
        "runs": {
            run: {
                "wall_s": r["wall_s"],
                "records_equal_first_run": _records(r["results"]) == reference,
                "failed": sorted(
                    f"{res['suite']['name']}: {spec}"
                    for res in r["results"]
                    for spec, entry in res["isolators"].items()
                    if entry.get("status") != "ok"
                ),
            }
            for run, r in found.items()
        },
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "board_scale.json").write_text(json.dumps(report, indent=1))
    lines = [
        f"# The board's wall time ({report['entries']} entries and the limits; "
        + ", ".join(f"{name} {n}" for name, n in report["episodes"].items())
        + f" episodes; {report['cores']} cores)",
        "",
        f"| run | wall s | ratio to {runs[0]} | records equal {runs[0]}'s | failed |",
        "|---|---|---|---|---|",
    ]
    first = report["runs"][runs[0]]["wall_s"]
    for run, r in report["runs"].items():
        lines.append(
            f"| {run} | {r['wall_s']:.0f} | {r['wall_s'] / first:.2f} | "
            f"{r['records_equal_first_run']} | {', '.join(r['failed']) or '-'} |"
        )
    (out / "board_scale.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
