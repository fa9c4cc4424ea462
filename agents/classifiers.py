"""The batch-first isolator of a torch classifier (:class:`LearnedIsolator`, on one of the
families of :mod:`fdigym.agents.architectures`), its checkpoints and the calibration of its
stopping rule on fault-free engines.

:class:`LearnedIsolator` turns posteriors into declarations with a stopping rule: a
component is declared when its log-odds against ``none`` (``logit_c - logit_none``, which
does not saturate as a float32 posterior does) stays above ``threshold`` for
``persistence`` samples, ahead of its best rival by an isolation margin, once the stream is
ready (a full window; the start-up reference learned: the raw families read the readings
whose trim is unknown against it, the innovation and GLR streams their residuals), the threshold
calibrated on fault-free episodes for a false-alarm target. Inference runs on ``threads``
torch threads (1 by default: on a busy 2-core machine more threads made small batches up to
80x slower).
Checkpoints load with ``torch.load(..., weights_only=True)`` only.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from fdigym.agents.architectures import N_CLASSES, WindowModel, build_model
from fdigym.agents.common import (
    CALIBRATION_CODE,
    TrainedIsolator,
    check_family,
    read_checkpoint,
    shipped_checkpoint,
    torch_threads,
    weights_digest,
    write_checkpoint,
)
from fdigym.envs.config import EnvConfig
from fdigym.envs.ge21_env import simulate_observations
from fdigym.envs.task import Task
from fdigym.isolation import (
    KEEP_WATCHING,
    LOG_ODDS_CEILING,
    Family,
    calibrated,
    declare,
    one_line,
    persistent_level,
)

CHECKPOINT_FORMAT = "fdigym.classifier/1"
#: Rows below which the logits are computed for the whole batch: torch's kernels give a row
#: the same logits in any batch of at least 16 rows (measured for every family), not in
#: smaller ones, so a row's logits never depend on which other rows still count.
EXACT_BATCH = 32


def save_checkpoint(
    path: str | Path,
    model: nn.Module,
    kind: str,
    window: int,
    threshold: float,
    persistence: int,
    info: dict[str, Any],
    margin: float = 0.0,
) -> None:
    """Save weights and everything needed to rebuild the isolator (tensors and plain data),
    with the SHA-256 of the weights."""
    write_checkpoint(
        path,
        {
            "format": CHECKPOINT_FORMAT,
            "kind": kind,
            "window": int(window),
            "features": int(model.standardize.mean.numel()),
            "threshold": float(threshold),
            "persistence": int(persistence),
            "margin": float(margin),
            "window_reference_time": model.window_reference_time,
            "state_dict": model.state_dict(),
            "info": info,
        },
    )


def load_checkpoint(path: str | Path) -> tuple[nn.Module, dict]:
    """Load a checkpoint saved by :func:`save_checkpoint` (``weights_only=True``, weights
    checked against their SHA-256, header values validated).

    Raises
    ------
    ValueError
        For a missing, truncated, corrupt, foreign or tampered file, or a header value out of
        range, naming the file, the field and what is allowed.
    """
    data = read_checkpoint(path, CHECKPOINT_FORMAT, "classifier")
    data.setdefault("margin", 0.0)  # checkpoints of the first wave declare on the threshold only
    for field, ok, allowed in (
        ("window", lambda v: isinstance(v, int) and v >= 1, "an integer >= 1"),
        ("features", lambda v: isinstance(v, int) and v >= 1, "an integer >= 1"),
        ("persistence", lambda v: isinstance(v, int) and v >= 1, "an integer >= 1"),
        ("threshold", lambda v: isinstance(v, float) and math.isfinite(v), "a finite number"),
        ("margin", lambda v: isinstance(v, float) and v >= 0.0, "a number >= 0"),
    ):
        if not ok(data.get(field)):
            raise ValueError(
                f"{path}: checkpoint field {field!r}={data.get(field)!r} must be {allowed}"
            )
    try:
        model = build_model(data["kind"], data["window"], data["features"])
        model.load_state_dict(data["state_dict"])
    except (KeyError, RuntimeError, ValueError) as err:
        raise ValueError(f"{path}: checkpoint does not match its architecture ({err})") from None
    # Checkpoints before the window reference recorded none; their windows were unreferenced.
    watched = data.get("window_reference_time")
    if watched != model.window_reference_time:
        raise ValueError(
            f"{path}: checkpoint field 'window_reference_time'={watched!r}, but {data['kind']} "
            f"now reads its windows with a start-up reference of {model.window_reference_time!r}"
            " s: retrain it (`fdigym train classifier`)"
        )
    model.eval()
    return model, data


def _physics(config: EnvConfig) -> tuple:
    """What of an env configuration the fault-free statistics depend on, beyond the
    episode's options: loop, sample time, noise."""
    return config.loop, config.dt, config.noise


class LearnedIsolator(TrainedIsolator):
    """A trained classifier as a batch-first isolator (a :class:`TrainedIsolator`).

    Feeds each row's observations to the model's stream, computes the class logits every
    sample (a model with an ``evaluation_stride`` above 1: from the first ready sample on,
    every ``evaluation_stride`` samples, held in between), and declares the most likely
    component when its log-odds against ``none`` has exceeded ``threshold`` for
    ``persistence`` consecutive samples (the same component throughout), beating its best
    rival by ``margin`` in log-odds, while the stream is ready.

    Parameters
    ----------
    model : nn.Module
        One of :data:`ARCHITECTURES`.
    name : str
    window, persistence : int
    threshold : float
    margin : float
        Log-odds the declared component must have over its best rival (``ln 100``: posterior
        odds of 100 to one); 0 declares on the threshold alone.
    threads : int
        Torch threads for inference (set around each call, restored after).
    task : Task, dict or None
        What the isolator watches (:class:`TrainedIsolator`): the env configuration (used by
        streams that design a filter for it) and the false-alarm target.
    trained_rate : float or None
        The false-alarm rate per fault-free episode ``threshold`` was set for in training.
        Given, and the watched configuration's loop, sample time or noise differ from
        training's, or the task's target from this rate, the first :meth:`reset` raises
        ``threshold`` to the task's level on the fault-free engines of its false-alarm
        specification in the watched configuration (every age, its whole envelope; never
        lowered), as ``glr-bank`` calibrates for the task it watches: healthy data of a
        configuration is what a deployment has, faults are what it lacks.
    """

    family = Family.LEARNED

    def __init__(
        self,
        model: WindowModel,
        *,
        name: str,
        window: int,
        threshold: float,
        persistence: int,
        threads: int = 1,
        task: Task | dict | None = None,
        margin: float = 0.0,
        trained_rate: float | None = None,
    ):
        if trained_rate is not None and not 0.0 < trained_rate < 1.0:
            raise ValueError(f"trained_rate={trained_rate!r} must be in (0, 1)")
        task = Task.of(task)
        super().__init__(
            name=name,
            task=task,
            threads=threads,
            calibrate=trained_rate is not None
            and (
                _physics(task.config) != _physics(EnvConfig())
                or task.false_alarms.rate != trained_rate
            ),
        )
        self.model = model.eval()
        self.obs_mode = model.obs_mode
        self.observe_operating_point = model.observe_operating_point
        self.window = int(window)
        self.threshold = float(threshold)
        self.persistence = int(persistence)
        self.margin = float(margin)
        self.stream = model.stream(self.window, int(model.standardize.mean.numel()), self.task)
        self.stride = int(model.evaluation_stride)
        self.trained_rate = trained_rate

    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path,
        name: str | None = None,
        *,
        threads: int = 1,
        task: Task | dict | None = None,
    ) -> LearnedIsolator:
        """The isolator stored in a checkpoint file, for ``task``."""
        model, data = load_checkpoint(path)
        check_family(path, name, data["kind"])
        isolator = cls(
            model,
            name=name or data["kind"],
            window=data["window"],
            threshold=data["threshold"],
            persistence=data["persistence"],
            threads=threads,
            task=task,
            margin=data["margin"],
            trained_rate=data["info"].get("false_alarm_target"),
        )
        isolator.checkpoint, isolator.training = Path(path), dict(data["info"])
        return isolator

    @property
    def description(self) -> str:
        """The board's one line on this entry."""
        model = one_line(type(self.model).__doc__ or type(self.model).__name__)
        return f"A trained classifier: {model}"

    @property
    def network(self) -> nn.Module:
        return self.model

    def calibrate(self) -> float:
        """``threshold`` raised to the task's false-alarm level on fault-free engines of the
        watched configuration (cached per weights, configuration and specification)."""
        spec = self.task.false_alarms
        rule = (self.threshold, spec.rate, self.persistence)
        key = [
            self.name,
            weights_digest(self.model.state_dict()),
            rule,
            self.task.env_kwargs,
            spec.key(),
        ]

        def level() -> float:
            seeds, options = spec.calibration_engines()
            peaks = fault_free_peaks(self, seeds, self.task, options=options)
            return spec.threshold(peaks, floor=self.threshold)

        return float(calibrated(key, level, CALIBRATION_CODE, (self.threshold, LOG_ODDS_CEILING)))

    def _start(self, n: int) -> None:
        self.n = n
        self.stream.reset(self.n)
        self._run = np.zeros(self.n, dtype=np.int64)
        self._last = np.zeros(self.n, dtype=np.int64)
        self._fresh = np.ones(self.n, dtype=bool)
        self._ready_for = np.zeros(self.n, dtype=np.int64)
        self._held = np.full((self.n, N_CLASSES - 1), -np.inf)
        self._retired = np.zeros(self.n, dtype=bool)

    @property
    def shared_stream(self) -> Any:
        """The model's stream where others may read it too (one with a ``key``,
        :class:`~fdigym.isolation.SharedStream`), else ``None``."""
        return self.stream if hasattr(self.stream, "key") else None

    @shared_stream.setter
    def shared_stream(self, stream: Any) -> None:
        self.stream = stream

    def retire(self, rows: np.ndarray) -> None:
        """Rows (mask ``(n,)``) whose actions no longer count: their logits are not computed
        (:meth:`log_odds` gives them ``-inf``)."""
        self._retired = np.asarray(rows, dtype=bool).copy()
        if hasattr(self.stream, "retire"):
            self.stream.retire(self._retired)

    def log_odds(self, obs: np.ndarray, done: np.ndarray) -> np.ndarray:
        """Log-odds ``(n, 6)`` of each component against ``none`` after this sample; ``-inf``
        for rows whose stream is not ready."""
        restart = np.asarray(done, dtype=bool) | self._fresh
        self._fresh[:] = False
        x, ready = self.stream.update(obs, restart)
        self._run[restart] = 0
        if self.stride == 1:
            counting = ready & ~self._retired
            if counting.all() or counting.sum() < EXACT_BATCH:
                return self.input_log_odds(x, ready & ~self._retired)
            odds = np.full((self.n, N_CLASSES - 1), -np.inf)
            odds[counting] = self.input_log_odds(x[counting], np.ones(counting.sum(), bool))
            return odds
        self._ready_for = np.where(ready, np.where(restart, 1, self._ready_for + 1), 0)
        due = np.flatnonzero(ready & ~self._retired & ((self._ready_for - 1) % self.stride == 0))
        self._held[~ready] = -np.inf
        if due.size:
            self._held[due] = self.input_log_odds(x[due], np.ones(due.size, dtype=bool))
        return self._held.copy()

    def input_log_odds(self, x: np.ndarray, ready: np.ndarray) -> np.ndarray:
        """Log-odds ``(n, 6)`` of the stream's inputs ``x`` (``-inf`` where not ``ready``)."""
        with torch_threads(self.threads), torch.inference_mode():
            logits = self.model(torch.from_numpy(np.asarray(x, dtype=np.float32))).numpy()
        return np.where(ready[:, None], logits[:, 1:] - logits[:, :1], -np.inf)

    def act(self, obs: np.ndarray, done: np.ndarray) -> np.ndarray:
        """Actions ``(n,)``: 0, or the component whose log-odds persisted above threshold
        (and above its best rival's by ``margin``)."""
        return self.stop(self.log_odds(obs, done))

    def stop(self, odds: np.ndarray) -> np.ndarray:
        """The stopping rule on this sample's log-odds ``(n, 6)``: the actions."""
        best = declare(np.argmax(odds, axis=1))
        top2 = np.partition(odds, -2, axis=1)[:, -2:]
        with np.errstate(invalid="ignore"):  # rows not ready: -inf - -inf
            confident = (top2[:, 1] > self.threshold) & (top2[:, 1] - top2[:, 0] >= self.margin)
        self._run = np.where(
            confident & (best == self._last), self._run + 1, np.where(confident, 1, 0)
        )
        self._last = best
        return np.where(self._run >= self.persistence, best, KEEP_WATCHING)


def shipped_classifier(
    name: str, folder: str | Path | None = None, task: Task | dict | None = None
) -> LearnedIsolator:
    """The shipped classifier ``name`` (from ``folder``, see
    :func:`~fdigym.agents.common.shipped_checkpoint`) for ``task``."""
    path = shipped_checkpoint(name, folder)
    return LearnedIsolator.from_checkpoint(path, name=name, task=task)


def fault_free_peaks(
    isolator: LearnedIsolator,
    seeds: list[int],
    task: Task | dict | None = None,
    chunk: int = 1000,
    options: list[dict] | None = None,
) -> np.ndarray:
    """Per fault-free episode of ``seeds`` (engines of every age over the env's envelope;
    ``options``, where given, the reset options of each), the highest log-odds of a component
    against ``none`` that persists for the isolator's persistence
    (:func:`fdigym.isolation.persistent_level`): the rule fires in an episode exactly when
    its threshold is below the peak."""
    task = isolator.task if task is None else Task.of(task)
    kwargs = task.calibration_kwargs(isolator)
    peaks = []
    for start in range(0, len(seeds), chunk):
        part = [int(s) for s in seeds[start : start + chunk]]
        forced = None if options is None else options[start : start + chunk]
        obs = simulate_observations(len(part), seed=part, options=forced, **kwargs)
        isolator.reset(len(part))
        done = np.zeros(len(part), dtype=bool)
        stats = np.stack(
            [isolator.log_odds(obs[:, k], done).max(axis=1) for k in range(obs.shape[1])], axis=1
        )
        peaks.append(persistent_level(stats, isolator.persistence))
    return np.concatenate(peaks)
