"""Training sweeps over seeds: one model and model card per seed, trained one after another
(``local``) or as Ray Tune trials (``ray``, the optional extra), each trial writing its own
checkpoint and card next to ``out`` (``<stem>-seed<k>.pt``)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from fdigym.agents.rl import RLSettings, train_rl
from fdigym.agents.train import (
    ClassifierSettings,
    TrainingData,
    train_classifier,
    training_data,
)

#: Where Ray Tune keeps its experiment records.
TUNE_STORAGE = Path("runs") / "tune"


def seed_path(out: str | Path, seed: int) -> Path:
    """The checkpoint of seed ``seed`` of a sweep written to ``out``."""
    out = Path(out)
    return out.with_name(f"{out.stem}-seed{seed}{out.suffix or '.pt'}")


def train_model(
    what: str,
    name: str,
    out: str | Path,
    settings: ClassifierSettings | RLSettings,
    *,
    progress: bool = True,
    command: str = "",
    teachers: str | Path | None = None,
    data: TrainingData | None = None,
) -> dict[str, Any]:
    """Train classifier or RL agent ``name`` with ``settings`` (an agent reads its teacher
    from the folder ``teachers``, the shipped one by default; a classifier trains on ``data``,
    :func:`~fdigym.agents.train.training_data`, when given); its model card."""
    if what == "classifier":
        return train_classifier(name, out, settings, progress=progress, command=command, data=data)
    return train_rl(
        settings.algo, out, settings, progress=progress, command=command, teachers=teachers
    )


#: The figures of a model card that a sweep reports per trial (:func:`summary`).
SUMMARY_KEYS = (
    "kind",
    "seed",
    "training_seconds",
    "balanced_accuracy",
    "a8_recall",
    "false_alarm_rate",
    "median_delay_s",
)


def summary(card: dict[str, Any]) -> dict[str, Any]:
    """The :data:`SUMMARY_KEYS` figures of a model card."""
    v = card["validation"]
    values = (
        card["kind"],
        card.get("seed"),
        card["training_seconds"],
        v["balanced_accuracy"],
        v["recall"]["A8"],
        v["false_alarm_rate"],
        v["median_delay_s"],
    )
    return dict(zip(SUMMARY_KEYS, values, strict=True))


def _trial(config: dict[str, Any]) -> None:
    """One Ray Tune trial: train the seed's model, report its card's figures."""
    from ray import tune

    os.chdir(config["cwd"])  # Tune starts trials in their own folders; paths are the driver's
    kind = ClassifierSettings if config["what"] == "classifier" else RLSettings
    settings = replace(kind(**config["settings"]), seed=config["seed"])
    card = train_model(
        config["what"],
        config["name"],
        seed_path(config["out"], config["seed"]),
        settings,
        progress=False,
        command=config["command"],
    )
    tune.report(summary(card))


def run_sweep(
    what: str,
    name: str,
    out: str | Path,
    settings: ClassifierSettings | RLSettings,
    seeds: Sequence[int],
    *,
    executor: str = "local",
    progress: bool = True,
    command: str = "",
) -> list[dict[str, Any]]:
    """Train one model per seed in ``seeds`` (``settings`` otherwise); the per-seed
    :func:`summary` rows, in seed order."""
    if executor not in ("local", "ray"):
        raise ValueError(f"--executor {executor!r} is not one of ['local', 'ray']")
    if executor == "local":
        # The seeds of a classifier sweep share their training data (it does not depend on
        # the seed): generated once, not once per seed.
        shared = (
            {"data": training_data(name, settings, progress=progress)}
            if what == "classifier" and len(seeds) > 1
            else {}
        )
        return [
            summary(
                train_model(
                    what,
                    name,
                    seed_path(out, s),
                    replace(settings, seed=s),
                    progress=progress,
                    command=command,
                    **shared,
                )
            )
            for s in seeds
        ]
    return _ray_sweep(what, name, out, settings, seeds, command)


def _ray_sweep(
    what: str,
    name: str,
    out: str | Path,
    settings: ClassifierSettings | RLSettings,
    seeds: Sequence[int],
    command: str,
) -> list[dict[str, Any]]:
    """:func:`run_sweep` as Ray Tune trials, one per seed."""
    try:
        from ray import tune
    except ImportError:
        raise ValueError("--executor ray needs Ray Tune: pip install 'fdigym[ray]'") from None
    config = {
        "what": what,
        "name": name,
        "out": str(Path(out).resolve()),
        "settings": asdict(settings),
        "cwd": os.getcwd(),
        "command": command,
        "seed": tune.grid_search(list(seeds)),
    }
    tuner = tune.Tuner(
        _trial,
        param_space=config,
        run_config=tune.RunConfig(
            name=f"{name}-sweep", storage_path=str(TUNE_STORAGE.resolve()), verbose=0
        ),
    )
    grid = tuner.fit()
    failed = [r for r in grid if r.error is not None]
    if failed:
        raise ValueError(f"{len(failed)} of {len(grid)} trials failed: {failed[0].error}")
    rows = [{k: r.metrics[k] for k in SUMMARY_KEYS} for r in grid]
    return sorted(rows, key=lambda row: row["seed"])
