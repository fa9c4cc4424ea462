"""The torch classifiers of the learned isolators. Six families, each mapping an input
``(batch, window, features)`` from its stream (:mod:`fdigym.agents.features`) to 7 class
logits (none and the six components):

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
  of one sample (:class:`~fdigym.envs.innovation_features.InnovationStream`: multi-scale
  weighted means of the whitened innovations of the scheduled Kalman filter, the readings
  less their start-up reference, stale-reading counts and the power setting): learned
  isolation logic on the statistics the model-based isolators use; it needs the env's loop,
  sample time and noise (its task's) for its filter, as ``glr-bank`` does;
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
model.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from fdigym.agents.features import (
    GLR_PROFILES,
    GLRStream,
    WindowStream,
    noise_gain,
    referenced_readings,
)
from fdigym.envs.innovation_features import InnovationStream
from fdigym.envs.reference import REFERENCE_TIME, StartupReference
from fdigym.envs.task import Task

N_CLASSES = 7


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


class WindowModel(nn.Module):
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
        cls, window: int, features: int, task: Task | None = None
    ) -> WindowStream | InnovationStream | GLRStream:
        config = Task.of(task).config
        return WindowStream(
            window,
            features,
            noise_gain(cls.obs_mode, config),
            referenced_readings(cls.obs_mode, config),
            StartupReference.steps_for(cls.window_reference_time, config.dt),
        )


class GPVMLP(WindowModel):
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


class RawCNN(WindowModel):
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


class BothTCN(WindowModel):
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
        h = self.inp(self.standardize(x).transpose(1, 2))
        if self.training:
            return self.out(self.blocks(h)[:, :, -1])
        return self.out(self.last_sample(h))

    def last_sample(self, h: torch.Tensor) -> torch.Tensor:
        """The blocks' output at the window's last sample, ``(batch, channels)``, computing
        only what it depends on: after a block of dilation ``d`` only every ``2d``-th sample
        (counted back from the last) is read again, so each block's second convolution runs
        with stride 2 on the samples its predecessor kept, and the next block's dilation is
        a step of one on them (the dilations double). The same products and sums as the full
        forward pass, bit for bit, at under half its cost."""
        *inner, last = self.blocks
        for block in inner:
            a = _causal(h, block.conv1)
            skip = (h.shape[2] - 1) % 2  # keep every other sample, the last one included
            a = nn.functional.pad(a, (2, 0))[:, :, skip:]
            h = h[:, :, skip::2] + torch.relu(
                nn.functional.conv1d(a, block.conv2.weight, block.conv2.bias, stride=2)
            )
        a = nn.functional.pad(_causal(h, last.conv1), (2, 0))[:, :, -3:]  # the last sample's
        return (
            h[:, :, -1]
            + torch.relu(nn.functional.conv1d(a, last.conv2.weight, last.conv2.bias))[:, :, 0]
        )


def _causal(h: torch.Tensor, conv: nn.Conv1d) -> torch.Tensor:
    """``relu`` of a kernel-3 convolution over the samples of ``h`` (a step of one), zeros
    before the first."""
    return torch.relu(nn.functional.conv1d(nn.functional.pad(h, (2, 0)), conv.weight, conv.bias))


class InnovationMLP(GPVMLP):
    """MLP on one sample of innovation features (window 1)."""

    obs_mode = "raw"
    observe_operating_point = True

    @classmethod
    def stream(
        cls, window: int, features: int, task: Task | None = None
    ) -> WindowStream | InnovationStream | GLRStream:
        return InnovationStream(Task.of(task).config)


#: Log-odds added to a sensor whose reading the GLR stream flags as stale (repeated exactly):
#: ``standard/train`` has no stuck sensor to learn it from, so the bank's stale-data check
#: declares it, as ``glr-bank``'s does.
STALE_LOG_ODDS = 1e4


class GLRMLP(WindowModel):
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
        cls, window: int, features: int, task: Task | None = None
    ) -> WindowStream | InnovationStream | GLRStream:
        return GLRStream(task)


#: The fitted parameters of aeon's MiniRocket (its ``parameters`` tuple, in order): buffers of
#: :class:`MiniRocketLinear` named after them.
ROCKET_PARAMETERS = (
    ("rocket_channels_per_combination", torch.int32),
    ("rocket_channel_indices", torch.int32),
    ("rocket_dilations", torch.int32),
    ("rocket_features_per_dilation", torch.int32),
    ("rocket_biases", torch.float32),
)


class MiniRocketLinear(WindowModel):
    """MiniRocket features of ``raw`` windows (aeon's :class:`MiniRocket`, Dempster, Schmidt
    and Webb 2021: fixed convolution kernels of length 9 over dilations, one proportion of
    positive values per kernel and bias) and each channel's window mean, and a linear
    classifier on them (multinomial logistic regression of the standardized features, whose
    logits the shared stopping rule reads as log-odds). Without the means it reached
    validation balanced accuracy 0.519: the kernels' weights sum to zero, so a bias is seen
    only at its onset.

    The transform is fitted (dilations, channel combinations, biases from quantiles of its
    convolutions) on ``fit_windows`` training windows, and its fitted parameters are buffers
    of the model (:data:`ROCKET_PARAMETERS`): a loaded model transforms with the very kernels
    it was trained on, where a refit from the same windows and seed gave other biases on
    another installation of the same aeon (validation false-alarm rate 1.0 instead of 0).
    ``n_kernels`` (rounded down to a multiple of 84) sets the feature count, the weights and
    the cost per sample.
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
        for name, dtype in ROCKET_PARAMETERS:
            self.register_buffer(name, torch.zeros(0, dtype=dtype))
        self._transform: Any = None

    def _transformer(self) -> Any:
        if self._transform is None:
            from aeon.transformations.collection.convolution_based import MiniRocket

            kernels = self.n_features - self.fit_sample.shape[1]
            transform = MiniRocket(n_kernels=kernels, n_jobs=1, random_state=0)
            # fit sets the fitted state aeon checks at transform; its parameters are then the
            # stored ones where the model has them
            transform.fit(self.fit_sample.numpy())
            if self.rocket_biases.numel():
                transform.parameters = tuple(
                    getattr(self, name).numpy() for name, _ in ROCKET_PARAMETERS
                )
            else:  # fitted now (training): the parameters join the model's state
                for (name, dtype), value in zip(
                    ROCKET_PARAMETERS, transform.parameters, strict=True
                ):
                    setattr(self, name, torch.as_tensor(np.asarray(value), dtype=dtype))
            self._transform = transform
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
        for name, dtype in ROCKET_PARAMETERS:
            setattr(self, name, torch.zeros(0, dtype=dtype))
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

    def _load_from_state_dict(self, state_dict: dict, prefix: str, *args: Any) -> None:
        # The fitted parameters' lengths depend on the fit: take the checkpoint's shapes.
        for name, dtype in ROCKET_PARAMETERS:
            if prefix + name in state_dict:
                setattr(self, name, torch.zeros_like(state_dict[prefix + name], dtype=dtype))
        super()._load_from_state_dict(state_dict, prefix, *args)
        self._transform = None  # rebuilt from the loaded parameters


ARCHITECTURES: dict[str, type[WindowModel]] = {
    "mlp-gpv": GPVMLP,
    "cnn-raw": RawCNN,
    "tcn-both": BothTCN,
    "mlp-innov": InnovationMLP,
    "minirocket-raw": MiniRocketLinear,
    "mlp-glr": GLRMLP,
}


def build_model(kind: str, window: int, features: int) -> WindowModel:
    """A fresh classifier of ``kind`` (one of :data:`ARCHITECTURES`)."""
    if kind not in ARCHITECTURES:
        raise ValueError(f"classifier kind {kind!r} is not one of {list(ARCHITECTURES)}")
    return ARCHITECTURES[kind](window, features)
