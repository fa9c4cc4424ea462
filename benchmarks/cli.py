"""The ``fdigym`` command line: one entry point, one subcommand per job."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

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
        engine = GE21Engine(1, dt=args.dt, noise=noise, rng=np.random.default_rng(args.seed))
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


def _bench(args: argparse.Namespace) -> int:
    from fdigym.benchmarks.harness import run_suite
    from fdigym.benchmarks.registry import BUILTIN_ISOLATORS, isolator_factory
    from fdigym.benchmarks.report import leaderboard_text, write_report
    from fdigym.benchmarks.suites import load_suite

    suite = load_suite(args.suite)
    specs = args.isolator or list(BUILTIN_ISOLATORS)
    for spec in specs:
        isolator_factory(spec)  # unknown names fail before any work
    print(
        f"fdigym bench: suite {suite.name} ({len(suite.episodes)} episodes), "
        f"{len(specs)} isolator(s), report in {args.out}"
    )
    results = run_suite(suite, specs, args.out, force=args.force, progress_bar=not args.no_progress)
    written = write_report(results, args.out, suite.episodes)
    print()
    print(leaderboard_text(results))
    print(f"\nreport: {', '.join(str(p) for p in written if p.suffix in ('.md', '.html'))}")
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    from fdigym.benchmarks.reproduce import write_reproduction

    written = write_reproduction(args.out, args.what)
    print(f"fdigym reproduce {args.what}: wrote {', '.join(str(p) for p in written)}")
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
        default="standard/test",
        help="paper, standard/train, standard/test, shift, or a suite JSON path",
    )
    bench.add_argument(
        "--isolator",
        action="append",
        default=None,
        metavar="NAME",
        help="built-in name, fdigym.isolators entry point or module:Class "
        "(repeatable; default: every built-in)",
    )
    bench.add_argument("--out", default="runs/bench", help="report folder (default runs/bench)")
    bench.add_argument("--force", action="store_true", help="rerun isolators done earlier")
    bench.add_argument("--no-progress", action="store_true", help="no progress bars")
    bench.set_defaults(run=_bench)
    rep = sub.add_parser(
        "reproduce", help="Tables 6.1-6.5 and Figs. 6.1-6.6 of the paper, computed by fdigym"
    )
    rep.add_argument("what", choices=["all", "tables", "figures"])
    rep.add_argument("--out", default="runs/reproduce", help="output folder")
    rep.set_defaults(run=_reproduce)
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
