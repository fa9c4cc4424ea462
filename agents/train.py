"""Training entry points for the learned isolators, one readable path from data to model:
episodes from ``standard/train`` seeds (ages randomized) -> the classifier's stream at sampled
moments -> a torch classifier trained with cross-entropy -> a stopping rule calibrated on
fault-free episodes of seeds of their own -> validation metrics -> a checkpoint and its model
card.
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
from fdigym.agents.architectures import ARCHITECTURES, CONSTANT_FEATURE_STD, build_model
from fdigym.agents.classifiers import LearnedIsolator, fault_free_peaks, save_checkpoint
from fdigym.agents.datasets import Dataset, generate_dataset, training_episodes
from fdigym.checks import integer, numeric_fields, positive_seconds, real
from fdigym.envs.config import BayesRisk
from fdigym.envs.ge21 import COMPONENTS
from fdigym.envs.rollout import run_episodes
from fdigym.faults import parse_faults
from fdigym.intervals import wilson_interval
from fdigym.isolation import FalseAlarmSpec
from fdigym.metrics import metrics_of_episodes
from fdigym.splits import SEED_RANGES

#: First seed of the fault-free episodes of training (the RL entries' quiet episodes): 800,000
#: above the training and validation episodes (which count up from the range's start), below
#: the calibration seeds of :class:`fdigym.isolation.FalseAlarmSpec`.
CALIBRATION_SEED = SEED_RANGES["standard/train"][0] + 800_000


@dataclass(frozen=True)
class ClassifierSettings:
    """Training settings of a classifier (one home for their defaults; recorded on the model
    card): ``standard/train`` episodes for training (engine ages drawn from
    ``deterioration``) and validation, ``samples_per_episode`` samples of a ``window`` each,
    at most ``epochs`` or ``time_limit_s`` seconds of optimisation, the batch and learning
    rate, the stopping rule's persistence, the posterior odds the declared component must
    have over its best rival (measured on 1400 validation episodes of ``mlp-innov``: balanced
    accuracy 0.879 with none, 0.951 at odds e^2, 0.975 at 100, 0.946 at e^7), its false-alarm
    target and the fault-free
    ``calibration_episodes`` that set it, the seed."""

    episodes: int = 50_000
    samples_per_episode: int = 24
    deterioration: tuple[float, float] = (0.0, 1.0)
    validation_episodes: int = 700
    calibration_episodes: int = FalseAlarmSpec.episodes
    window: int = 25
    epochs: int = 30
    time_limit_s: float = 300.0
    batch_size: int = 1024
    learning_rate: float = 2e-3
    persistence: int = 5
    isolation_odds: float = 100.0
    false_alarm_rate: float = FalseAlarmSpec.rate
    seed: int = 0

    @property
    def margin(self) -> float:
        """The isolation margin in log-odds, ``ln(isolation_odds)``."""
        return float(np.log(self.isolation_odds))

    @classmethod
    def for_kind(cls, kind: str, **overrides: Any) -> ClassifierSettings:
        """The settings of classifier ``kind`` (the defaults, with the family's own from
        :data:`KIND_SETTINGS`), with ``overrides`` (``None`` values are ignored)."""
        if kind not in ARCHITECTURES:
            raise ValueError(f"classifier kind {kind!r} is not one of {list(ARCHITECTURES)}")
        given = {k: v for k, v in overrides.items() if v is not None}
        return cls(**{**KIND_SETTINGS.get(kind, {}), **given})

    def __post_init__(self) -> None:
        numeric_fields(self)
        positive_seconds("time_limit_s", self.time_limit_s)
        for name in (
            "episodes",
            "samples_per_episode",
            "validation_episodes",
            "calibration_episodes",
            "window",
            "epochs",
            "batch_size",
            "persistence",
        ):
            integer(name, getattr(self, name), low=1)
        real("learning_rate", self.learning_rate, low=0.0, low_open=True)
        real("isolation_odds", self.isolation_odds, low=1.0)
        real("false_alarm_rate", self.false_alarm_rate, low=0.0, high=1.0, low_open=True)
        used = self.episodes + self.validation_episodes
        room = CALIBRATION_SEED - SEED_RANGES["standard/train"][0]
        if used > room:
            raise ValueError(
                f"episodes + validation_episodes = {used} would reach the calibration seeds "
                f"({CALIBRATION_SEED}); at most {room}"
            )


#: Each family's own settings (the shipped models are trained with these): the innovation MLP
#: sees one sample; the convolutional families, slower per sample, take fewer samples per
#: episode so that data, training, calibration and validation fit in 10 minutes on 2 cores.
KIND_SETTINGS: dict[str, dict[str, Any]] = {
    "mlp-innov": {"window": 1},
    "mlp-glr": {"window": 1, "time_limit_s": 150.0},
    "cnn-raw": {"samples_per_episode": 8, "time_limit_s": 240.0},
    "minirocket-raw": {"samples_per_episode": 8, "time_limit_s": 240.0},
    "tcn-both": {"samples_per_episode": 8, "time_limit_s": 120.0},
    "mlp-gpv": {"samples_per_episode": 12, "time_limit_s": 240.0},
}


def calibrate(isolator: LearnedIsolator, c: ClassifierSettings) -> dict[str, Any]:
    """Set the isolator's threshold for ``c.false_alarm_rate`` on ``c.calibration_episodes``
    fault-free episodes (:class:`fdigym.isolation.FalseAlarmSpec`, at least 0: a component
    more likely than ``none``); the achieved rate on them and its Wilson interval. The peaks
    ignore the isolation margin, which only makes alarms rarer."""
    # The checkpoint's threshold, a floor for the watched one, which adds the corner engines.
    spec = FalseAlarmSpec(
        rate=c.false_alarm_rate, episodes=c.calibration_episodes, corner_share=0.0
    )
    seeds = spec.seeds().tolist()
    peaks = fault_free_peaks(isolator, seeds)
    isolator.threshold = spec.threshold(peaks, floor=0.0)
    alarms = int(np.sum(peaks > isolator.threshold))
    low, high = wilson_interval(alarms, len(peaks))
    return {
        "episodes": len(peaks),
        "seeds": [seeds[0], seeds[-1]],
        "false_alarms": alarms,
        "false_alarm_rate": alarms / len(peaks),
        "wilson95": [low, high],
    }


def validation_episodes(c: ClassifierSettings) -> tuple[list[int], list[dict]]:
    """Seeds and options of the validation episodes of settings ``c``: the
    ``standard/train`` episodes right after the training ones, ages drawn alike."""
    return training_episodes(c.validation_episodes, first=c.episodes, deterioration=c.deterioration)


def validation_metrics(
    isolator: LearnedIsolator,
    options: list[dict],
    seed: int | list[int],
    risk: BayesRisk | None = None,
) -> dict:
    """Metrics of an isolator on validation episodes (training seeds, never test seeds); with
    ``risk``, also its mean Bayes risk per episode (``bayes_risk``)."""
    records = run_episodes(isolator, options, seed=seed)
    faults = [parse_faults(o.get("faults") or [], COMPONENTS) for o in options]
    metrics = metrics_of_episodes(
        faults,
        records.outcome,
        records.declared,
        records.delay,
        records.t_end,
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
    kept = {k: metrics[k] for k in keep}
    if risk is not None:
        onset = [min((f.onset for f in fs), default=np.inf) for fs in faults]
        risks = risk.episode_risks(records.outcome, records.delay, onset, records.t_end)
        kept["bayes_risk"] = float(risks.mean())
    return kept


def fit(
    model: nn.Module, kind: str, data: Dataset, c: ClassifierSettings, out: Path, progress: bool
) -> tuple[list[float], float]:
    """Cross-entropy training (class-balanced; each sample's loss capped at the model's
    ``loss_cap`` where it has one) for ``c.epochs`` or ``c.time_limit_s`` seconds
    of optimisation; a checkpoint after every epoch, so an interrupted run keeps the last one;
    TensorBoard logs in ``runs/tensorboard/<out stem>/``. The loss per epoch and the seconds
    spent optimising."""
    from torch.utils.tensorboard import SummaryWriter
    from tqdm.auto import tqdm

    X, y = torch.from_numpy(data.X), torch.from_numpy(data.y)
    flat = X.reshape(-1, X.shape[-1])
    model.standardize.mean.copy_(flat.mean(0))
    model.standardize.std.copy_(flat.std(0).clamp_min(CONSTANT_FEATURE_STD))
    with torch.no_grad():
        X = model.prepare(X, progress)
    counts = torch.bincount(y, minlength=7).float()
    weight = counts.sum() / (7 * counts.clamp_min(1))
    cap = model.loss_cap

    def loss_fn(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        w = weight[target]
        loss = nn.functional.cross_entropy(logits, target, reduction="none")
        if cap is not None:
            loss = loss.clamp(max=cap)
        return (w * loss).sum() / w.sum()

    optimiser = torch.optim.Adam(model.parameters(), lr=c.learning_rate)
    writer = SummaryWriter(log_dir=str(Path("runs") / "tensorboard" / out.stem))
    writer.add_text("settings", json.dumps(asdict(c)))
    rng = np.random.default_rng(c.seed)
    history, optimising, step = [], 0.0, 0
    bar = tqdm(range(c.epochs), desc=f"train {out.stem}", disable=not progress)
    for epoch in bar:
        t0 = time.perf_counter()
        model.train()
        order = torch.from_numpy(rng.permutation(len(y)))
        total = 0.0
        for start in range(0, len(y), c.batch_size):
            batch = order[start : start + c.batch_size]
            loss = loss_fn(model.trained_part(X[batch]), y[batch])
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            total += float(loss.detach()) * len(batch)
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
    writer.close()
    return history, optimising


@dataclass(frozen=True)
class TrainingData:
    """The samples a classifier trains on, the episode seeds they come from and the seconds
    generating them took (counted in the training time of every model trained on them)."""

    seeds: list[int]
    dataset: Dataset
    seconds: float


def training_data(kind: str, c: ClassifierSettings, *, progress: bool = True) -> TrainingData:
    """The training samples of classifier ``kind`` under ``c``: they depend on the episodes
    and the sampling, not on ``c.seed``, so the seeds of a sweep share them."""
    started = time.perf_counter()
    seeds, options = training_episodes(c.episodes, deterioration=c.deterioration)
    sampling = {"window": c.window, "samples_per_episode": c.samples_per_episode}
    dataset = generate_dataset(seeds, options, kind=kind, progress=progress, **sampling)
    return TrainingData(seeds, dataset, time.perf_counter() - started)


def train_classifier(
    kind: str,
    out: str | Path,
    settings: ClassifierSettings | None = None,
    *,
    progress: bool = True,
    command: str = "",
    data: TrainingData | None = None,
) -> dict[str, Any]:
    """Train classifier ``kind`` and write ``out`` (checkpoint) and ``out`` + ``.md`` (card);
    ``data`` is :func:`training_data` of the same kind and settings, generated when not given."""
    c = settings or ClassifierSettings.for_kind(kind)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    data = data or training_data(kind, c, progress=progress)
    started = time.perf_counter() - data.seconds  # the training time includes the data's
    seeds = data.seeds
    torch.manual_seed(c.seed)
    model = build_model(kind, c.window, data.dataset.X.shape[-1])
    history, optimising = fit(model, kind, data.dataset, c, out, progress)
    # Calibration and validation run thousands of rows: all of torch's threads.
    rule = {"threshold": 0.0, "persistence": c.persistence, "margin": c.margin}
    isolator = LearnedIsolator(
        model, name=kind, window=c.window, threads=torch.get_num_threads(), **rule
    )
    calibration = calibrate(isolator, c)
    val_seeds, val_options = validation_episodes(c)
    metrics = validation_metrics(isolator, val_options, seed=val_seeds)
    card = {
        "kind": kind,
        "obs_mode": ARCHITECTURES[kind].obs_mode,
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
        "windows": len(data.dataset.y),
        "window": c.window,
        "threshold": isolator.threshold,
        "persistence": c.persistence,
        "margin": c.margin,
        "false_alarm_target": c.false_alarm_rate,
        "calibration": calibration,
        "loss_history": [round(v, 5) for v in history],
        "parameters": sum(p.numel() for p in model.parameters()),
        "validation": metrics,
    }
    save_checkpoint(
        out, model, kind, c.window, isolator.threshold, c.persistence, card, margin=c.margin
    )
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
            f"{card['train_seeds'][0]}-{card['train_seeds'][1]}), {card['windows']} samples "
            f"of a window of {card['window']} ({card['obs_mode']})",
            _stopping_rule(card),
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


def _stopping_rule(card: dict[str, Any]) -> str:
    rule = (
        f"- stopping rule: log-odds > {card['threshold']:.3f} for {card['persistence']} "
        f"samples, ahead of its best rival by {card.get('margin', 0.0):.2f}, once the stream is "
        f"ready (false-alarm target {card['false_alarm_target']})"
    )
    cal = card.get("calibration")
    if cal is None:
        return rule
    low, high = cal["wilson95"]
    return (
        f"{rule}; set on {cal['episodes']} fault-free standard/train episodes (seeds "
        f"{cal['seeds'][0]}-{cal['seeds'][1]}, ages 0-1): {cal['false_alarms']} alarms, rate "
        f"{cal['false_alarm_rate']:.4f} (Wilson 95 % {low:.4f}-{high:.4f})"
    )
