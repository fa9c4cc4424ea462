"""The ``fdigym`` command line: one entry point, one subcommand per job."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from fdigym import __version__


def _simulate(args: argparse.Namespace) -> int:
    from fdigym.envs.ge21 import COMPONENTS, GE21Engine, NoiseConfig
    from fdigym.envs.gps_design import REFERENCE_DIRECTIONS, steady_state_gpv
    from fdigym.faults import parse_faults
    from fdigym.parity import line_angles

    faults = json.loads(args.fault) if args.fault else None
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


def _calibration(args: argparse.Namespace) -> int:
    from fdigym.envs.calibration import calibration_report

    rows = calibration_report()
    print(f"{'target':<7}{'case':<52}{'paper':>10}{'fdigym':>12}{'tol':>8}  met")
    for r in rows:
        print(
            f"{r['target']:<7}{r['case']:<52}{r['paper']:>10.4g}{r['fdigym']:>12.4g}"
            f"{r['tolerance']:>8.3g}  {'yes' if r['met'] else 'NO'}"
        )
    return 0 if all(r["met"] for r in rows) else 1


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be a positive integer")
    return value


def _bench(args: argparse.Namespace) -> int:
    from fdigym.benchmarks.executors import make_executor
    from fdigym.benchmarks.harness import check_writable, run_suite
    from fdigym.benchmarks.registry import (
        BUILTIN_ISOLATORS,
        CHECKPOINT_PREFIX,
        isolator_factory,
    )
    from fdigym.benchmarks.report import board_text, leaderboard_text, write_board, write_report
    from fdigym.benchmarks.suites import BOARD_SUITES, load_suite

    names = [args.suite] if args.suite is not None else list(BOARD_SUITES)
    suites = [load_suite(name) for name in names]
    models = [f"{CHECKPOINT_PREFIX}{Path(m).resolve()}" for m in args.model or []]
    specs = (args.isolator or ([] if models else list(BUILTIN_ISOLATORS))) + models
    for spec in specs:
        isolator_factory(spec)  # unknown names fail before any work
    executor = make_executor(args.executor, args.address, args.workers)
    out = check_writable(args.out)  # resolved before any plugin code runs
    board = len(suites) > 1
    print(
        f"fdigym bench: {', '.join(f'{s.name} ({len(s.episodes)} episodes)' for s in suites)}, "
        f"{len(specs)} isolator(s), report in {out}"
    )
    per_suite, pages, written = {}, {}, []
    for suite in suites:
        folder = out / suite.name.replace("/", "-") if board else out
        results = run_suite(
            suite,
            specs,
            folder,
            force=args.force,
            progress_bar=not args.no_progress,
            time_limit_s=args.time_limit,
            chunk=args.chunk,  # None: the harness's default
            executor=executor,
        )
        written += write_report(results, folder, suite.episodes)
        per_suite[suite.name], pages[suite.name] = results, folder.name
        print()
        print(leaderboard_text(results))
    if board:
        written += write_board(per_suite, out, pages)
        print()
        print(board_text(per_suite))
    print(f"\nreport: {', '.join(str(p) for p in written if p.suffix in ('.md', '.html'))}")
    failed = sorted(
        {
            f"{name} on {suite}"
            for suite, results in per_suite.items()
            for name, entry in results["isolators"].items()
            if name in specs and entry.get("status") != "ok"
        }
    )
    if failed:
        total = len(specs) * len(per_suite)
        print(
            f"fdigym bench: {len(failed)} of {total} entries failed: {', '.join(failed)}",
            file=sys.stderr,
        )
        return 1
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    from fdigym.benchmarks.reproduce import write_reproduction

    written = write_reproduction(args.out, args.what)
    print(f"fdigym reproduce {args.what}: wrote {', '.join(str(p) for p in written)}")
    return 0


def _train(args: argparse.Namespace) -> int:
    import shlex

    command = "fdigym " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    if args.what == "classifier":
        from fdigym.agents.train import train_classifier

        cards = [
            train_classifier(
                args.kind,
                args.out or f"runs/models/{args.kind}.pt",
                episodes=args.episodes,
                epochs=args.epochs,
                time_limit_s=args.time_limit,
                seed=args.seed,
                progress=not args.no_progress,
                command=command,
            )
        ]
    elif args.what == "rl":
        from fdigym.agents.rl import train_rl

        cards = [
            train_rl(
                args.algo,
                args.out or f"runs/models/{args.algo}.pt",
                timesteps=args.timesteps,
                seed=args.seed,
                progress=not args.no_progress,
                command=command,
            )
        ]
    else:
        from fdigym.agents.pretrained import AGENTS, CLASSIFIERS, HERE, PRETRAINED_TIMESTEPS
        from fdigym.agents.rl import train_rl
        from fdigym.agents.train import train_classifier

        out = Path(args.out) if args.out else HERE
        cards = [
            train_classifier(
                k, out / f"{k}.pt", seed=args.seed, command=command, progress=not args.no_progress
            )
            for k in CLASSIFIERS
        ]
        cards += [
            train_rl(
                a,
                out / f"{a}.pt",
                timesteps=PRETRAINED_TIMESTEPS[a],  # the budgets on the shipped model cards
                seed=args.seed,
                command=command,
                progress=not args.no_progress,
            )
            for a in AGENTS
        ]
    for card in cards:
        v = card["validation"]
        print(
            f"{card['kind']}: {card['training_seconds']} s; validation balanced accuracy "
            f"{v['balanced_accuracy']:.3f}, A8 recall {v['recall']['A8']}, false-alarm rate "
            f"{v['false_alarm_rate']:.3f}, median delay {v['median_delay_s']}"
        )
    return 0


def _perf(args: argparse.Namespace) -> int:
    from fdigym.benchmarks.perf import perf_markdown, run_perf

    results = run_perf(args.out, quick=args.quick)
    print(perf_markdown(results))
    print(f"written: {args.out}/perf.json, {args.out}/perf.md")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``fdigym`` command."""
    parser = argparse.ArgumentParser(
        prog="fdigym",
        description="fdigym: fault detection and isolation benchmark on a GE-21 turbofan.",
    )
    parser.add_argument("--version", action="version", version=f"fdigym {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sim = sub.add_parser(
        "simulate",
        help="simulate a fault-free and a faulty engine episode and print their summaries",
    )
    sim.add_argument("--operating-point", type=float, default=9.0, help="1..9 (9 = take-off)")
    sim.add_argument("--duration", type=float, default=10.0, help="seconds (default 10)")
    sim.add_argument("--dt", type=float, default=0.02, help="sample time in seconds")
    sim.add_argument("--noise", type=float, default=0.0, help="sensor and servo noise std")
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument(
        "--fault",
        default=None,
        help='JSON list of fault dicts, e.g. \'[{"component": "A8", "shape": "bias", '
        '"magnitude": -0.05, "onset": 1.0}]\' (default: -10 %% WF36 ramp)',
    )
    sim.set_defaults(run=_simulate)
    cal = sub.add_parser(
        "calibration",
        help="measure the surrogate's calibration targets C1, C3-C6 against the paper's tables",
    )
    cal.set_defaults(run=_calibration)
    bench = sub.add_parser(
        "bench",
        help="score isolators on a suite and write the leaderboard report (the main job)",
    )
    bench.add_argument(
        "--suite",
        default=None,
        help="run one suite: paper, standard/train, standard/test, shift, nominal, or a suite "
        "JSON path (default: the board of standard/test, shift, paper and nominal)",
    )
    bench.add_argument(
        "--isolator",
        action="append",
        default=None,
        metavar="NAME",
        help="built-in name, fdigym.isolators entry point or module:Class (modules in the "
        "current directory are found, as python -m finds them; repeatable; default: every "
        "built-in)",
    )
    bench.add_argument(
        "--model",
        action="append",
        default=None,
        metavar="PATH",
        help="a checkpoint written by fdigym train (classifier or RL agent; repeatable; "
        "with no --isolator, only the models run)",
    )
    bench.add_argument("--out", default="runs/bench", help="report folder (default runs/bench)")
    bench.add_argument("--force", action="store_true", help="rerun isolators done earlier")
    bench.add_argument("--no-progress", action="store_true", help="no progress bars")
    bench.add_argument(
        "--time-limit",
        type=float,
        default=1800.0,
        help="seconds per isolator before it is recorded as failed",
    )
    bench.add_argument(
        "--chunk",
        type=_positive_int,
        default=None,
        help="episodes per vector env (default 4096); the outcomes do not depend on it",
    )
    bench.add_argument(
        "--executor",
        default="local",
        choices=["local", "ray"],
        help="local: a worker process per isolator (default); ray: tasks of (isolator, chunk "
        "of episodes) on Ray (pip install 'fdigym[ray]')",
    )
    bench.add_argument(
        "--address", default=None, help="Ray cluster address (default: start a local instance)"
    )
    bench.add_argument(
        "--workers",
        type=_positive_int,
        default=None,
        help="CPUs of the local Ray instance (default: all)",
    )
    bench.set_defaults(run=_bench)
    rep = sub.add_parser(
        "reproduce", help="Tables 6.1-6.5 and Figs. 6.1-6.6 of the paper, computed by fdigym"
    )
    rep.add_argument("what", choices=["all", "tables", "figures"])
    rep.add_argument("--out", default="runs/reproduce", help="output folder")
    rep.set_defaults(run=_reproduce)
    train = sub.add_parser("train", help="train learned isolators (classifiers, RL agents)")
    train.add_argument(
        "what",
        choices=["classifier", "rl", "pretrained"],
        help="one classifier, one RL agent, or every shipped model",
    )
    train.add_argument("--kind", default="mlp-gpv", choices=["mlp-gpv", "cnn-raw", "tcn-both"])
    train.add_argument("--algo", default="ppo", choices=["ppo", "dqn"])
    train.add_argument("--episodes", type=int, default=700, help="standard/train episodes")
    train.add_argument("--epochs", type=int, default=30)
    train.add_argument(
        "--time-limit",
        type=float,
        default=300.0,
        help="seconds of optimisation at most (classifiers)",
    )
    train.add_argument("--timesteps", type=int, default=300_000, help="RL environment steps")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument(
        "--out",
        default=None,
        help="checkpoint path (a folder for pretrained; default: the package's)",
    )
    train.add_argument("--no-progress", action="store_true")
    train.set_defaults(run=_train)
    perf = sub.add_parser("perf", help="speed benchmarks P1-P4 and isolator costs, as ratios")
    perf.add_argument("--out", default="runs/perf", help="output folder")
    perf.add_argument("--quick", action="store_true", help="short timings (a smoke run)")
    perf.set_defaults(run=_perf)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``fdigym`` command line; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 0
    try:
        return args.run(args)
    except ValueError as err:
        print(f"fdigym {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
