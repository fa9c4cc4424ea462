"""``mlp-glr-sets``: a multi-label classifier for the multi-fault track: a sigmoid head per
component on the likelihood-ratio statistics of the GLR set bank, trained on ``multi/train``.

Features (:class:`SetFeatures`): the statistics of ``glr-sets``'s test
(:mod:`fdigym.baselines.glr_sets`: six single and fifteen pair hypotheses, seven profiles
each) as ``log(1 + Lambda_hp)``, each against the largest (so that how the hypotheses compare
reads alike at any signal-to-noise ratio), and the largest itself; the bank's stale-sensor
flags and the operating point over 9; ready once the bank's start-up reference is learned.

Training episodes: those of ``multi/train``, each on an engine of any age at any power setting
(drawn from its seed), in turn under each of :attr:`MultiLabelSettings.loops` (the regulator
closed, and open: its statistics differ in what the loop feeds back) at the default noise.
Labels: per sample and component, whether that component's fault is active (the sample at or
after its onset). The model (an MLP, two hidden layers) outputs a
logit per component; its training minimizes the binary cross-entropy on every ``stride``-th
sample of the ready rows, keeping the weights of least loss on held-out episodes.

Decision: a component whose logit stays above the threshold for ``persistence`` samples is
declared (one per sample, the highest logit first). The first threshold is calibrated, as
every entry's, on the fault-free engines of the task's false-alarm specification for its rate
(the per-episode peaks of the largest logit, by the exponential tail), and is never below
:attr:`MultiLabelSettings.least_logit`: where noise is small the fault-free peaks are low and
do not bound what a faulty engine's misfit does. Once a component is declared the others need
the least logit (an engine with a declared failure is not a fault-free engine).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch
from torch import nn

from fdigym.agents.common import (
    CALIBRATION_CODE,
    TrainedIsolator,
    read_checkpoint,
    torch_threads,
    weights_digest,
    write_checkpoint,
)
from fdigym.baselines.glr_sets import GLRSetStatistics
from fdigym.envs.core import Episode
from fdigym.envs.ge21 import COMPONENTS
from fdigym.envs.ge21_env import EnvConfig, simulate_observations
from fdigym.envs.multi_episodes import multi_options
from fdigym.envs.task import Task
from fdigym.isolation import (
    FIRST_DECLARATION,
    KEEP_WATCHING,
    LOG_ODDS_CEILING,
    Family,
    calibrated,
    persistent_level,
    readings_with_operating_point,
)
from fdigym.splits import SEED_RANGES

FORMAT = "fdigym.multi-label/2"
NAME = "mlp-glr-sets"
#: Episodes simulated at once while features are computed (memory stays bounded).
CHUNK = 300


@dataclass(frozen=True)
class MultiLabelSettings:
    """How ``mlp-glr-sets`` is trained (CleanRL's ``Args``: every default in one place)."""

    episodes: int = 2400  # multi/train episodes (the last tenth hold out the validation)
    stride: int = 4  # samples between training rows of an episode
    hidden: int = 256
    epochs: int = 40
    time_limit_s: float = 240.0
    batch_size: int = 4096
    learning_rate: float = 1e-3
    persistence: int = 5
    #: The loops the training episodes run in, in turn (on 600 multi/dev episodes, with the
    #: absolute statistics and a second threshold of 1: trained on both 0.511 against 0.474
    #: trained closed only, in closed loop; 0.433 against 0.417 in open loop).
    loops: tuple[str, ...] = ("closed", "open")
    #: The least logit a declaration needs (odds of 20 to 1), and all a second one needs;
    #: chosen on 600 multi/dev episodes in four configurations (closed loop, open loop, open
    #: without noise, open with twice the noise): worst 0.374 against 0.200 without it (the
    #: noise-free engines, where the calibrated threshold is -3.9) and 0.276 at 0.
    least_logit: float = 3.0
    seed: int = 0


class SetFeatures:
    """The classifier's input per row and sample (module docstring) and whether it is ready.

    The statistics against the largest, on 600 multi/dev episodes (trained on both loops,
    second threshold 1), against the statistics as they are: 0.506 / 0.511 in closed loop,
    0.462 / 0.433 open, 0.386 / 0.339 open with twice the noise; noise free both 0.200 (the
    least logit is what helps there)."""

    features = 21 * 7 + 1 + 3 + 1

    def __init__(self, task: Task | dict | None = None):
        self.bank = GLRSetStatistics(task=task, threshold=np.inf)

    def reset(self, n: int) -> None:
        self.bank.reset(n)

    def update(self, obs: np.ndarray, done: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Features ``(n, features)`` (float32) and readiness ``(n,)`` after this sample."""
        self.bank.act(obs, done)
        stats = np.log1p(self.bank.profile_statistics.reshape(len(obs), -1))
        top = stats.max(axis=1, keepdims=True)
        flags = self.bank.stale_readings.astype(float)
        power = obs[:, 6:7] / 9.0
        features = np.hstack([stats - top, top, flags, power]).astype(np.float32)
        return features, self.bank.referenced.copy()


def set_dataset(
    episodes: Sequence[Episode],
    stride: int,
    progress: Callable[[int], None] | None = None,
    env_kwargs: dict | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Training rows of ``episodes`` in the configuration ``env_kwargs`` (default: closed
    loop, default noise): features ``(rows, F)``, labels ``(rows, 6)`` (each component's
    fault active) and each row's episode index."""
    env_kwargs = dict(env_kwargs or {})
    X, Y, index = [], [], []
    for start in range(0, len(episodes), CHUNK):
        part = episodes[start : start + CHUNK]
        obs = simulate_observations(
            len(part),
            seed=[e.seed for e in part],
            options=[e.options for e in part],
            observe_operating_point=True,
            **env_kwargs,
        )
        onset = np.full((len(part), len(COMPONENTS)), np.inf)
        for i, e in enumerate(part):
            for f in e.faults:
                onset[i, COMPONENTS.index(f.component)] = f.onset
        stream = SetFeatures(env_kwargs)
        stream.reset(len(part))
        dt = EnvConfig().dt
        done = np.ones(len(part), dtype=bool)
        for k in range(obs.shape[1]):
            features, ready = stream.update(obs[:, k], done)
            done[:] = False
            if k % stride == 0 and ready.any():
                X.append(features[ready])
                Y.append(k * dt >= onset[ready])
                index.append(start + np.flatnonzero(ready))
        if progress is not None:
            progress(len(part))
    return np.concatenate(X), np.concatenate(Y), np.concatenate(index)


def training_episodes(n: int, first: int = 0) -> list[Episode]:
    """``n`` episodes of ``multi/train`` from its ``first`` (its generator on its seeds), each
    on an engine of any age (deterioration 0-1) at any power setting (1-9), drawn from its
    seed: the engines the threshold is calibrated on, which ``multi/train`` alone never
    shows."""
    start = SEED_RANGES["multi/train"][0]
    config = EnvConfig()
    episodes = []
    for k in range(first, first + n):
        seed = start + k
        rng = np.random.default_rng([seed, 1])
        options = {
            **multi_options(seed, k),
            "operating_point": round(float(rng.uniform(1.0, 9.0)), 4),
            "deterioration": round(float(rng.uniform(0.0, 1.0)), 3),
        }
        episodes.append(Episode.resolve(config, seed, options))
    return episodes


def build_model(features: int, hidden: int) -> nn.Module:
    """The MLP: two hidden layers, a logit per component."""
    return nn.Sequential(
        nn.Linear(features, hidden),
        nn.ReLU(),
        nn.Linear(hidden, hidden),
        nn.ReLU(),
        nn.Linear(hidden, len(COMPONENTS)),
    )


class SetClassifier(TrainedIsolator):
    """``mlp-glr-sets`` as an isolator of ``fdigym/GE21Multi-v0`` (module docstring)."""

    #: The board's one line on this entry.
    description = (
        "A trained multi-label classifier of GLR set statistics, naming failed components one "
        "at a time"
    )

    name: ClassVar[str] = NAME
    obs_mode: ClassVar[str] = "raw"
    observe_operating_point: ClassVar[bool] = True
    family: ClassVar[Family] = Family.LEARNED
    declares_sets: ClassVar[bool] = True

    def __init__(
        self,
        model: nn.Module,
        normalization: tuple[np.ndarray, np.ndarray],
        settings: MultiLabelSettings,
        task: Task | dict | None = None,
        checkpoint: Path | None = None,
        info: dict | None = None,
        threshold: float | None = None,
    ):
        super().__init__(name=NAME, task=task, checkpoint=checkpoint, calibrate=None)
        self.training = dict(info or {})
        self.model, self.settings = model.eval(), settings
        self.mean, self.std = (np.asarray(a, dtype=np.float32) for a in normalization)
        self.threshold = threshold
        self.features = SetFeatures(self.task)

    @classmethod
    def from_checkpoint(cls, path: str | Path, task: Task | dict | None = None) -> SetClassifier:
        """The classifier saved by :func:`train_set_classifier` at ``path``, for ``task``."""
        data = read_checkpoint(path, FORMAT, "a multi-label checkpoint of fdigym train")
        settings = MultiLabelSettings(
            **{**data["settings"], "loops": tuple(data["settings"]["loops"])}
        )
        model = build_model(SetFeatures.features, settings.hidden)
        model.load_state_dict(data["state_dict"])
        normalization = (data["mean"].numpy(), data["std"].numpy())
        return cls(model, normalization, settings, task, Path(path), data.get("info"))

    def logits(self, features: np.ndarray) -> np.ndarray:
        """Logits ``(n, 6)`` of features ``(n, F)``."""
        x = torch.from_numpy((features - self.mean) / self.std)
        with torch_threads(self.threads), torch.inference_mode():
            return self.model(x).numpy()

    @property
    def network(self) -> nn.Module:
        return self.model

    def _start(self, n: int) -> None:
        self.features.reset(n)
        self._declared = np.zeros((n, len(COMPONENTS)), dtype=bool)
        self._above = np.zeros((n, len(COMPONENTS)), dtype=np.int64)
        self.top_logit = np.full(n, -np.inf)

    def act(self, obs: np.ndarray, done: np.ndarray) -> np.ndarray:
        """Actions ``(n,)``: at most one component declared per row and sample."""
        obs = readings_with_operating_point(obs, NAME)
        done = np.asarray(done, dtype=bool)
        self._declared[done], self._above[done] = False, 0
        features, ready = self.features.update(obs, done)
        z = np.where(ready[:, None], self.logits(features), -np.inf)
        self.top_logit = z.max(axis=1)
        least = self.settings.least_logit
        first = np.inf if self.threshold is None else max(self.threshold, least)
        level = np.where(self._declared.any(axis=1), least, first)[:, None]
        self._above = np.where(z > level, self._above + 1, 0)
        due = (self._above >= self.settings.persistence) & ~self._declared
        choice = np.argmax(np.where(due, z, -np.inf), axis=1)
        go = due.any(axis=1)
        self._declared[np.flatnonzero(go), choice[go]] = True
        return np.where(go, FIRST_DECLARATION + choice, KEEP_WATCHING)

    def calibrate(self) -> float:
        """The threshold on the logits for the false-alarm target (module docstring)."""
        spec = self.task.false_alarms
        kwargs = self.task.calibration_kwargs(self)
        key = [
            NAME,
            weights_digest(self.model.state_dict()),
            kwargs,
            spec.key(),
            self.settings.persistence,
        ]

        def peaks() -> float:
            seeds, options = spec.calibration_engines()
            obs = simulate_observations(len(seeds), seed=seeds, options=options, **kwargs)
            self.threshold = None
            self._start(len(seeds))
            top = np.empty(obs.shape[:2])
            done = np.ones(len(seeds), dtype=bool)
            for k in range(obs.shape[1]):
                self.act(obs[:, k], done)
                top[:, k] = self.top_logit
                done[:] = False
            level = persistent_level(np.maximum(top, -50.0), self.settings.persistence)
            return float(spec.threshold(level, floor=-50.0))

        return float(calibrated(key, peaks, CALIBRATION_CODE, (-50.0, LOG_ODDS_CEILING)))


def train_set_classifier(
    out: str | Path,
    settings: MultiLabelSettings = MultiLabelSettings(),
    progress: bool = True,
    command: str = "fdigym train multi-label",
) -> dict:
    """Train ``mlp-glr-sets`` on ``multi/train`` and save its checkpoint at ``out`` with its
    model card beside it (``.md``): what it measured (training seconds, validation loss,
    rows)."""
    from tqdm.auto import tqdm

    begin = time.perf_counter()
    torch.manual_seed(settings.seed)
    episodes = training_episodes(settings.episodes)
    bar = tqdm(total=len(episodes), unit="episode", desc="features", disable=not progress)
    parts = []
    for j, loop in enumerate(settings.loops):
        rows = np.arange(j, len(episodes), len(settings.loops))
        X, Y, index = set_dataset(
            [episodes[k] for k in rows], settings.stride, bar.update, {"loop": loop}
        )
        parts.append((X, Y, rows[index]))
    bar.close()
    X, Y, index = (np.concatenate(column) for column in zip(*parts, strict=True))
    held = index >= int(0.9 * len(episodes))
    mean, std = X[~held].mean(axis=0), X[~held].std(axis=0) + 1e-3
    x = torch.from_numpy((X - mean) / std)
    y = torch.from_numpy(Y.astype(np.float32))
    model = build_model(X.shape[1], settings.hidden)
    best, epochs = _fit(model, x, y, held, settings)
    info = {
        "train_episodes": int(0.9 * len(episodes)),
        "training_seconds": time.perf_counter() - begin,
        "validation_loss": best,
        "rows": int(len(X)),
        "epochs": epochs,
        "parameters": sum(p.numel() for p in model.parameters()),
    }
    write_checkpoint(
        out,
        {
            "format": FORMAT,
            "state_dict": model.state_dict(),
            "mean": torch.from_numpy(mean),
            "std": torch.from_numpy(std),
            "settings": asdict(settings),
            "info": info,
        },
    )
    _write_card(Path(out).with_suffix(".md"), command, settings, info)
    return info


def _fit(
    model: nn.Module,
    x: torch.Tensor,
    y: torch.Tensor,
    held: np.ndarray,
    settings: MultiLabelSettings,
) -> tuple[float, int]:
    """Minimize the binary cross-entropy on the rows not ``held`` out, epoch after epoch
    until ``epochs`` or ``time_limit_s``; ``model`` ends with the weights of least held-out
    loss. Returns that loss and the epochs run."""
    optimizer = torch.optim.Adam(model.parameters(), lr=settings.learning_rate)
    loss_of = nn.BCEWithLogitsLoss()
    train_rows = torch.from_numpy(np.flatnonzero(~held))
    best, best_state, epochs = np.inf, None, 0
    started = time.perf_counter()
    for epoch in range(1, settings.epochs + 1):
        epochs = epoch
        model.train()
        for batch in train_rows[torch.randperm(len(train_rows))].split(settings.batch_size):
            optimizer.zero_grad()
            loss_of(model(x[batch]), y[batch]).backward()
            optimizer.step()
        model.eval()
        with torch.inference_mode():
            validation = float(loss_of(model(x[held]), y[held]))
        if validation < best:
            best, best_state = validation, {k: v.clone() for k, v in model.state_dict().items()}
        if time.perf_counter() - started > settings.time_limit_s:
            break
    model.load_state_dict(best_state)
    return best, epochs


def _write_card(path: Path, command: str, settings: MultiLabelSettings, info: dict) -> None:
    """The model card: what the model is, the command that trained it, its measurements."""
    lines = [
        f"# {NAME}",
        "",
        "The multi-fault track's classifier (`fdigym.agents.multi_label`): a sigmoid head per",
        "component on the GLR set bank's statistics, trained on `multi/train`.",
        "",
        f"- command: `{command}`",
        f"- settings: `{asdict(settings)}`",
    ]
    for key, value in info.items():
        shown = f"{value:.4g}" if isinstance(value, float) else str(value)
        lines.append(f"- {key.replace('_', ' ')}: {shown}")
    path.write_text("\n".join(lines) + "\n")
