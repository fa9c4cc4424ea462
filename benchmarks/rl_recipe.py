"""The RL recipe of the docs, run as written: an entry of a hyperparameter file (the shipped
``ppo-scratch`` by default) trained by :func:`fdigym.agents.rl.train.train_rl` within a budget
of decisions, then scored on the first episodes of ``standard/test``, with its learning curve
and wall time. A budget smaller than the entry's is the test-sized run; the entry's own budget
is the recipe as shipped.

``python -m fdigym.benchmarks.rl_recipe [--entry NAME] [--config FILE] [--timesteps N]
[--episodes K] [--out DIR]`` writes ``rl_recipe.json`` and the checkpoint into ``DIR`` (default
``runs/rl-recipe``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from fdigym.agents.rl import RLSettings
from fdigym.agents.rl.settings import HYPERPARAMS
from fdigym.agents.rl.train import train_rl
from fdigym.benchmarks.evaluation import evaluate
from fdigym.benchmarks.registry import CHECKPOINT_PREFIX
from fdigym.benchmarks.suites import builtin_suite


def run_recipe(settings: RLSettings, out: Path, episodes: int) -> dict:
    """Train ``settings`` into ``out`` and score the agent on the first ``episodes`` of
    ``standard/test``: what the report records."""
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    card = train_rl(settings.algo, out / "agent.pt", settings, progress=False)
    seconds = time.perf_counter() - start
    # scored as the bench scores a checkpoint
    test = builtin_suite("standard/test", episodes)
    metrics = evaluate(f"{CHECKPOINT_PREFIX}{out / 'agent.pt'}", test)["metrics"]
    return {
        "timesteps": settings.timesteps,
        "seed": settings.seed,
        "wall_seconds": round(seconds, 1),
        "validation": {k: card["validation"][k] for k in ("balanced_accuracy", "false_alarm_rate")},
        "standard_test_episodes": episodes,
        "standard_test": {
            k: metrics[k] for k in ("balanced_accuracy", "score", "false_alarm_rate")
        },
        "learning_curve": card["learning_curve"],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m fdigym.benchmarks.rl_recipe")
    parser.add_argument("--entry", default="ppo-scratch")
    parser.add_argument("--config", default=str(HYPERPARAMS))
    parser.add_argument("--timesteps", type=int, default=None, help="default: the entry's")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=700, help="standard/test episodes")
    parser.add_argument("--out", default="runs/rl-recipe")
    args = parser.parse_args(argv)
    settings = RLSettings.of_entry(
        args.entry, config=args.config, timesteps=args.timesteps, seed=args.seed
    )
    out = Path(args.out)
    report = {"entry": args.entry, **run_recipe(settings, out, args.episodes)}
    (out / "rl_recipe.json").write_text(json.dumps(report, indent=1))
    test = report["standard_test"]
    print(
        f"{args.entry}: {settings.timesteps} decisions in {report['wall_seconds']:.0f} s; "
        f"standard/test ({args.episodes} episodes) balanced accuracy "
        f"{test['balanced_accuracy']:.3f}, score {test['score']:.3f}, false alarms per "
        f"fault-free episode {test['false_alarm_rate']:.3f}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
