"""Torch classifiers of observation windows and their batch-first isolator wrapper.

Four families, each mapping an input ``(batch, window, features)`` from its stream
(:mod:`fdigym.agents.features`) to 7 class logits (none and the six components):

* :class:`GPVMLP` (``mlp-gpv``): a multilayer perceptron on the flattened window of ``gpv``
  features: the paper's parity vector and angles, learned isolation logic on top;
* :class:`RawCNN` (``cnn-raw``): a 1-D convolutional network over time on ``raw`` signals;
* :class:`BothTCN` (``tcn-both``): a temporal convolutional network (dilated causal
  convolutions with residual connections, Bai, Kolter and Koltun 2018) on ``both``. Chosen
  among the strong multichannel time-series families because it sees a long history with few
  parameters (receptive field 31 samples with dilations 1, 2, 4, 8 and kernel 3), is causal
  (a declaration uses only the past, as an online isolator must), trains in parallel over
  time unlike a recurrent network, and has matched or beaten LSTMs on sequence
  classification benchmarks; a random-convolution model would need a feature bank far larger
  than the 2 MB shipped-weights budget;
* :class:`InnovationMLP` (``mlp-innov``): a multilayer perceptron on the innovation features
  of one sample (:class:`fdigym.agents.features.InnovationStream`: multi-scale weighted means
  of the whitened innovations of the scheduled Kalman filter, the readings less their start-up
  reference, stale-reading counts and the power setting): learned isolation logic on the
  statistics the model-based isolators use; it needs the env's loop, sample time and noise
  (``env_kwargs``) for its filter, as ``glr-bank`` does.

Inputs are standardized with the training set's per-feature mean and deviation, stored in the
model. :class:`LearnedIsolator` turns posteriors into declarations with a stopping rule: a
component is declared when its log-odds against ``none`` (``logit_c - logit_none``, which
does not saturate as a float32 posterior does) stays above ``threshold`` for
``persistence`` samples, ahead of its best rival by an isolation margin, once the stream is
ready (a full window; the innovations' start-up reference learned), the threshold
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

from fdigym.agents.common import read_checkpoint, torch_threads, write_checkpoint
from fdigym.agents.features import InnovationStream, WindowStream, noise_gain
from fdigym.isolation import KEEP_WATCHING, declare

N_CLASSES = 7
CHECKPOINT_FORMAT = "fdigym.classifier/1"


#: Deviation recorded for a feature that never varied in training (its floor in ``fit``).
CONSTANT_FEATURE_STD = 1e-6


class _Standardize(nn.Module):
    """``(x - mean) / std`` per feature; a feature that was constant in training (``std`` at
    :data:`CONSTANT_FEATURE_STD`) reads 0: its weights were never trained, so any other
    value would be read by untrained weights (stale-reading counts on stuck and dead sensors,
    which ``standard/train`` does not have, at a million standard deviations)."""

    def __init__(self, features: int):
        super().__init__()
        self.register_buffer("mean", torch.zeros(features))
        self.register_buffer("std", torch.ones(features))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        varied = self.std > CONSTANT_FEATURE_STD
        return torch.where(varied, (x - self.mean) / self.std, torch.zeros_like(x))


class _WindowModel(nn.Module):
    """A classifier of observation windows (:class:`fdigym.agents.features.WindowStream`)."""

    obs_mode = "raw"
    observe_operating_point = False

    @classmethod
    def stream(
        cls, window: int, features: int, env_kwargs: dict | None = None
    ) -> WindowStream | InnovationStream:
        return WindowStream(window, features, noise_gain(cls.obs_mode, env_kwargs))


class GPVMLP(_WindowModel):
    """MLP on the flattened window of ``gpv`` features."""

    obs_mode = "gpv"

    def __init__(self, window: int, features: int, hidden: int = 128):
        super().__init__()
        self.standardize = _Standardize(features)
        self.net = nn.Sequential(
            nn.Flatten(),
            nn.Linear(window * features, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, N_CLASSES),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(self.standardize(x))


class RawCNN(_WindowModel):
    """1-D CNN over time on ``raw`` windows: two convolutions, global average pooling."""

    obs_mode = "raw"

    def __init__(self, window: int, features: int, channels: int = 32):
        super().__init__()
        self.standardize = _Standardize(features)
        self.net = nn.Sequential(
            nn.Conv1d(features, channels, 5, padding=2),
            nn.ReLU(),
            nn.Conv1d(channels, channels, 5, padding=2),
            nn.ReLU(),
            nn.AdaptiveAvgPool1d(1),
            nn.Flatten(),
            nn.Linear(channels, N_CLASSES),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(self.standardize(x).transpose(1, 2))


class _CausalBlock(nn.Module):
    def __init__(self, channels: int, dilation: int):
        super().__init__()
        self.pad = 2 * dilation
        self.conv1 = nn.Conv1d(channels, channels, 3, dilation=dilation)
        self.conv2 = nn.Conv1d(channels, channels, 3, dilation=dilation)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = torch.relu(self.conv1(nn.functional.pad(x, (self.pad, 0))))
        h = torch.relu(self.conv2(nn.functional.pad(h, (self.pad, 0))))
        return x + h


class BothTCN(_WindowModel):
    """Temporal convolutional network on ``both`` windows; classifies from the last sample."""

    obs_mode = "both"

    def __init__(self, window: int, features: int, channels: int = 32):
        super().__init__()
        self.standardize = _Standardize(features)
        self.inp = nn.Conv1d(features, channels, 1)
        self.blocks = nn.Sequential(*[_CausalBlock(channels, d) for d in (1, 2, 4, 8)])
        self.out = nn.Linear(channels, N_CLASSES)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.blocks(self.inp(self.standardize(x).transpose(1, 2)))
        return self.out(h[:, :, -1])


class InnovationMLP(GPVMLP):
    """MLP on one sample of innovation features (window 1)."""

    obs_mode = "raw"
    observe_operating_point = True

    @classmethod
    def stream(
        cls, window: int, features: int, env_kwargs: dict | None = None
    ) -> WindowStream | InnovationStream:
        return InnovationStream(env_kwargs)


ARCHITECTURES: dict[str, type[_WindowModel]] = {
    "mlp-gpv": GPVMLP,
    "cnn-raw": RawCNN,
    "tcn-both": BothTCN,
    "mlp-innov": InnovationMLP,
}


def build_model(kind: str, window: int, features: int) -> _WindowModel:
    """A fresh classifier of ``kind`` (one of :data:`ARCHITECTURES`)."""
    if kind not in ARCHITECTURES:
        raise ValueError(f"classifier kind {kind!r} is not one of {list(ARCHITECTURES)}")
    return ARCHITECTURES[kind](window, features)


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
    model.eval()
    return model, data


class LearnedIsolator:
    """A trained classifier as a batch-first isolator.

    Feeds each row's observations to the model's stream, computes the class logits every
    sample, and declares the most likely component when its log-odds against ``none`` has
    exceeded ``threshold`` for ``persistence`` consecutive samples (the same component
    throughout), beating its best rival by ``margin`` in log-odds, while the stream is ready.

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
    env_kwargs : dict or None
        The watched env configuration (used by streams that design a filter for it).
    """

    def __init__(
        self,
        model: _WindowModel,
        *,
        name: str,
        window: int,
        threshold: float,
        persistence: int,
        threads: int = 1,
        env_kwargs: dict | None = None,
        margin: float = 0.0,
    ):
        if int(threads) < 1:
            raise ValueError(f"threads={threads!r} must be an integer >= 1")
        self.model = model.eval()
        self.name = name
        self.obs_mode = model.obs_mode
        self.observe_operating_point = model.observe_operating_point
        self.window = int(window)
        self.threshold = float(threshold)
        self.persistence = int(persistence)
        self.threads = int(threads)
        self.margin = float(margin)
        self.stream = model.stream(self.window, int(model.standardize.mean.numel()), env_kwargs)

    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path,
        name: str | None = None,
        *,
        threads: int = 1,
        env_kwargs: dict | None = None,
    ) -> LearnedIsolator:
        """The isolator stored in a checkpoint file."""
        model, data = load_checkpoint(path)
        return cls(
            model,
            name=name or data["kind"],
            window=data["window"],
            threshold=data["threshold"],
            persistence=data["persistence"],
            threads=threads,
            env_kwargs=env_kwargs,
            margin=data["margin"],
        )

    def reset(self, n_envs: int, seed: int | None = None) -> None:
        """Start ``n_envs`` rows."""
        self.n = int(n_envs)
        self.stream.reset(self.n)
        self._run = np.zeros(self.n, dtype=np.int64)
        self._last = np.zeros(self.n, dtype=np.int64)
        self._fresh = np.ones(self.n, dtype=bool)

    def log_odds(self, obs: np.ndarray, done: np.ndarray) -> np.ndarray:
        """Log-odds ``(n, 6)`` of each component against ``none`` after this sample; ``-inf``
        for rows whose stream is not ready."""
        restart = np.asarray(done, dtype=bool) | self._fresh
        self._fresh[:] = False
        x, ready = self.stream.update(obs, restart)
        self._run[restart] = 0
        return self.input_log_odds(x, ready)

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
