"""The ``fdigym`` command line: one entry point, one subcommand per job."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from fdigym import __version__
from fdigym.benchmarks.commands import (
    BenchArgs,
    CalibrationArgs,
    CheckArgs,
    PerfArgs,
    ReproduceArgs,
    SimulateArgs,
    TrainArgs,
    add_arguments,
    from_namespace,
)
from fdigym.benchmarks.storage import check_writable
from fdigym.benchmarks.train_cli import train_command
from fdigym.checks import parse_json


def _simulate(args: SimulateArgs) -> int:
    from fdigym.envs.ge21 import COMPONENTS, GE21Engine
    from fdigym.envs.gps_design import REFERENCE_DIRECTIONS, steady_state_gpv
    from fdigym.envs.noise import NoiseConfig
    from fdigym.faults import parse_faults
    from fdigym.parity import line_angles

    faults = parse_json(args.fault, "--fault") if args.fault else None
    cases = [("fault-free", [])]
    cases.append(
        (
            "faulty",
            parse_faults(
                faults
                if faults is not None
                else [
                    {
                        "component": "WF36",
                        "shape": "ramp",
                        "magnitude": -0.10,
                        "onset": 1.0,
                        "ramp_time": 1.0,
                    }
                ],
                COMPONENTS,
            ),
        )
    )
    noise = NoiseConfig(sensor=args.noise, servo=args.noise)
    steps = int(round(args.duration / args.dt))
    for label, fault_list in cases:
        engine = GE21Engine(1, dt=args.dt, noise=noise, seed=args.seed)
        engine.reset(operating_point=args.operating_point, faults=[fault_list])
        u_d = np.zeros((1, 3))
        y, u_reading = engine.readings(u_d)
        for _ in range(steps):
            y, u_reading = engine.step(u_d)
        gpv = steady_state_gpv(y, u_reading)[0]
        angles = np.degrees(line_angles(gpv, REFERENCE_DIRECTIONS))
        magnitude = float(np.linalg.norm(gpv))
        nearest = COMPONENTS[int(np.argmin(angles))] if magnitude > 1e-9 else "none (|p| = 0)"
        print(f"{label} episode: OP {args.operating_point:g}, open loop, {args.duration:g} s")
        print(f"  faults: {[f.to_dict() for f in fault_list]}")
        print("  final readings y [N2 N25 PS3]: " + " ".join(f"{v:+.5f}" for v in y[0]))
        print(
            "  final servo readings u_d [WF36 STP48 A8]: "
            + " ".join(f"{v:+.5f}" for v in u_reading[0])
        )
        print(
            f"  steady-state GPV |p| = {magnitude:.3e}; angles (deg) "
            + " ".join(f"{c}={a:.1f}" for c, a in zip(COMPONENTS, angles, strict=True))
        )
        print(f"  nearest reference direction: {nearest}")
    return 0


def _calibration(args: CalibrationArgs) -> int:
    from fdigym.envs.calibration import calibration_report

    rows = calibration_report()
    print(f"{'target':<7}{'case':<52}{'paper':>10}{'fdigym':>12}{'tol':>8}  met")
    for r in rows:
        print(
            f"{r['target']:<7}{r['case']:<52}{r['paper']:>10.4g}{r['fdigym']:>12.4g}"
            f"{r['tolerance']:>8.3g}  {'yes' if r['met'] else 'NO'}"
        )
    return 0 if all(r["met"] for r in rows) else 1


def _check(args: CheckArgs) -> int:
    from fdigym.benchmarks.loop import check
    from fdigym.benchmarks.registry import CHECKPOINT_PREFIX

    if (args.isolator is None) == (args.model is None):
        raise ValueError("give an isolator or --model PATH (one of them)")
    spec = args.isolator or f"{CHECKPOINT_PREFIX}{Path(args.model).resolve()}"
    report = check(spec)
    print(report.text())
    return 0 if report.passed else 1


def _bench_quick(args: BenchArgs) -> int:
    """``fdigym bench --quick``: the entries asked for, scored in memory on a dev suite."""
    from fdigym.benchmarks.loop import QUICK_EPISODES, QUICK_SUITE, evaluate, quick_line
    from fdigym.benchmarks.registry import CHECKPOINT_PREFIX, make_isolator
    from fdigym.benchmarks.suites import builtin_suite, load_suite

    models = [f"{CHECKPOINT_PREFIX}{Path(m).resolve()}" for m in args.model or []]
    specs = (args.isolator or []) + models
    if not specs:
        raise ValueError("--quick scores the entries you give: add --isolator or --model")
    suite = load_suite(args.suite) if args.suite else builtin_suite(QUICK_SUITE, QUICK_EPISODES)
    isolators = [make_isolator(spec, suite.task) for spec in specs]  # unknown names fail first
    print(f"fdigym bench --quick: {suite.name} ({len(suite.episodes)} episodes)")
    for spec, isolator in zip(specs, isolators, strict=True):
        begin = time.perf_counter()
        m = evaluate(isolator, suite)
        seconds = time.perf_counter() - begin
        print(f"  {spec}: {quick_line(m)} ({seconds:.0f} s)")
    return 0


def _bench(args: BenchArgs) -> int:
    if args.quick:
        return _bench_quick(args)
    if args.track == "multi":
        return _bench_multi(args)
    from fdigym.benchmarks.executors import make_executor
    from fdigym.benchmarks.formats import MULTI_ENV_ID
    from fdigym.benchmarks.harness import run_board
    from fdigym.benchmarks.records import cost_per_episode
    from fdigym.benchmarks.shipped import recorded_replicas, shipped_results
    from fdigym.benchmarks.suites import BOARD_SUITES, load_suite

    names = [args.suite] if args.suite is not None else list(BOARD_SUITES)
    suites = [load_suite(name) for name in names]
    for suite in suites:
        if suite.env_id == MULTI_ENV_ID:
            raise ValueError(f"suite {suite.name!r} is a multi-fault suite: add --track multi")
    board = len(suites) > 1
    specs, asked, use_shipped = _bench_specs(args, board)
    executor = make_executor(args.executor, args.address, args.workers)
    out = check_writable(args.out)  # resolved before any plugin code runs
    if hasattr(executor, "start"):
        executor.start()  # a cluster that cannot be joined fails before any work
    print(
        f"fdigym bench: {', '.join(f'{s.name} ({len(s.episodes)} episodes)' for s in suites)}, "
        f"{len(specs)} isolator(s), report in {out}"
    )
    folders = [out / s.name.replace("/", "-") if board else out for s in suites]
    found = {s.name: shipped_results(s) for s in suites}
    for name in names if use_shipped else []:
        if found[name] is None:
            print(
                f"{name}: no results shipped for it with fdigym {__version__}: the built-in "
                "entries are computed"
            )
    started = time.perf_counter()
    results = run_board(
        suites,
        specs,
        folders,
        force=args.force,
        progress_bar=not args.no_progress,
        time_limit_s=args.time_limit,
        chunk=args.chunk,  # None: the harness's default
        bounds=not args.no_bounds,
        executor=executor,
        workers=args.workers,
        # the shipped run's costs order the tasks, costliest first
        cost_hints={n: cost_per_episode(r) for n, r in found.items() if r is not None},
        shipped={
            n: {**r, "isolators": {k: v for k, v in r["isolators"].items() if k not in asked}}
            for n, r in found.items()
            if use_shipped and r is not None
        },
        recorded={n: recorded_replicas(r, specs) for n, r in found.items() if board and r},
    )
    per_suite = _bench_reports(
        suites, folders, results, out, time.perf_counter() - started, args.workers
    )
    print(f"  total: {time.perf_counter() - started:.0f} s")
    return _report_failures(per_suite, specs)


def _bench_multi(args: BenchArgs) -> int:
    """``fdigym bench --track multi``: the multi-fault track's entries on its suites, its
    board and page; exit status 1 when entries failed."""
    from fdigym.benchmarks.multi_report import board_text, shipped_track, write_track_report
    from fdigym.benchmarks.multi_track import (
        run_track,
        shipped_entries,
        track_board,
        track_entries,
        track_suites,
    )
    from fdigym.benchmarks.registry import CHECKPOINT_PREFIX, isolator_factory

    suites = track_suites([args.suite]) if args.suite is not None else track_suites()
    models = [f"{CHECKPOINT_PREFIX}{Path(m).resolve()}" for m in args.model or []]
    specs = (args.isolator or ([] if models else track_entries())) + models
    for spec in specs:
        isolator_factory(spec)
    new_entry = args.suite is None and bool(args.isolator or models) and not args.recompute_all
    shipped = shipped_track() if new_entry else None
    out = check_writable(args.out)
    read = len(shipped_entries(suites, specs, shipped))
    print(
        f"fdigym bench --track multi: "
        f"{', '.join(f'{s.name} ({len(s.episodes)} episodes)' for s in suites)}, "
        f"{len(specs)} isolator(s)"
        + (f" and {read} shipped (each checked on a sample of its episodes)" if read else "")
        + f", report in {out}"
    )
    started = time.perf_counter()
    results = run_track(
        suites,
        specs,
        out,
        workers=args.workers,
        time_limit_s=args.time_limit,
        progress_bar=not args.no_progress,
        bounds=not args.no_bounds,
        shipped=shipped,
    )
    board = track_board(results, suites)
    written = write_track_report(board, results, out)
    print(board_text(board))
    print(f"\nreport: {', '.join(str(p) for p in written if p.suffix in ('.md', '.html'))}")
    print(f"  total: {time.perf_counter() - started:.0f} s")
    return 1 if board["failed"] else 0


def _bench_specs(args: BenchArgs, board: bool) -> tuple[list[str], list[str], bool]:
    """The entries a bench runs, those the user asked for, and whether the built-in entries
    are read from the shipped results (a new entry on the board); unknown names fail here,
    before any work."""
    from fdigym.benchmarks.registry import BUILTIN_ISOLATORS, CHECKPOINT_PREFIX, isolator_factory

    models = [f"{CHECKPOINT_PREFIX}{Path(m).resolve()}" for m in args.model or []]
    specs = (args.isolator or ([] if models else list(BUILTIN_ISOLATORS))) + models
    asked = list(specs)
    use_shipped = board and bool(args.isolator or models) and not args.recompute_all
    if use_shipped:
        specs += [name for name in BUILTIN_ISOLATORS if name not in specs]
    if args.training_seeds or (board and args.recompute_all):
        from fdigym.agents.pretrained import replicas

        specs += [r for r, (name, _) in replicas().items() if name in specs and r not in specs]
    for spec in specs:
        isolator_factory(spec)
    return specs, asked, use_shipped


def _bench_reports(
    suites: list,
    folders: list[Path],
    results: list[dict],
    out: Path,
    run_s: float,
    workers: int | None,
) -> dict[str, dict]:
    """Each suite's report and leaderboard, the board's (several suites) and the time by
    stage: the results by suite name."""
    from fdigym.benchmarks.board import board_text, stages_of_run, stages_text, write_board
    from fdigym.benchmarks.report import leaderboard_text
    from fdigym.benchmarks.workers import run_watched

    per_suite, pages, written, report_s = {}, {}, [], {}
    # the board's suite reports in workers, on every core; one suite's here
    tasks = [
        partial(_report_task, found, folder, suite.episodes)
        for suite, folder, found in zip(suites, folders, results, strict=True)
    ]
    cores = workers or os.cpu_count() or 1
    reports = (
        dict(run_watched(tasks, workers=cores, what=["the report"] * len(tasks)))
        if len(tasks) > 1
        else {0: tasks[0]()}
    )
    for k, (suite, folder, found) in enumerate(zip(suites, folders, results, strict=True)):
        if reports[k]["status"] != "ok":
            raise RuntimeError(f"the report of {suite.name} failed: {reports[k]['error']}")
        written += [Path(p) for p in reports[k]["written"]]
        report_s[suite.name] = reports[k]["seconds"]
        per_suite[suite.name], pages[suite.name] = found, folder.name
        print()
        print(leaderboard_text(found, suite.episodes))
    stages = stages_of_run(per_suite, run_s, report_s, workers or os.cpu_count() or 1)
    if len(suites) > 1:
        episodes = {s.name: s.episodes for s in suites}
        written += write_board(per_suite, out, pages, episodes, stages)
        print()
        print(board_text(per_suite, episodes))
    print(f"\nreport: {', '.join(str(p) for p in written if p.suffix in ('.md', '.html'))}")
    print()
    print(stages_text(stages))
    return per_suite


def _report_task(results: dict, folder: Path, episodes: list[dict], progress: Any = None) -> dict:
    """A suite's report (:func:`fdigym.benchmarks.report.write_report`), in a worker: the
    files written and its seconds."""
    from fdigym.benchmarks.report import write_report

    begin = time.perf_counter()
    written = write_report(results, folder, episodes)
    return {
        "status": "ok",
        "written": [str(p) for p in written],
        "seconds": time.perf_counter() - begin,
    }


def _report_failures(per_suite: dict[str, dict], specs: list[str]) -> int:
    """Exit status of ``fdigym bench``: 1, naming them, when entries failed; else 0."""
    from fdigym.benchmarks.report import TIE_ODDS, confidently_beaten, scored_above_limit

    failed = sorted(
        f"{name} on {suite}"
        for suite, results in per_suite.items()
        for name, entry in results["isolators"].items()
        if name in specs and entry.get("status") != "ok"
    )
    failed += sorted(
        f"the {name} bound on {suite}"
        for suite, results in per_suite.items()
        for name, entry in results.get("bounds", {}).items()
        if entry.get("status") != "bound"
    )
    # A bound that entries beat where it was confident does not bound: the board is wrong.
    failed += sorted(
        f"the limit on {suite} (entries right on {len(beaten)} episode(s) it got wrong at odds "
        f"of {TIE_ODDS:g} to 1 or more: not a bound)"
        for suite, results in per_suite.items()
        if (beaten := confidently_beaten(results))
    )
    failed += sorted(
        f"the limit on {suite} ({', '.join(above)} score above it: not a bound)"
        for suite, results in per_suite.items()
        if (above := scored_above_limit(results))
    )
    if failed:
        total = sum(len(specs) + len(r.get("bounds", {})) for r in per_suite.values())
        print(
            f"fdigym bench: {len(failed)} of {total} entries failed: {', '.join(failed)}",
            file=sys.stderr,
        )
        return 1
    return 0


def _reproduce(args: ReproduceArgs) -> int:
    from fdigym.benchmarks.reproduce import write_reproduction

    written = write_reproduction(check_writable(args.out), args.what)
    print(f"fdigym reproduce {args.what}: wrote {', '.join(str(p) for p in written)}")
    return 0


def _perf(args: PerfArgs) -> int:
    from fdigym.benchmarks.perf import perf_markdown, run_perf

    results = run_perf(check_writable(args.out), quick=args.quick)
    print(perf_markdown(results))
    print(f"written: {args.out}/perf.json, {args.out}/perf.md")
    return 0


#: Each subcommand: its help, settings and function.
COMMANDS = {
    "simulate": (
        "simulate a fault-free and a faulty engine episode and print their summaries",
        SimulateArgs,
        _simulate,
    ),
    "calibration": (
        "measure the surrogate's calibration targets C1, C3-C6 against the paper's tables",
        CalibrationArgs,
        _calibration,
    ),
    "bench": (
        "score isolators on a suite and write the leaderboard report (the main job)",
        BenchArgs,
        _bench,
    ),
    "check": (
        "check an isolator against the protocol on a few episodes, every problem named",
        CheckArgs,
        _check,
    ),
    "reproduce": (
        "Tables 6.1-6.5 and Figs. 6.1-6.6 of the paper, computed by fdigym",
        ReproduceArgs,
        _reproduce,
    ),
    "train": ("train learned isolators (classifiers, RL agents)", TrainArgs, train_command),
    "perf": ("speed benchmarks P1-P4 and isolator costs, as ratios", PerfArgs, _perf),
}


#: What an interrupted command keeps, and how to go on.
INTERRUPTED = {
    "bench": "Entries that finished are kept in the report folder; run the same command "
    "again to resume (--force starts over).",
    "train": "Checkpoints are written only when training ends: nothing of this run was saved.",
}


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``fdigym`` command, from the commands' settings."""
    parser = argparse.ArgumentParser(
        prog="fdigym",
        description="fdigym: fault detection and isolation benchmark on a GE-21 turbofan.",
    )
    parser.add_argument("--version", action="version", version=f"fdigym {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (help_text, config, run) in COMMANDS.items():
        command = sub.add_parser(name, help=help_text)
        add_arguments(command, config)
        command.set_defaults(run=run)
    return parser


class Stopped(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised where the program is: it stops as at Ctrl-C."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _raise_stopped(signum: int, _frame: Any) -> None:
    raise Stopped(signum)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``fdigym`` command line; returns the exit status (130 after Ctrl-C, 128 + the
    signal's number after SIGTERM or SIGHUP, each stopping as Ctrl-C does: what finished
    kept, temporary files removed, workers ended)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 0
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGTERM, signal.SIGHUP):
            previous[signum] = signal.signal(signum, _raise_stopped)
    try:
        return args.run(from_namespace(args))
    except ValueError as err:
        print(f"fdigym {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as stop:
        what = f"stopped by {stop}" if isinstance(stop, Stopped) else "interrupted"
        print(
            f"\nfdigym {args.command}: {what}. {INTERRUPTED.get(args.command, '')}".rstrip(),
            file=sys.stderr,
        )
        return 128 + stop.signum if isinstance(stop, Stopped) else 130
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


if __name__ == "__main__":
    sys.exit(main())
