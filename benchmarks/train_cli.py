"""``fdigym train``: the command line's training of learned isolators (classifiers, RL
agents, the multi-fault track's models, every shipped model)."""

from __future__ import annotations

import sys
from pathlib import Path

from fdigym.benchmarks.commands import TrainArgs
from fdigym.benchmarks.storage import check_writable, checkpoint_path


def train_command(args: TrainArgs) -> int:
    """``fdigym train``: the model(s) ``args.what`` names, their summaries printed."""
    import shlex

    from fdigym.agents.sweep import run_sweep, summary, train_model

    command = "fdigym " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    progress = not args.no_progress
    track_models = {"multi-label": _train_multi_label, "rl-sets": _train_rl_sets}
    if args.what in track_models:
        return track_models[args.what](args, command, check_writable(args.out or "runs/models"))
    if args.what == "pretrained":
        rows = _train_pretrained(args, command)
    else:
        name = args.kind if args.what == "classifier" else args.rl_entry
        settings = args.classifier_settings() if args.what == "classifier" else args.rl_settings()
        out = str(checkpoint_path(args.out or f"runs/models/{name}.pt"))
        if args.seeds is None:
            if args.executor != "local":
                raise ValueError("--executor ray trains a sweep: give --seeds too")
            card = train_model(args.what, name, out, settings, progress=progress, command=command)
            rows = [summary(card)]
        else:
            rows = run_sweep(
                args.what,
                name,
                out,
                settings,
                args.seeds,
                executor=args.executor,
                progress=progress,
                command=command,
            )
    for r in rows:
        delay = r["median_delay_s"]
        print(
            f"{r['kind']} (seed {r['seed']}): {r['training_seconds']} s; validation balanced "
            f"accuracy {r['balanced_accuracy']:.3f}, A8 recall {r['a8_recall']:.2f}, false-alarm "
            f"rate {r['false_alarm_rate']:.3f}, median delay "
            + ("none (no correct isolation)" if delay is None else f"{delay:.2f} s")
        )
    return 0


def _train_multi_label(args: TrainArgs, command: str, folder: Path) -> int:
    """``fdigym train multi-label``: ``mlp-glr-sets`` into ``folder``."""
    from fdigym.agents.multi_label import NAME, MultiLabelSettings, train_set_classifier

    path = folder / f"{NAME}.pt"
    settings = MultiLabelSettings(seed=args.seed)
    info = train_set_classifier(path, settings, progress=not args.no_progress, command=command)
    print(
        f"{NAME}: {path} ({info['rows']} rows of {info['train_episodes']} training episodes, "
        f"{info['training_seconds']:.0f} s, validation loss {info['validation_loss']:.4f})"
    )
    return 0


def _train_rl_sets(args: TrainArgs, command: str, folder: Path) -> int:
    """``fdigym train rl-sets``: ``ppo-sets`` into ``folder``, on the ``mlp-glr-sets`` there
    (the shipped one where ``folder`` has none)."""
    from fdigym.agents.rl.set_agent import NAME, SetAgentSettings
    from fdigym.agents.rl.set_training import settings_with, train_set_agent

    path = folder / f"{NAME}.pt"
    settings = settings_with(SetAgentSettings(), seed=args.seed, timesteps=args.timesteps)
    teachers = folder if (folder / "mlp-glr-sets.pt").is_file() else None
    info = train_set_agent(
        path, settings, teachers=teachers, progress=not args.no_progress, command=command
    )
    v = info["validation"]
    print(
        f"{NAME}: {path} ({info['training_seconds']:.0f} s, {info['recorded_episodes']} "
        f"episodes recorded; validation score {v['score']:.3f} at "
        f"{info['selected_timesteps']} decisions)"
    )
    return 0


def _train_pretrained(args: TrainArgs, command: str) -> list[dict]:
    """``fdigym train pretrained``: every shipped model into ``--out`` (the package's folder
    by default), the track's first; the summaries of the board's."""
    from fdigym.agents.common import PRETRAINED_FOLDER
    from fdigym.agents.pretrained import AGENTS, CLASSIFIERS
    from fdigym.agents.rl import RLSettings
    from fdigym.agents.sweep import summary, train_model
    from fdigym.agents.train import ClassifierSettings

    out = check_writable(args.out) if args.out else PRETRAINED_FOLDER
    jobs = [("classifier", k, ClassifierSettings.for_kind(k, seed=args.seed)) for k in CLASSIFIERS]
    jobs += [("rl", a, RLSettings.of_entry(a, seed=args.seed)) for a in AGENTS]
    _train_multi_label(args, command, out)
    _train_rl_sets(args, command, out)
    # The agents read the classifiers just trained into ``out`` (their teacher).
    progress = not args.no_progress
    return [
        summary(
            train_model(w, n, out / f"{n}.pt", c, progress=progress, command=command, teachers=out)
        )
        for w, n, c in jobs
    ]
