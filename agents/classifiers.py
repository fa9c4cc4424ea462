"""Torch classifiers of observation windows and their batch-first isolator wrapper.

Six families, each mapping an input ``(batch, window, features)`` from its stream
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
  classification benchmarks;
* :class:`InnovationMLP` (``mlp-innov``): a multilayer perceptron on the innovation features
  of one sample (:class:`fdigym.agents.features.InnovationStream`: multi-scale weighted means
  of the whitened innovations of the scheduled Kalman filter, the readings less their start-up
  reference, stale-reading counts and the power setting): learned isolation logic on the
  statistics the model-based isolators use; it needs the env's loop, sample time and noise
  (``env_kwargs``) for its filter, as ``glr-bank`` does;
* :class:`GLRMLP` (``mlp-glr``): the likelihood-ratio statistics of the GLR test per
  component and fault profile (:class:`fdigym.agents.features.GLRStream`), read as log-odds
  (half of ``Lambda_c``, the log-likelihood ratio with the amplitude and onset maximized out)
  through a learned scale and per-component offsets, plus bounded detection and isolation
  corrections learned by an MLP from all the statistics and the power setting: learned
  isolation logic that keeps the likelihood ratio's reading of faults larger than any it was
  trained on;
* :class:`MiniRocketLinear` (``minirocket-raw``): aeon's MiniRocket transform of ``raw``
  windows (84 fixed kernels over dilations, 840 pooled features) with each channel's
  window mean, and a linear classifier: the strong, cheap baseline of time-series
  classification.

Inputs are standardized with the training set's per-feature mean and deviation, stored in the
model. :class:`LearnedIsolator` turns posteriors into declarations with a stopping rule: a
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
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from fdigym.agents.common import (
    check_family,
    read_checkpoint,
    torch_threads,
    weights_digest,
    write_checkpoint,
)
from fdigym.agents.features import (
    GLR_PROFILES,
    REFERENCE_TIME,
    GLRStream,
    InnovationStream,
    WindowStream,
    noise_gain,
    referenced_readings,
)
from fdigym.baselines.common import StartupReference
from fdigym.envs.config import EnvConfig
from fdigym.isolation import (
    FALSE_ALARMS,
    KEEP_WATCHING,
    calibrated,
    declare,
)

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
    """A classifier of observation windows (:class:`fdigym.agents.features.WindowStream`).

    Training (:func:`fdigym.agents.train.fit`) sets ``standardize`` from the training inputs,
    turns them once into what the trained part reads (:meth:`prepare`) and optimises
    :meth:`trained_part` on that; inference runs :meth:`forward` on windows.
    """

    obs_mode = "raw"
    observe_operating_point = False
    #: Samples between evaluations of the model (its log-odds held in between).
    evaluation_stride = 1
    #: Largest loss (nats) a training sample contributes; beyond it, none (no gradient).
    loss_cap: float | None = None
    #: Seconds of the start-up reference of the window's readings whose trim is unknown
    #: (:func:`~fdigym.agents.features.referenced_readings`); ``None``: read as they are.
    window_reference_time: float | None = None

    def prepare(self, X: torch.Tensor, progress: bool = False) -> torch.Tensor:
        """The training windows ``X`` as the trained part reads them (here: unchanged)."""
        return X

    def trained_part(self, z: torch.Tensor) -> torch.Tensor:
        """Logits of prepared inputs ``z``: the part of the model the optimiser trains."""
        return self(z)

    @classmethod
    def stream(
        cls, window: int, features: int, env_kwargs: dict | None = None
    ) -> WindowStream | InnovationStream | GLRStream:
        dt = EnvConfig.from_kwargs(**dict(env_kwargs or {})).dt
        return WindowStream(
            window,
            features,
            noise_gain(cls.obs_mode, env_kwargs),
            referenced_readings(cls.obs_mode, env_kwargs),
            StartupReference.steps_for(cls.window_reference_time, dt),
        )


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
    """1-D CNN over time on ``raw`` windows (read against the start-up reference): two
    convolutions, global average pooling."""

    obs_mode = "raw"
    window_reference_time = REFERENCE_TIME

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
    """Temporal convolutional network on ``both`` windows (the readings against the start-up
    reference); classifies from the last sample."""

    obs_mode = "both"
    window_reference_time = REFERENCE_TIME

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
    ) -> WindowStream | InnovationStream | GLRStream:
        return InnovationStream(env_kwargs)


#: Log-odds added to a sensor whose reading the GLR stream flags as stale (repeated exactly):
#: ``standard/train`` has no stuck sensor to learn it from, so the bank's stale-data check
#: declares it, as ``glr-bank``'s does.
STALE_LOG_ODDS = 1e4


class GLRMLP(_WindowModel):
    """Log-odds of one sample of GLR features (window 1): ``s Lambda_c / 2 + o_c`` (a
    positive scale shared by the components and an offset per component, learned;
    ``Lambda_c`` the largest statistic over the component's profiles), plus a learned
    correction from an MLP ``g`` of all the standardized features, each clamped to its
    training range (not extrapolated: an operating point below the trained envelope reads as
    its lowest trained one): a detection term common to the components, bounded by ``bound``
    (``bound tanh(g_0 / bound)``: how much a statistic of this size means a fault, which moves
    no component ahead of another), and an isolation term per component bounded by
    ``isolation_bound``; :data:`STALE_LOG_ODDS` for a sensor flagged stale.

    The bounds keep a fault far larger than the training ones, or in a loop never trained on,
    read by its likelihood ratio: a correction per component of up to 8 re-ranked near-tied
    statistics the closed-loop way, and in open loop a dead WF36 (whose signature there is
    nearly PS3's) was declared PS3. Measured with 10,000 training episodes (validation / shift
    / paper balanced accuracy): per-component scales and correction +-8: 0.980 / 0.872 /
    0.952; one scale, +-8: 0.973 / 0.920 / 0.976; detection +-8 and isolation +-2: 0.971 /
    0.938 / 1.000; no correction: 0.961 (median delay 1.42 s against 1.31) / 0.939 / 1.000.
    """

    obs_mode = "raw"
    observe_operating_point = True
    # A sample where a rival's statistic is far above the true component's (a fault whose
    # onset left the candidate windows, long after the decision) cannot be fitted by the
    # bounded correction; uncapped, its loss (up to 1e5 nats) shrank every scale instead
    # (0.3-0.4 after 10 epochs; validation median delay 1.35 s, capped 1.24 s).
    loss_cap = 10.0

    def __init__(
        self,
        window: int,
        features: int,
        hidden: int = 64,
        bound: float = 8.0,
        isolation_bound: float = 2.0,
    ):
        super().__init__()
        self.bound = float(bound)
        self.isolation_bound = float(isolation_bound)
        self.standardize = _Standardize(features)
        self.register_buffer("low", torch.full((features,), -torch.inf))
        self.register_buffer("high", torch.full((features,), torch.inf))
        # One scale: per-component scales re-rank the components' likelihood ratios, which
        # fitted the closed loop and failed off it (10,000 training episodes: validation
        # balanced accuracy 0.980 against 0.973 shared, but shift 0.872 against 0.920 and
        # paper 0.952 against 0.976).
        self.log_scale = nn.Parameter(torch.zeros(1))
        self.offset = nn.Parameter(torch.zeros(N_CLASSES - 1))
        self.net = nn.Sequential(
            nn.Linear(features, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, N_CLASSES),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x[:, -1]
        n_stats = 6 * GLR_PROFILES
        statistic = torch.expm1(x[:, :n_stats]).reshape(len(x), 6, GLR_PROFILES).amax(-1)
        odds = self.log_scale.exp() * statistic / 2 + self.offset
        inside = torch.minimum(torch.maximum(x, self.low), self.high)
        g = self.net(self.standardize(inside))
        detection = self.bound * torch.tanh(g[:, :1] / self.bound)
        isolation = self.isolation_bound * torch.tanh(g[:, 1:] / self.isolation_bound)
        odds = odds + detection + isolation
        stale = x[:, n_stats : n_stats + 3]
        odds = odds + nn.functional.pad(stale, (3, 0)) * STALE_LOG_ODDS
        return torch.cat([torch.zeros_like(odds[:, :1]), odds], dim=1)

    def prepare(self, X: torch.Tensor, progress: bool = False) -> torch.Tensor:
        flat = X.reshape(-1, X.shape[-1])
        self.low.copy_(flat.min(0).values)
        self.high.copy_(flat.max(0).values)
        return X

    @classmethod
    def stream(
        cls, window: int, features: int, env_kwargs: dict | None = None
    ) -> WindowStream | InnovationStream | GLRStream:
        return GLRStream(env_kwargs)


class MiniRocketLinear(_WindowModel):
    """MiniRocket features of ``raw`` windows (aeon's :class:`MiniRocket`, Dempster, Schmidt
    and Webb 2021: fixed convolution kernels of length 9 over dilations, one proportion of
    positive values per kernel and bias) and each channel's window mean, and a linear
    classifier on them (multinomial logistic regression of the standardized features, whose
    logits the shared stopping rule reads as log-odds). Without the means it reached
    validation balanced accuracy 0.519: the kernels' weights sum to zero, so a bias is seen
    only at its onset.

    The transform is fitted (dilations, channel combinations, biases from quantiles of its
    convolutions) on ``fit_windows`` training windows kept as a buffer, so a loaded model
    refits the same transform from its checkpoint (``random_state`` fixed); ``n_kernels``
    (rounded down to a multiple of 84) sets the feature count, the weights and the cost per
    sample.
    """

    obs_mode = "raw"
    window_reference_time = REFERENCE_TIME
    # aeon's transform costs about 260 us per window on one thread: evaluated every 0.1 s.
    evaluation_stride = 5

    def __init__(self, window: int, features: int, n_kernels: int = 840, fit_windows: int = 512):
        super().__init__()
        # The kernels' weights sum to zero, so they are blind to a level shift (a bias after
        # its onset): each channel's window mean joins the features.
        self.n_features = 84 * max(int(n_kernels) // 84, 1) + features
        self.standardize = _Standardize(features)
        self.register_buffer("fit_sample", torch.zeros(fit_windows, features, window))
        self.feature_scale = _Standardize(self.n_features)
        self.head = nn.Linear(self.n_features, N_CLASSES)
        self._transform: Any = None

    def _transformer(self) -> Any:
        if self._transform is None:
            from aeon.transformations.collection.convolution_based import MiniRocket

            kernels = self.n_features - self.fit_sample.shape[1]
            self._transform = MiniRocket(n_kernels=kernels, n_jobs=1, random_state=0)
            self._transform.fit(self.fit_sample.numpy())
        return self._transform

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """MiniRocket features and channel means ``(batch, n_features)`` of windows
        ``(batch, window, 6)``."""
        standardized = self.standardize(x)
        windows = standardized.transpose(1, 2).detach().numpy()
        rocket = np.asarray(self._transformer().transform(windows), np.float32)
        return torch.cat([torch.from_numpy(rocket), standardized.mean(1)], dim=1)

    def prepare(self, X: torch.Tensor, progress: bool = False) -> torch.Tensor:
        from tqdm.auto import tqdm

        pick = torch.randperm(len(X))[: len(self.fit_sample)].sort().values
        self.fit_sample.copy_(self.standardize(X[pick]).transpose(1, 2))
        self._transform = None
        chunks = range(0, len(X), 8192)
        Z = torch.cat(
            [
                self.features(X[k : k + 8192])
                for k in tqdm(chunks, desc="MiniRocket features", disable=not progress)
            ]
        )
        self.feature_scale.mean.copy_(Z.mean(0))
        self.feature_scale.std.copy_(Z.std(0).clamp_min(CONSTANT_FEATURE_STD))
        return Z

    def trained_part(self, z: torch.Tensor) -> torch.Tensor:
        return self.head(self.feature_scale(z))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.trained_part(self.features(x))

    def _load_from_state_dict(self, *args: Any, **kwargs: Any) -> None:
        super()._load_from_state_dict(*args, **kwargs)
        self._transform = None  # refitted from the loaded fit sample


ARCHITECTURES: dict[str, type[_WindowModel]] = {
    "mlp-gpv": GPVMLP,
    "cnn-raw": RawCNN,
    "tcn-both": BothTCN,
    "mlp-innov": InnovationMLP,
    "minirocket-raw": MiniRocketLinear,
    "mlp-glr": GLRMLP,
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


def _physics(env_kwargs: dict) -> tuple:
    """What of an env configuration the fault-free statistics depend on, beyond the
    episode's options: loop, sample time, noise."""
    config = EnvConfig.from_kwargs(**env_kwargs)
    return config.loop, config.dt, config.noise


class LearnedIsolator:
    """A trained classifier as a batch-first isolator.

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
    env_kwargs : dict or None
        The watched env configuration (used by streams that design a filter for it).
    false_alarm_target : float or None
        The false-alarm rate per fault-free episode ``threshold`` was set for. Given, and the
        watched configuration's loop, sample time or noise differ from training's, the first
        :meth:`reset` raises ``threshold`` to that rate's level on ``calibration_episodes``
        fault-free engines of the watched configuration (every age, its whole envelope;
        never lowered), as ``glr-bank`` calibrates for the configuration it watches: healthy
        data of a configuration is what a deployment has, faults are what it lacks.
    calibration_episodes : int
        Fault-free episodes of that calibration.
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
        false_alarm_target: float | None = None,
        calibration_episodes: int = FALSE_ALARMS.episodes,
    ):
        if int(threads) < 1:
            raise ValueError(f"threads={threads!r} must be an integer >= 1")
        if false_alarm_target is not None and not 0.0 < false_alarm_target < 1.0:
            raise ValueError(f"false_alarm_target={false_alarm_target!r} must be in (0, 1)")
        if int(calibration_episodes) < 1:
            raise ValueError(f"calibration_episodes={calibration_episodes!r} must be >= 1")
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
        self.stride = int(model.evaluation_stride)
        self.env_kwargs = dict(env_kwargs or {})
        self.false_alarm_target = false_alarm_target
        self.calibration_episodes = int(calibration_episodes)
        self._watched_calibration = false_alarm_target is not None and _physics(
            self.env_kwargs
        ) != _physics({})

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
        check_family(path, name, data["kind"])
        return cls(
            model,
            name=name or data["kind"],
            window=data["window"],
            threshold=data["threshold"],
            persistence=data["persistence"],
            threads=threads,
            env_kwargs=env_kwargs,
            margin=data["margin"],
            false_alarm_target=data["info"].get("false_alarm_target"),
        )

    def watched_threshold(self) -> float:
        """``threshold`` raised to the false-alarm target's level on fault-free engines of the
        watched configuration (cached per weights, configuration and episodes)."""
        from fdigym.agents.train import fault_free_peaks

        spec = replace(
            FALSE_ALARMS,
            rate=float(self.false_alarm_target),
            episodes=self.calibration_episodes,
        )
        rule = (self.threshold, self.false_alarm_target, self.persistence)
        key = [
            self.name,
            weights_digest(self.model.state_dict()),
            rule,
            self.env_kwargs,
            spec.key(),
        ]
        return calibrated(
            key,
            lambda: spec.threshold(
                fault_free_peaks(self, spec.seeds().tolist(), self.env_kwargs),
                floor=self.threshold,
            ),
        )

    def reset(self, n_envs: int, seed: int | None = None) -> None:
        """Start ``n_envs`` rows (after the watched configuration's calibration, once)."""
        if self._watched_calibration:
            self._watched_calibration = False
            self.threshold = self.watched_threshold()
        self.n = int(n_envs)
        self.stream.reset(self.n)
        self._run = np.zeros(self.n, dtype=np.int64)
        self._last = np.zeros(self.n, dtype=np.int64)
        self._fresh = np.ones(self.n, dtype=bool)
        self._ready_for = np.zeros(self.n, dtype=np.int64)
        self._held = np.full((self.n, N_CLASSES - 1), -np.inf)

    def log_odds(self, obs: np.ndarray, done: np.ndarray) -> np.ndarray:
        """Log-odds ``(n, 6)`` of each component against ``none`` after this sample; ``-inf``
        for rows whose stream is not ready."""
        restart = np.asarray(done, dtype=bool) | self._fresh
        self._fresh[:] = False
        x, ready = self.stream.update(obs, restart)
        self._run[restart] = 0
        if self.stride == 1:
            return self.input_log_odds(x, ready)
        self._ready_for = np.where(ready, np.where(restart, 1, self._ready_for + 1), 0)
        due = np.flatnonzero(ready & ((self._ready_for - 1) % self.stride == 0))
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
