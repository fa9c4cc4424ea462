"""The GE-21 env's configuration: validated kwargs (:class:`EnvConfig`), the fault
distribution episodes draw from (:class:`FaultDistribution`), the Bayes-risk reward
(:class:`BayesRisk`)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from fdigym.checks import positive_seconds, real
from fdigym.envs import kernel
from fdigym.envs.ge21 import (
    COMPONENTS,
    OP_MAX,
    OP_MIN,
    default_substeps,
)
from fdigym.envs.noise import NoiseConfig
from fdigym.faults import SHAPES, ZERO_SIZE

OBS_MODES = ("raw", "gpv", "both", "innovations")
#: The observation modes of the compiled kernel (``innovations`` are computed from ``raw``).
KERNEL_OBS_MODES = ("raw", "gpv", "both")
LOOPS = ("open", "closed")
#: Names of the ``raw`` observation entries.
RAW_NAMES = ("y_N2", "y_N25", "y_PS3", "u_WF36", "u_STP48", "u_A8")
#: Names of the ``gpv`` observation entries (angles in radians).
GPV_NAMES = (
    "p1",
    "p2",
    "p3",
    "p_norm",
    "th_WF36",
    "th_STP48",
    "th_A8",
    "th_N2",
    "th_N25",
    "th_PS3",
    "ph_N2",
    "ph_N25",
)
#: Realistic noise of ``GE21-v0`` (per unit): sensors, servo sensors, rotor disturbance.
DEFAULT_NOISE = {"sensor": 0.002, "servo": 0.001, "process": 0.002}
RESET_OPTION_KEYS = ("operating_point", "deterioration", "faults")
#: The kwargs of the default (outcome) reward, which ``bayes_risk`` replaces.
OUTCOME_REWARD_KWARGS = (
    "reward_correct",
    "reward_wrong",
    "reward_false_alarm",
    "reward_missed",
    "step_penalty",
)


def _range(name: str, value: object, low: float, high: float) -> tuple[float, float]:
    """A scalar or a (low, high) pair inside [low, high], as a pair."""
    if isinstance(value, (list, tuple, np.ndarray)):
        if len(value) != 2:
            raise ValueError(f"{name}={value!r} must be a number or a (low, high) pair")
        lo, hi = (real(name, v, low=low, high=high) for v in value)
    else:
        lo = hi = real(name, value, low=low, high=high)
    if lo > hi:
        raise ValueError(f"{name}={value!r} must satisfy {low} <= low <= high <= {high}")
    return lo, hi


def _dataclass_from(cls: type, name: str, spec: Any) -> Any:
    """The kwarg ``name``: an instance of the dataclass ``cls`` or a dict of its fields;
    anything else, or an unknown key, raises naming it and what is allowed."""
    if isinstance(spec, cls):
        return spec
    if not isinstance(spec, Mapping):
        raise ValueError(f"{name}={spec!r} must be a dict of {[f.name for f in fields(cls)]}")
    allowed = [f.name for f in fields(cls)]
    unknown = sorted(set(spec) - set(allowed))
    if unknown:
        raise ValueError(f"{name} key(s) {unknown} unknown; allowed: {allowed}")
    return cls(**spec)


@dataclass(frozen=True)
class FaultDistribution:
    """How episodes draw their fault (one per faulty episode).

    Parameters
    ----------
    probability : float
        Chance that an episode has a fault (the rest are fault-free).
    components, shapes : sequences of str
        Allowed faulty components (``WF36 STP48 A8 N2 N25 PS3``) and shapes.
    magnitude : (low, high) or list of floats
        A pair: the size ``|m|`` is log-uniform in ``[low, high]`` with a random sign. A list:
        one of its signed values. Used by ``bias``, ``ramp`` and ``sine``, and by ``drift``
        as the size reached after ``drift_time``.
    onset, ramp_time, period, drift_time : (low, high) in seconds
        Uniform ranges (a scalar fixes the value).
    """

    probability: float = 0.8
    components: tuple[str, ...] = COMPONENTS
    shapes: tuple[str, ...] = SHAPES
    magnitude: tuple[float, ...] | list[float] = (0.005, 0.10)
    onset: tuple[float, float] = (1.0, 10.0)
    ramp_time: tuple[float, float] = (0.5, 5.0)
    period: tuple[float, float] = (1.0, 5.0)
    drift_time: tuple[float, float] = (5.0, 20.0)
    second_fault_probability: float = 0.0
    simultaneous_probability: float = 0.5
    stagger: tuple[float, float] = (1.0, 10.0)

    @classmethod
    def from_kwargs(cls, spec: Mapping | FaultDistribution | None) -> FaultDistribution:
        """Build from a dict of the fields above; unknown keys and bad values raise."""
        return cls() if spec is None else _dataclass_from(cls, "fault_distribution", spec)

    def __post_init__(self) -> None:
        for name in ("probability", "second_fault_probability", "simultaneous_probability"):
            p = getattr(self, name)
            if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0.0 <= p <= 1.0:
                raise ValueError(f"fault_distribution {name}={p!r} must be in [0, 1]")
        for name, allowed in (("components", COMPONENTS), ("shapes", SHAPES)):
            values = (
                (getattr(self, name),)
                if isinstance(getattr(self, name), str)
                else tuple(getattr(self, name))
            )
            bad = [v for v in values if v not in allowed]
            if bad or not values:
                raise ValueError(f"fault_distribution {name}={values!r}: use some of {allowed}")
            object.__setattr__(self, name, values)
        magnitude = self.magnitude
        if isinstance(magnitude, list):
            values = [
                real("fault_distribution magnitude", m, low=-10.0, high=10.0) for m in magnitude
            ]
            if not values or 0.0 in values:
                raise ValueError(
                    f"fault_distribution magnitude={magnitude!r}: a non-empty list of non-zero "
                    f"values in [-10, 10] ({ZERO_SIZE})"
                )
            object.__setattr__(self, "magnitude", values)
        else:
            object.__setattr__(self, "magnitude", _range("magnitude", magnitude, 1e-6, 10.0))
        for name in ("onset", "ramp_time", "period", "drift_time", "stagger"):
            low = 0.0 if name in ("onset", "stagger") else 1e-3
            object.__setattr__(self, name, _range(name, getattr(self, name), low, 1e6))

    def sample(self, rng: np.random.Generator) -> list[dict]:
        """One episode's fault list (``[]`` is fault-free), in order of onset."""
        if rng.random() >= self.probability:
            return []
        first = self._fault(rng, self.components, lambda: float(rng.uniform(*self.onset)))
        if self.second_fault_probability == 0.0 or len(self.components) < 2:
            return [first]
        if rng.random() >= self.second_fault_probability:
            return [first]
        others = [c for c in self.components if c != first["component"]]
        lag = 0.0 if rng.random() < self.simultaneous_probability else rng.uniform(*self.stagger)
        return [first, self._fault(rng, others, lambda: first["onset"] + float(lag))]

    def _fault(
        self, rng: np.random.Generator, components: Sequence[str], onset: Callable[[], float]
    ) -> dict:
        """One fault of one of ``components``; ``onset()`` draws its onset (after the
        magnitude: the order in which single-fault episodes have always drawn)."""
        component = components[rng.integers(len(components))]
        shape = self.shapes[rng.integers(len(self.shapes))]
        if isinstance(self.magnitude, list):
            magnitude = self.magnitude[rng.integers(len(self.magnitude))]
        else:
            lo, hi = np.log(self.magnitude[0]), np.log(self.magnitude[1])
            magnitude = float(np.exp(rng.uniform(lo, hi)) * rng.choice([-1.0, 1.0]))
        fault: dict[str, Any] = {"component": component, "shape": shape, "onset": onset()}
        if shape in ("bias", "ramp", "sine"):
            fault["magnitude"] = magnitude
        if shape == "ramp":
            fault["ramp_time"] = float(rng.uniform(*self.ramp_time))
        elif shape == "sine":
            fault["period"] = float(rng.uniform(*self.period))
        elif shape == "drift":
            fault["rate"] = magnitude / float(rng.uniform(*self.drift_time))
        return fault


@dataclass(frozen=True)
class BayesRisk:
    """Costs of the Bayes-risk reward: with them the undiscounted return of an episode is
    minus the risk of the stopping rule that played it.

    Parameters
    ----------
    delay_cost : float
        Cost per second of an active fault not yet declared (charged for every sample from
        onset until the declaration or the episode's end: a miss costs its whole exposure).
    false_alarm_cost : float
        Cost of a declaration before onset or in a fault-free episode.
    wrong_cost : float
        Cost of declaring a component that is not faulty (on top of the delay until then).
    """

    delay_cost: float = 0.1
    false_alarm_cost: float = 10.0
    wrong_cost: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < np.inf:
                raise ValueError(f"bayes_risk {f.name}={v!r} must be a finite number >= 0")
            object.__setattr__(self, f.name, float(v))

    @classmethod
    def from_kwargs(cls, spec: Mapping | BayesRisk | bool | None) -> BayesRisk | None:
        """``None``/``False``: the outcome reward; ``True``: the default costs; a dict of the
        fields above."""
        if spec is None or spec is False:
            return None
        return cls() if spec is True else _dataclass_from(cls, "bayes_risk", spec)

    def episode_risks(
        self,
        outcome: Sequence[str],
        delay: Sequence[float],
        onset: Sequence[float],
        t_end: Sequence[float],
    ) -> np.ndarray:
        """The loss of each episode from its outcome, delay (declarations after onset),
        onset (inf: fault-free) and end time: what the Bayes-risk return charges."""
        exposure = np.where(
            np.isin(outcome, ("correct", "wrong")),
            np.nan_to_num(np.asarray(delay, dtype=float)),
            np.where(
                np.asarray(outcome) == "missed",
                np.asarray(t_end, dtype=float) - np.asarray(onset, dtype=float),
                0.0,
            ),
        )
        return np.array([self.risk(o, e) for o, e in zip(outcome, exposure, strict=True)])

    def risk(self, outcome: str, exposure_s: float) -> float:
        """The loss of one episode: ``outcome`` (an outcome label) after ``exposure_s``
        seconds of an active, undeclared fault."""
        extra = {"false_alarm": self.false_alarm_cost, "wrong": self.wrong_cost}
        return self.delay_cost * float(exposure_s) + extra.get(outcome, 0.0)


@dataclass(frozen=True)
class EnvConfig:
    """The validated kwargs of the GE-21 env (see :class:`GE21Env` for their meaning)."""

    obs_mode: str = "raw"
    loop: str = "closed"
    dt: float = 0.02
    episode_seconds: float = 20.0
    operating_point: tuple[float, float] = (OP_MIN, OP_MAX)
    deterioration: tuple[float, float] = (0.0, 0.0)
    noise: NoiseConfig = field(default_factory=lambda: NoiseConfig(**DEFAULT_NOISE))
    fault_distribution: FaultDistribution = field(default_factory=FaultDistribution)
    reward_correct: float = 1.0
    reward_wrong: float = -0.5
    reward_false_alarm: float = -2.0
    reward_missed: float = -1.0
    step_penalty: float = 0.0005
    observe_operating_point: bool = False
    bayes_risk: BayesRisk | None = None

    @classmethod
    def from_kwargs(cls, **kwargs: Any) -> EnvConfig:
        """Validate env kwargs; a bad value raises ``ValueError`` naming it and what is allowed
        (one check per kwarg, :data:`_KWARG_CHECKS`)."""
        allowed = [f.name for f in fields(cls)]
        unknown = sorted(set(kwargs) - set(allowed))
        if unknown:
            raise ValueError(f"unknown GE21 env kwarg(s) {unknown}; allowed: {allowed}")
        if kwargs.get("bayes_risk") not in (None, False):
            both = sorted(set(kwargs) & set(OUTCOME_REWARD_KWARGS))
            if both:
                raise ValueError(
                    f"bayes_risk replaces the outcome reward: do not pass {both} with it"
                )
        config = cls(**{name: _KWARG_CHECKS[name](name, v) for name, v in kwargs.items()})
        if config.dt > 0.05:
            raise ValueError(f"dt={config.dt!r} must be <= 0.05 s (the regulator's limit)")
        if config.episode_seconds < config.dt:
            raise ValueError(
                f"episode_seconds={config.episode_seconds!r} is shorter than dt={config.dt!r}"
            )
        return config

    @property
    def max_steps(self) -> int:
        """Steps per episode."""
        return int(round(self.episode_seconds / self.dt))

    @property
    def substeps(self) -> int:
        """RK4 substeps per sample."""
        return default_substeps(self.dt)

    def kernel_config(self, with_gpv: bool) -> tuple[np.ndarray, np.ndarray]:
        """The kernel's float and integer configuration vectors (:mod:`fdigym.envs.kernel`,
        entries ``C_*`` and ``I_*``) for these kwargs."""
        cfg = self.noise.kernel_config(self.dt, self.substeps)
        risk = self.bayes_risk
        rewards = (
            (self.step_penalty, self.reward_correct, self.reward_wrong)
            + (self.reward_false_alarm, self.reward_missed)
            if risk is None
            else (risk.delay_cost * self.dt, 0.0, -risk.wrong_cost, -risk.false_alarm_cost, 0.0)
        )
        for entry, value in zip(
            (kernel.C_STEP_PENALTY, kernel.C_CORRECT, kernel.C_WRONG)
            + (kernel.C_FALSE_ALARM, kernel.C_MISSED),
            rewards,
            strict=True,
        ):
            cfg[entry] = value
        icfg = np.zeros(kernel.N_ICONFIG, dtype=np.int64)
        icfg[kernel.I_SUBSTEPS] = self.substeps
        icfg[kernel.I_MAX_STEPS] = self.max_steps
        icfg[kernel.I_CLOSED] = self.loop == "closed"
        icfg[kernel.I_WITH_GPV] = with_gpv or self.obs_mode in ("gpv", "both")
        icfg[kernel.I_OBS_MODE] = KERNEL_OBS_MODES.index(self.kernel_obs_mode)
        return cfg, icfg

    @property
    def kernel_obs_mode(self) -> str:
        """The observation mode the kernel computes (``raw`` under ``innovations``)."""
        return "raw" if self.obs_mode == "innovations" else self.obs_mode


def _choice(allowed: tuple[str, ...]) -> Callable[[str, Any], str]:
    def check(name: str, value: Any) -> str:
        if value not in allowed:
            raise ValueError(f"{name}={value!r} is not one of {list(allowed)}")
        return value

    return check


def _flag(name: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ValueError(f"{name}={value!r} must be True or False")
    return value


def _noise(name: str, noise: Any) -> NoiseConfig:
    if noise is None:
        return NoiseConfig()
    if isinstance(noise, Mapping):
        unknown = sorted(set(noise) - {"sensor", "servo", "process"})
        if unknown:
            raise ValueError(f"noise key(s) {unknown} unknown; allowed: sensor, servo, process")
        return NoiseConfig(**noise)
    if not isinstance(noise, NoiseConfig):
        raise ValueError(f"noise={noise!r} must be a dict, a NoiseConfig or None")
    return noise


#: The check (and conversion) of each env kwarg: ``check(name, value) -> value``.
_KWARG_CHECKS: dict[str, Callable[[str, Any], Any]] = {
    "obs_mode": _choice(OBS_MODES),
    "loop": _choice(LOOPS),
    "dt": positive_seconds,
    "episode_seconds": positive_seconds,
    "operating_point": lambda name, v: _range(name, v, OP_MIN, OP_MAX),
    "deterioration": lambda name, v: _range(name, v, 0.0, 1.0),
    "noise": _noise,
    "fault_distribution": lambda name, v: FaultDistribution.from_kwargs(v),
    "reward_correct": real,
    "reward_wrong": real,
    "reward_false_alarm": real,
    "reward_missed": real,
    "step_penalty": real,
    "observe_operating_point": _flag,
    "bayes_risk": lambda name, v: BayesRisk.from_kwargs(v),
}
