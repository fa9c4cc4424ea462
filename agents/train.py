"""Training entry points for the learned isolators, one readable path from data to model:
episodes from ``standard/train`` seeds -> labelled windows -> a torch classifier trained with
cross-entropy -> a stopping rule calibrated on fault-free validation episodes -> validation
metrics -> a checkpoint and its model card.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from fdigym import __version__
from fdigym.agents.classifiers import (
    ARCHITECTURES,
    LearnedIsolator,
    build_model,
    save_checkpoint,
)
from fdigym.agents.datasets import generate_dataset, training_episodes
from fdigym.envs.ge21_env import simulate_observations
from fdigym.envs.rollout import run_episodes
from fdigym.isolation import threshold_for_false_alarm_rate
from fdigym.metrics import compute_metrics


def calibrate_threshold(
    isolator: LearnedIsolator, fault_free_obs: np.ndarray, false_alarm_rate: float
) -> float:
    """Log-odds threshold for the false-alarm target on fault-free episodes ``(E, T, d)``.

    The statistic is the largest log-odds of a component against ``none``; requiring the
    same component over the persistence window only makes alarms rarer, so the target holds.
    The threshold is at least 0 (a component more likely than ``none``).
    """
    isolator.reset(len(fault_free_obs))
    done = np.zeros(len(fault_free_obs), dtype=bool)
    stats = [
        isolator.log_odds(fault_free_obs[:, k], done).max(axis=1)
        for k in range(fault_free_obs.shape[1])
    ]
    return float(
        threshold_for_false_alarm_rate(
            np.stack(stats, axis=1), false_alarm_rate, isolator.persistence, floor=0.0
        )
    )


def validation_metrics(
    isolator: LearnedIsolator, options: list[dict], seed: int | list[int]
) -> dict:
    """Metrics of an isolator on validation episodes (training seeds, never test seeds)."""
    records = run_episodes(isolator, options, seed=seed)
    onset = np.array(
        [min((f["onset"] for f in o.get("faults") or []), default=np.inf) for o in options]
    )
    metrics = compute_metrics(
        records.outcome,
        records.declared,
        [[f["component"] for f in o.get("faults") or []] for o in options],
        records.delay,
        np.minimum(onset, records.t_end),
        records.us_per_engine_step,
    )
    keep = (
        "balanced_accuracy",
        "isolation_accuracy",
        "false_alarm_rate",
        "missed_detection_rate",
        "median_delay_s",
        "recall",
        "us_per_engine_step",
    )
    return {k: metrics[k] for k in keep}


@dataclass(frozen=True)
class ClassifierSettings:
    """Training settings of a classifier (one home for their defaults; recorded on the model
    card): ``standard/train`` episodes for training and validation, window and stride of the
    samples, at most ``epochs`` or ``time_limit_s`` seconds of optimisation, the batch and
    learning rate, the stopping rule's persistence and false-alarm target, the seed."""

    episodes: int = 700
    validation_episodes: int = 210
    window: int = 25
    stride: int = 8
    epochs: int = 30
    time_limit_s: float = 300.0
    batch_size: int = 512
    learning_rate: float = 2e-3
    persistence: int = 5
    false_alarm_rate: float = 0.01
    seed: int = 0


def train_classifier(
    kind: str,
    out: str | Path,
    settings: ClassifierSettings | None = None,
    *,
    progress: bool = True,
    command: str = "",
) -> dict[str, Any]:
    """Train classifier ``kind`` and write ``out`` (checkpoint) and ``out`` + ``.md`` (card).

    Training stops after ``c.epochs`` or ``c.time_limit_s`` seconds of optimisation, whichever
    comes first; a checkpoint is written after every epoch, so an interrupted run keeps the
    last one. TensorBoard logs go to ``runs/tensorboard/<out stem>/``.
    """
    from torch.utils.tensorboard import SummaryWriter

    c = settings or ClassifierSettings()
    from tqdm.auto import tqdm

    if kind not in ARCHITECTURES:
        raise ValueError(f"classifier kind {kind!r} is not one of {list(ARCHITECTURES)}")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(c.seed)
    rng = np.random.default_rng(c.seed)
    started = time.perf_counter()
    obs_mode = ARCHITECTURES[kind].obs_mode
    seeds, options = training_episodes(c.episodes)
    data = generate_dataset(
        seeds, options, obs_mode=obs_mode, window=c.window, stride=c.stride, progress=progress
    )
    val_seeds, val_options = training_episodes(c.validation_episodes, first=c.episodes)
    X, y = torch.from_numpy(data.X), torch.from_numpy(data.y)
    model = build_model(kind, c.window, X.shape[-1])
    flat = X.reshape(-1, X.shape[-1])
    model.standardize.mean.copy_(flat.mean(0))
    model.standardize.std.copy_(flat.std(0).clamp_min(1e-6))
    counts = torch.bincount(y, minlength=7).float()
    weights = counts.sum() / (7 * counts.clamp_min(1))
    loss_fn = nn.CrossEntropyLoss(weight=weights)
    optimiser = torch.optim.Adam(model.parameters(), lr=c.learning_rate)
    writer = SummaryWriter(log_dir=str(Path("runs") / "tensorboard" / out.stem))
    history, optimising, step = [], 0.0, 0
    bar = tqdm(range(c.epochs), desc=f"train {kind}", disable=not progress, leave=False)
    for epoch in bar:
        t0 = time.perf_counter()
        model.train()
        order = torch.from_numpy(rng.permutation(len(y)))
        total = 0.0
        for start in range(0, len(y), c.batch_size):
            batch = order[start : start + c.batch_size]
            loss = loss_fn(model(X[batch]), y[batch])
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            total += float(loss.detach()) * len(batch)
            writer.add_scalar("loss/batch", float(loss.detach()), step)
            step += 1
        optimising += time.perf_counter() - t0
        history.append(total / len(y))
        writer.add_scalar("loss/epoch", history[-1], epoch)
        bar.set_postfix(loss=f"{history[-1]:.4f}")
        model.eval()
        save_checkpoint(out, model, kind, c.window, 0.0, c.persistence, {"epoch": epoch})
        if optimising > c.time_limit_s:
            break
    bar.close()
    fault_free = simulate_observations(
        len(val_options),
        seed=int(val_seeds[0]),
        obs_mode=obs_mode,
        options=[{**o, "faults": []} for o in val_options],
    )
    isolator = LearnedIsolator(
        model, name=kind, window=c.window, threshold=0.0, persistence=c.persistence
    )
    isolator.threshold = calibrate_threshold(isolator, fault_free, c.false_alarm_rate)
    metrics = validation_metrics(isolator, val_options, seed=[int(x) for x in val_seeds])
    writer.add_scalar("validation/balanced_accuracy", metrics["balanced_accuracy"], 0)
    writer.close()
    card = {
        "kind": kind,
        "obs_mode": obs_mode,
        "command": command,
        "seed": c.seed,
        "settings": asdict(c),
        "fdigym_version": __version__,
        "training_seconds": round(time.perf_counter() - started, 1),
        "optimisation_seconds": round(optimising, 1),
        "epochs": len(history),
        "train_episodes": c.episodes,
        "train_seeds": [seeds[0], seeds[-1]],
        "validation_episodes": c.validation_episodes,
        "validation_seeds": [val_seeds[0], val_seeds[-1]],
        "windows": len(y),
        "window": c.window,
        "stride": c.stride,
        "threshold": isolator.threshold,
        "persistence": c.persistence,
        "false_alarm_target": c.false_alarm_rate,
        "loss_history": [round(v, 5) for v in history],
        "parameters": sum(p.numel() for p in model.parameters()),
        "validation": metrics,
    }
    save_checkpoint(out, model, kind, c.window, isolator.threshold, c.persistence, card)
    write_model_card(out.with_suffix(".md"), card)
    return card


def write_model_card(path: Path, card: dict[str, Any]) -> None:
    """A markdown model card: the command, seeds, training time and validation metrics."""
    v = card["validation"]
    delay = "-" if v["median_delay_s"] is None else f"{v['median_delay_s']:.2f}"
    recall = ", ".join(
        f"{k} {x:.2f}" if x is not None and np.isfinite(x) else f"{k} -"
        for k, x in v["recall"].items()
    )
    lines = [
        f"# {card['kind']}",
        "",
        f"- command: `{card['command']}`" if card.get("command") else "- command: (API call)",
        f"- seed: {card['seed']}; fdigym {card['fdigym_version']}",
        f"- training time on this machine: {card['training_seconds']} s "
        f"({card['optimisation_seconds']} s optimising, {card['epochs']} epochs)",
    ]
    if "settings" in card:
        lines.append(f"- settings: `{json.dumps(card['settings'], sort_keys=True)}`")
    if "windows" in card:
        lines += [
            f"- data: {card['train_episodes']} standard/train episodes (seeds "
            f"{card['train_seeds'][0]}-{card['train_seeds'][1]}), {card['windows']} windows of "
            f"{card['window']} samples ({card['obs_mode']}), stride {card['stride']}",
            f"- stopping rule: log-odds > {card['threshold']:.3f} for {card['persistence']} "
            f"samples (fault-free validation, false-alarm target {card['false_alarm_target']})",
            f"- parameters: {card['parameters']}",
        ]
    lines += [
        f"- validation ({card['validation_episodes']} standard/train episodes, seeds "
        f"{card['validation_seeds'][0]}-{card['validation_seeds'][1]}): balanced accuracy "
        f"{v['balanced_accuracy']:.3f}, isolation accuracy {v['isolation_accuracy']:.3f}, "
        f"false-alarm rate {v['false_alarm_rate']:.3f}, missed {v['missed_detection_rate']:.3f},"
        f" median delay {delay} s",
        f"- recall: {recall}",
        "",
        "```json",
        json.dumps({k: c for k, c in card.items() if k != "loss_history"}, indent=1, default=float),
        "```",
        "",
    ]
    path.write_text("\n".join(lines))
