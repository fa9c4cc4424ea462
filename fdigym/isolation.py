"""The isolator protocol shared by fixed and learned isolators, and the calibration of
decision thresholds from fault-free statistics for a stated false-alarm target."""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict, dataclass, fields
from enum import Enum
from typing import Any, Protocol, TypeVar, runtime_checkable

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from fdigym.cache import code_digest, disk_cached
from fdigym.checks import real
from fdigym.splits import SEED_RANGES

#: Fraction of fault-free peaks above which :func:`tail_threshold` fits the exponential tail.
TAIL_QUANTILE = 0.9


@dataclass(frozen=True)
class FalseAlarmSpec:
    """The false-alarm target every entry's threshold is calibrated for, and how.

    Parameters
    ----------
    rate : float
        Fraction of fault-free episodes with a declaration that the threshold admits.
    episodes : int
        Fault-free episodes of the watched configuration that calibrate it.
    first_seed : int
        Their seeds are ``first_seed, first_seed + 1, ...``: the top of ``standard/train``,
        away from every suite and from the training datasets' first seeds.
    deterioration : (low, high)
        Engine ages of those episodes (their operating points span the configuration's
        envelope): an entry is calibrated for engines of every age.
    tail_quantile : float
        The estimator, :func:`tail_threshold`: the per-episode peaks' exponential tail above
        this quantile, extrapolated to ``rate``.
    corner_share : float
        Corner engines, as a share of ``episodes``: fault-free engines at the ends of the age
        range (alternately new and fully aged), seeds after the drawn ones. The board's suites
        hold such engines exactly (``paper``'s are new), and in a noise-free configuration
        every corner engine at an operating point is the same engine, so one that alarms
        alarms every time: the threshold is never below the corner engines' highest peak.
        With the configuration's own noise and loop, they are the corner points of each
        board condition.
    """

    rate: float = 1e-3
    episodes: int = 2000
    first_seed: int = SEED_RANGES["standard/train"][1] - 100_000
    deterioration: tuple[float, float] = (0.0, 1.0)
    tail_quantile: float = TAIL_QUANTILE
    corner_share: float = 0.1

    def __post_init__(self) -> None:
        real("rate", self.rate, low=0.0, high=1.0, low_open=True)
        if isinstance(self.episodes, bool) or not isinstance(self.episodes, (int, np.integer)):
            raise ValueError(f"episodes={self.episodes!r} must be a whole number >= 1")
        if self.episodes < 1:
            raise ValueError(f"episodes={self.episodes!r} must be >= 1")
        if isinstance(self.first_seed, bool) or not isinstance(self.first_seed, (int, np.integer)):
            raise ValueError(f"first_seed={self.first_seed!r} must be a whole number")
        try:
            low, high = (float(v) for v in self.deterioration)
        except (TypeError, ValueError):
            raise ValueError(
                f"deterioration={self.deterioration!r} must be (low, high) in [0, 1]"
            ) from None
        if not 0.0 <= low <= high <= 1.0:
            raise ValueError(f"deterioration={self.deterioration!r} must be (low, high) in [0, 1]")
        real("tail_quantile", self.tail_quantile, low=0.0, high=1.0, low_open=True)
        real("corner_share", self.corner_share, low=0.0, high=1.0)
        object.__setattr__(self, "episodes", int(self.episodes))
        object.__setattr__(self, "first_seed", int(self.first_seed))
        object.__setattr__(self, "deterioration", (low, high))

    @classmethod
    def from_dict(cls, spec: Mapping[str, Any]) -> FalseAlarmSpec:
        """The specification a suite file states (``{"rate": 1e-3, ...}``; fields left out
        take the benchmark's defaults); an unknown field raises ``ValueError`` naming the
        allowed ones."""
        allowed = [f.name for f in fields(cls)]
        unknown = sorted(set(spec) - set(allowed))
        if unknown:
            raise ValueError(f"unknown false-alarm field(s) {unknown}; allowed: {allowed}")
        return cls(**spec)

    def seeds(self) -> np.ndarray:
        """The drawn calibration episodes' seeds."""
        return self.first_seed + np.arange(self.episodes, dtype=np.int64)

    @property
    def corner_episodes(self) -> int:
        """How many corner engines calibrate (:attr:`corner_share` of ``episodes``)."""
        return round(self.corner_share * self.episodes)

    def calibration_engines(self) -> tuple[list[int], list[dict]]:
        """Seeds and reset options of every calibration engine: the drawn ones, then the
        corner ones (their age forced to the ends of :attr:`deterioration`, alternately)."""
        corners = self.first_seed + self.episodes + np.arange(self.corner_episodes)
        low, high = self.deterioration
        options = [{} for _ in range(self.episodes)] + [
            {"deterioration": float(low if k % 2 == 0 else high)}
            for k in range(self.corner_episodes)
        ]
        return [*self.seeds().tolist(), *corners.tolist()], options

    def fault_free_kwargs(self, env_kwargs: dict | None = None) -> dict:
        """Env kwargs of the calibration episodes for the configuration ``env_kwargs``: no
        fault, engines of :attr:`deterioration`, the configuration's envelope."""
        return {
            **dict(env_kwargs or {}),
            "deterioration": self.deterioration,
            "fault_distribution": {"probability": 0.0},
        }

    def threshold(
        self, peaks: np.ndarray, floor: float = 0.0, tests: int = 1
    ) -> float | np.ndarray:
        """The calibrated level from the peaks (:func:`persistent_level`) of every engine of
        :meth:`calibration_engines`, in its order (``(engines,)`` or one column per
        statistic): the drawn engines' tail level, never below the corner engines' highest
        peak. ``tests`` statistics whose alarms add up share the rate equally (a union
        bound), each column getting its own level."""
        peaks = np.asarray(peaks, dtype=float)
        engines = self.episodes + self.corner_episodes
        if len(peaks) != engines:
            raise ValueError(
                f"{len(peaks)} peaks for a specification of {engines} calibration engines "
                f"({self.episodes} drawn, {self.corner_episodes} corner ones)"
            )
        drawn, corners = peaks[: self.episodes], peaks[self.episodes :]
        rate = self.rate / tests
        columns = drawn[:, None] if peaks.ndim == 1 else drawn
        levels = np.array(
            [tail_threshold(p, rate, floor=floor, quantile=self.tail_quantile) for p in columns.T]
        )
        if len(corners):
            levels = np.maximum(levels, corners.reshape(len(corners), -1).max(axis=0))
        return float(levels[0]) if peaks.ndim == 1 else levels

    def key(self) -> dict:
        """What a threshold calibrated by this spec depends on, for :func:`calibrated`."""
        return asdict(self)


#: The largest threshold a calibration of a log-likelihood ratio (nats) can give: past it the
#: false-alarm probability per test is below e^-10000, no rate a calibration resolves, so a
#: cached value above it is damaged or forged (:func:`calibrated`'s ``bounds``).
LOG_LIKELIHOOD_CEILING = 1e4
#: The same for a learned isolator's logit or log-odds thresholds (a logit of 1000 is a
#: probability of 1 - e^-1000).
LOG_ODDS_CEILING = 1e3

_CALIBRATED: dict[str, Any] = {}
_T = TypeVar("_T")

#: The action that declares nothing (keep watching); ``k >= 1`` declares component ``k - 1``.
KEEP_WATCHING = 0
#: The action declaring component index 0 (``WF36``): component ``c`` is ``FIRST_DECLARATION + c``.
FIRST_DECLARATION = 1
#: The action declaring the first sensor (``N2``, component index 3, after the three actuators).
FIRST_SENSOR_DECLARATION = FIRST_DECLARATION + 3


def declare(component: np.ndarray | int) -> np.ndarray | int:
    """The action declaring component index ``component`` (0-5: WF36 STP48 A8 N2 N25 PS3)."""
    return component + FIRST_DECLARATION


def declared_component(action: np.ndarray | int) -> np.ndarray | int:
    """The component index an action ``>= 1`` declares."""
    return action - FIRST_DECLARATION


class Family(str, Enum):
    """What an isolator is, for the board: built on the engine's model, a trained
    classifier, a reinforcement-learning agent, or not said (an isolator without a
    ``family`` attribute)."""

    MODEL_BASED = "model-based"
    LEARNED = "learned"
    RL = "rl"
    UNSTATED = "unstated"


@runtime_checkable
class Isolator(Protocol):
    """Every isolator, fixed or learned: batch first, so one call serves thousands of engines.

    ``reset(n_envs, seed)`` starts a batch; ``act(obs, done)`` maps observations
    ``(n_envs, obs_dim)`` of ``obs_mode`` to actions ``(n_envs,)``. ``done[i]`` marks rows whose
    episode ended on the previous step (their ``obs`` is the first of a new episode), so
    stateful isolators restart those rows. An isolator with a true ``observe_operating_point``
    attribute (optional, default False) gets the episode's operating point (power setting, a
    known input) as a last observation entry. An isolator with a ``retire(rows)`` method
    (optional) is told which rows no longer count (a boolean mask ``(n_envs,)``, rows whose
    first episode ended, growing until the next ``reset``): their actions are ignored, so it
    may skip their computation. An isolator may say what it is for the board: a ``family``
    attribute (:class:`Family`) and a ``model_card()`` method (:func:`describe` reads both).
    An isolator whose input is a :class:`SharedStream` of its
    observations may expose it as a ``shared_stream`` attribute (optional, settable): the
    harness then runs it beside the other readers of a stream with the same key and sets the
    attribute to a view of one computation of that stream for the run (restoring it after).
    """

    name: str
    obs_mode: str

    def reset(self, n_envs: int, seed: int | None = None) -> None: ...

    def act(self, obs: np.ndarray, done: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class SharedStream(Protocol):
    """A per-row stream of values computed from an isolator's observations, which several
    isolators may read (:func:`fdigym.envs.rollout.run_together` computes it once for all).

    ``key`` names what it computes: streams with equal keys give equal values of equal
    observations. ``reset(n)`` starts ``n`` rows, ``update(obs, restart)`` adds a sample to
    every row (``restart`` rows begin an episode with it) and gives the values and which rows
    are ready, ``retire(rows)`` says which rows need no more values, and
    ``ready_after(samples)`` is the rule of readiness: rows ready after ``samples`` samples of
    their episode (a row's values depend only on its own samples)."""

    key: str

    def reset(self, n: int) -> None: ...

    def update(self, obs: np.ndarray, restart: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...

    def retire(self, rows: np.ndarray) -> None: ...

    def ready_after(self, samples: np.ndarray) -> np.ndarray: ...


def describe(isolator: Isolator) -> dict:
    """What the board shows of an isolator besides its results: its ``family``
    (:class:`Family` or its value, ``"model-based"``; unstated without the attribute;
    ``ValueError`` naming the allowed values for another), its code (``module:Class``), and
    from its ``model_card()`` (optional, a dict) its ``parameters``, ``training_episodes``,
    ``training_seconds``, ``weights`` (a digest of the weights) and ``card`` (the model card's
    file), and its one-line ``description`` (its ``description`` attribute, else the first
    sentence of its class's docstring)."""
    family = getattr(isolator, "family", Family.UNSTATED)
    try:
        family = Family(family)
    except ValueError:
        raise ValueError(
            f"isolator {getattr(isolator, 'name', '?')!r}: family={family!r} is not one of "
            f"{[f.value for f in Family]} (or fdigym.isolation.Family)"
        ) from None
    kind = type(isolator)
    about = {
        "family": family.value,
        "code": f"{kind.__module__}:{kind.__qualname__}",
        "description": one_line(getattr(isolator, "description", None) or kind.__doc__ or ""),
    }
    card = getattr(isolator, "model_card", None)
    found = card() if callable(card) else {}
    for field in ("parameters", "training_episodes", "training_seconds", "weights", "card"):
        if isinstance(found, dict) and found.get(field) is not None:
            about[field] = found[field]
    return about


#: Longest description the board shows of an entry.
MAX_DESCRIPTION_CHARS = 200


def one_line(text: str) -> str:
    """The first sentence of ``text`` (a docstring: a leading ````name``:```` dropped, roles
    and literals as plain text), on one line, at most :data:`MAX_DESCRIPTION_CHARS`
    characters."""
    paragraph = " ".join(str(text).strip().split("\n\n")[0].split())
    paragraph = re.sub(r"^``[^`]+``:\s*", "", paragraph)
    paragraph = re.sub(r":\w+:`~?([^`]+)`", r"\1", paragraph).replace("``", "")
    end = re.search(r"\.\s+(?=[A-Z(])", paragraph)
    sentence = paragraph if end is None else paragraph[: end.start() + 1]
    if len(sentence) <= MAX_DESCRIPTION_CHARS:
        return sentence
    return sentence[: MAX_DESCRIPTION_CHARS - 1] + "…"


def observation_kwargs(isolator: Isolator) -> dict:
    """The env kwargs that give ``isolator`` its observations."""
    return {
        "obs_mode": isolator.obs_mode,
        "observe_operating_point": bool(getattr(isolator, "observe_operating_point", False)),
    }


def readings_with_operating_point(obs: np.ndarray, who: str) -> np.ndarray:
    """``obs`` as a float array ``(n, 7)``: raw readings and the operating point (the env's
    ``observe_operating_point``); a clear error naming ``who`` needs it otherwise."""
    obs = np.asarray(obs, dtype=float)
    if obs.ndim != 2 or obs.shape[1] != 7:
        raise ValueError(
            f"{who} needs raw observations with the operating point (n, 7), got "
            f"{obs.shape}: make the env with observe_operating_point=True"
        )
    return obs


def persistent_level(statistic: np.ndarray, persistence: int) -> np.ndarray:
    """Per episode, the highest level the statistic exceeds for ``persistence`` samples in a row.

    Parameters
    ----------
    statistic : ndarray (episodes, steps) or (episodes, steps, k)
    persistence : int
        Consecutive samples an alarm needs.

    Returns
    -------
    ndarray (episodes,) or (episodes, k): an alarm rule "statistic > h for ``persistence``
    samples" fires in an episode exactly when ``h`` is below this level.
    """
    statistic = np.asarray(statistic, dtype=float)
    if persistence < 1 or persistence > statistic.shape[1]:
        raise ValueError(f"persistence={persistence!r} must be in 1..{statistic.shape[1]}")
    windows = sliding_window_view(statistic, persistence, axis=1)
    return windows.min(axis=-1).max(axis=1)


def persistent_declaration_level(
    best: np.ndarray, level: np.ndarray, persistence: int, floor: float = -np.inf
) -> np.ndarray:
    """Per episode, the highest threshold at which :class:`PersistentDeclarations` declares.

    Parameters
    ----------
    best, level : ndarray (episodes, decisions)
        Each decision's first-ranked declaration and its level (``-inf``: none).
    persistence : int
        Decisions in a row that must rank the same declaration first above the threshold.
    floor : float
        The least threshold calibrated: lower peaks are returned as ``floor`` (a threshold is
        never below it, where every such episode is alike, and the tail fit of
        :func:`tail_threshold` needs finite peaks).
    """
    if persistence < 1 or persistence > level.shape[1]:
        raise ValueError(f"persistence={persistence!r} must be in 1..{level.shape[1]}")
    least = sliding_window_view(np.asarray(level, dtype=float), persistence, axis=1).min(axis=2)
    named = sliding_window_view(np.asarray(best), persistence, axis=1)
    same = np.all(named == named[:, :, :1], axis=2)
    return np.maximum(np.where(same, least, -np.inf).max(axis=1), floor)


class PersistentDeclarations:
    """A declaration rule kept per row: declare what the decisions rank first once the same
    declaration has been ranked first above the threshold at ``persistence`` decisions in a
    row (:func:`persistent_declaration_level` calibrates its threshold); after a declaration
    the row's run starts again."""

    def __init__(self, n: int, persistence: int):
        self.persistence = int(persistence)
        self._run = np.zeros(int(n), dtype=np.int64)
        self._named = np.full(int(n), -1, dtype=np.int64)

    def clear(self, rows: np.ndarray) -> None:
        """Rows beginning a new episode."""
        self._run[rows], self._named[rows] = 0, -1

    def decide(
        self, rows: np.ndarray, best: np.ndarray, level: np.ndarray, threshold: float
    ) -> np.ndarray:
        """Whether each of the deciding ``rows`` declares its ``best`` now."""
        above = level > threshold
        run = np.where(above, np.where(self._named[rows] == best, self._run[rows] + 1, 1), 0)
        go = run >= self.persistence
        self._run[rows], self._named[rows] = np.where(go, 0, run), np.where(above, best, -1)
        return go


def tail_threshold(
    peaks: np.ndarray, rate: float, floor: float = 0.0, quantile: float = TAIL_QUANTILE
) -> float:
    """The level exceeded by a fraction ``rate`` of fault-free episodes, from their peaks
    (:func:`persistent_level`): the empirical quantile where ``rate`` is resolved
    (``rate >= 1 - quantile``), else the exponential tail (peaks over a threshold: the shape-0
    generalized Pareto law of maxima of light-tailed statistics) fitted by its mean excess
    above the ``quantile`` level and extrapolated to ``rate``; never below ``floor``."""
    peaks = np.asarray(peaks, dtype=float)
    u = float(np.quantile(peaks, quantile))
    if rate >= 1.0 - quantile:
        level = float(np.quantile(peaks, 1.0 - rate, method="higher"))
    else:
        excess = peaks[peaks > u] - u
        scale = float(excess.mean()) if excess.size else 0.0
        level = u + scale * float(np.log((1.0 - quantile) / rate))
    return max(level, floor)


def calibrated(
    key: object,
    calibrate: Callable[[], _T],
    code: Iterable[str] = (),
    bounds: tuple[float, float] = (-math.inf, math.inf),
) -> float | np.ndarray:
    """``calibrate()`` (a threshold or an array of them), computed once per ``key``: ``key``
    describes everything the threshold depends on but the code (JSON, names first), ``code``
    names the modules whose packages hold that code (the core's is always included), and
    ``bounds`` is the range the calibrated statistic can take (a cached value outside it is
    recomputed). Kept in this process, so that isolators built again for the same
    configuration (every chunk) do not simulate its fault-free engines again, and on disk
    (:func:`fdigym.cache.disk_cached`), so that other processes, later runs and the shipped
    calibrations serve it too."""
    text = json.dumps(key, sort_keys=True, default=str)
    if text not in _CALIBRATED:
        _CALIBRATED[text] = disk_cached([key, code_digest(tuple(code))], calibrate, bounds)
    return _CALIBRATED[text]


def declares_sets(isolator: Isolator) -> bool:
    """Whether ``isolator`` names failed components one at a time and goes on watching (a
    true ``declares_sets`` attribute: an isolator for ``fdigym/GE21Multi-v0``); others declare
    once, as on ``fdigym/GE21-v0``, and run on the multi-fault track through
    :class:`DeclareOnce`."""
    return bool(getattr(isolator, "declares_sets", False))


class DeclareOnce:
    """A single-fault isolator on ``fdigym/GE21Multi-v0``: its first declaration in each
    episode stands, and it watches (declares nothing) for the rest of the episode, as its
    episode would have ended on ``fdigym/GE21-v0``. Its rows are never retired (a row's
    next episode needs them). Everything else (``name``, ``obs_mode``, ``family``,
    ``model_card``...) is the wrapped isolator's."""

    declares_sets = True

    def __init__(self, isolator: Isolator):
        self.isolator = isolator

    def __getattr__(self, attribute: str) -> Any:
        return getattr(self.isolator, attribute)

    def reset(self, n_envs: int, seed: int | None = None) -> None:
        self.isolator.reset(n_envs, seed=seed)
        self._declared = np.zeros(int(n_envs), dtype=bool)

    def act(self, obs: np.ndarray, done: np.ndarray) -> np.ndarray:
        self._declared[np.asarray(done, dtype=bool)] = False
        actions = np.where(self._declared, KEEP_WATCHING, self.isolator.act(obs, done))
        self._declared |= actions != KEEP_WATCHING
        return actions
