"""The Gymnasium environments ``fdigym/GE21-v0`` and ``fdigym/GE21Paper-v0`` and their native
NumPy vector env: a GE-21 turbofan with randomly injected actuator and sensor faults, watched
by an agent that must declare the faulty component.

Both classes share one batched core (:class:`_Episodes`), so a single env is a batch of one and
every row of the vector env behaves exactly like a single env forced with the same options.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from fdigym.envs import gps_design
from fdigym.envs.ge21 import (
    COMPONENTS,
    OP_MAX,
    OP_MIN,
    SIGNAL_RANGE,
    GE21Engine,
    NoiseConfig,
    validate_deterioration,
    validate_operating_point,
)
from fdigym.envs.regulator import Regulator
from fdigym.envs.single import SingleEngine
from fdigym.faults import SHAPES, parse_faults
from fdigym.residuals import DiscreteFilterBank

OBS_MODES = ("raw", "gpv", "both")
LOOPS = ("open", "closed")
#: Names of the ``raw`` observation entries.
RAW_NAMES = ("y_N2", "y_N25", "y_PS3", "u_WF36", "u_STP48", "u_A8")
#: Names of the ``gpv`` observation entries (angles in radians).
GPV_NAMES = (
    "p1", "p2", "p3", "p_norm",
    "th_WF36", "th_STP48", "th_A8", "th_N2", "th_N25", "th_PS3",
    "ph_N2", "ph_N25",
)  # fmt: skip
#: Episode outcomes, as in the design notes' metrics.
OUTCOMES = ("correct", "wrong", "false_alarm", "missed", "correct_rejection")
#: Realistic noise of ``GE21-v0`` (per unit): sensors, servo sensors, rotor disturbance.
DEFAULT_NOISE = {"sensor": 0.002, "servo": 0.001, "process": 0.002}
_RESET_OPTION_KEYS = ("operating_point", "deterioration", "faults")


def _range(name: str, value: object, low: float, high: float) -> tuple[float, float]:
    """A scalar or a (low, high) pair inside [low, high], as a pair."""
    pair = (value, value) if np.isscalar(value) else tuple(value)  # type: ignore[arg-type]
    try:
        lo, hi = (float(v) for v in pair)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={value!r} must be a number or a (low, high) pair") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and low <= lo <= hi <= high):
        raise ValueError(f"{name}={value!r} must satisfy {low} <= low <= high <= {high}")
    return lo, hi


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

    @classmethod
    def from_kwargs(cls, spec: Mapping | FaultDistribution | None) -> FaultDistribution:
        """Build from a dict of the fields above; unknown keys and bad values raise."""
        if spec is None:
            return cls()
        if isinstance(spec, FaultDistribution):
            return spec
        if not isinstance(spec, Mapping):
            raise ValueError(f"fault_distribution={spec!r} must be a dict")
        allowed = [f.name for f in fields(cls)]
        unknown = sorted(set(spec) - set(allowed))
        if unknown:
            raise ValueError(f"fault_distribution key(s) {unknown} unknown; allowed: {allowed}")
        return cls(**spec)

    def __post_init__(self) -> None:
        p = self.probability
        if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0.0 <= p <= 1.0:
            raise ValueError(f"fault_distribution probability={p!r} must be in [0, 1]")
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
            if not magnitude or not all(np.isfinite(float(m)) for m in magnitude):
                raise ValueError(f"fault_distribution magnitude={magnitude!r}: finite values")
            object.__setattr__(self, "magnitude", [float(m) for m in magnitude])
        else:
            object.__setattr__(self, "magnitude", _range("magnitude", magnitude, 1e-6, 10.0))
        for name in ("onset", "ramp_time", "period", "drift_time"):
            low = 0.0 if name == "onset" else 1e-3
            object.__setattr__(self, name, _range(name, getattr(self, name), low, 1e6))

    def sample(self, rng: np.random.Generator) -> list[dict]:
        """One episode's fault list (``[]`` is fault-free)."""
        if rng.random() >= self.probability:
            return []
        component = self.components[rng.integers(len(self.components))]
        shape = self.shapes[rng.integers(len(self.shapes))]
        if isinstance(self.magnitude, list):
            magnitude = self.magnitude[rng.integers(len(self.magnitude))]
        else:
            lo, hi = np.log(self.magnitude[0]), np.log(self.magnitude[1])
            magnitude = float(np.exp(rng.uniform(lo, hi)) * rng.choice([-1.0, 1.0]))
        fault: dict[str, Any] = {
            "component": component,
            "shape": shape,
            "onset": float(rng.uniform(*self.onset)),
        }
        if shape in ("bias", "ramp", "sine"):
            fault["magnitude"] = magnitude
        if shape == "ramp":
            fault["ramp_time"] = float(rng.uniform(*self.ramp_time))
        elif shape == "sine":
            fault["period"] = float(rng.uniform(*self.period))
        elif shape == "drift":
            fault["rate"] = magnitude / float(rng.uniform(*self.drift_time))
        return [fault]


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

    @classmethod
    def from_kwargs(cls, **kwargs: Any) -> EnvConfig:
        """Validate env kwargs; a bad value raises ``ValueError`` naming it and what is allowed."""
        allowed = [f.name for f in fields(cls)]
        unknown = sorted(set(kwargs) - set(allowed))
        if unknown:
            raise ValueError(f"unknown GE21 env kwarg(s) {unknown}; allowed: {allowed}")
        if "obs_mode" in kwargs and kwargs["obs_mode"] not in OBS_MODES:
            raise ValueError(f"obs_mode={kwargs['obs_mode']!r} is not one of {list(OBS_MODES)}")
        if "loop" in kwargs and kwargs["loop"] not in LOOPS:
            raise ValueError(f"loop={kwargs['loop']!r} is not one of {list(LOOPS)}")
        for name in ("dt", "episode_seconds"):
            if name in kwargs:
                value = kwargs[name]
                ok = isinstance(value, (int, float)) and not isinstance(value, bool)
                if not ok or not np.isfinite(value) or value <= 0:
                    raise ValueError(f"{name}={value!r} must be a positive number of seconds")
                kwargs[name] = float(value)
        if "dt" in kwargs and kwargs["dt"] > 0.05:
            raise ValueError(f"dt={kwargs['dt']!r} must be <= 0.05 s (the regulator's limit)")
        if "operating_point" in kwargs:
            kwargs["operating_point"] = _range(
                "operating_point", kwargs["operating_point"], OP_MIN, OP_MAX
            )
        if "deterioration" in kwargs:
            kwargs["deterioration"] = _range("deterioration", kwargs["deterioration"], 0.0, 1.0)
        if "noise" in kwargs:
            noise = kwargs["noise"]
            if noise is None:
                kwargs["noise"] = NoiseConfig()
            elif isinstance(noise, Mapping):
                unknown_noise = sorted(set(noise) - {"sensor", "servo", "process"})
                if unknown_noise:
                    raise ValueError(
                        f"noise key(s) {unknown_noise} unknown; allowed: sensor, servo, process"
                    )
                kwargs["noise"] = NoiseConfig(**noise)
            elif not isinstance(noise, NoiseConfig):
                raise ValueError(f"noise={noise!r} must be a dict, a NoiseConfig or None")
        if "fault_distribution" in kwargs:
            kwargs["fault_distribution"] = FaultDistribution.from_kwargs(
                kwargs["fault_distribution"]
            )
        for name in ("reward_correct", "reward_wrong", "reward_false_alarm", "reward_missed",
                     "step_penalty"):  # fmt: skip
            if name in kwargs:
                value = kwargs[name]
                if (
                    isinstance(value, bool)
                    or not isinstance(value, (int, float))
                    or not (np.isfinite(value))
                ):
                    raise ValueError(f"{name}={value!r} must be a finite number")
                kwargs[name] = float(value)
        config = cls(**kwargs)
        if config.episode_seconds < config.dt:
            raise ValueError(
                f"episode_seconds={config.episode_seconds!r} is shorter than dt={config.dt!r}"
            )
        return config

    @property
    def max_steps(self) -> int:
        """Steps per episode."""
        return int(round(self.episode_seconds / self.dt))


def _gpv_bounds() -> np.ndarray:
    """Finite bounds of ``|p_i|`` for readings in the signal range: the L1 gain of the GPV
    filter (the feedthrough plus ``1/sigma`` times the filter's input matrix), with margin."""
    feedthrough = np.abs(gps_design.E_D).sum(axis=1)
    filtered = np.abs(gps_design.B_D).sum(axis=1) + np.abs(gps_design.B_N).sum(axis=1)
    return (
        1.05
        * max(abs(SIGNAL_RANGE[0]), abs(SIGNAL_RANGE[1]))
        * (feedthrough + filtered / gps_design.SIGMA)
    )


def observation_space(obs_mode: str) -> spaces.Box:
    """The single-engine observation space of an obs mode (float32, finite bounds)."""
    raw_low, raw_high = np.full(6, SIGNAL_RANGE[0]), np.full(6, SIGNAL_RANGE[1])
    p = _gpv_bounds()
    gpv_low = np.r_[-p, 0.0, np.zeros(8)]
    gpv_high = np.r_[p, np.linalg.norm(p), np.full(8, np.pi / 2)]
    low, high = {
        "raw": (raw_low, raw_high),
        "gpv": (gpv_low, gpv_high),
        "both": (np.r_[raw_low, gpv_low], np.r_[raw_high, gpv_high]),
    }[obs_mode]
    return spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)


class _Episodes:
    """The batched core: engines, regulator, GPV filter, fault bookkeeping, rewards."""

    def __init__(self, config: EnvConfig, n: int, rng: np.random.Generator,
                 with_gpv: bool = False):  # fmt: skip
        self.config, self.n = config, n
        self.engine = GE21Engine(n, dt=config.dt, noise=config.noise, rng=rng)
        self.regulator = Regulator(n, config.dt) if config.loop == "closed" else None
        self.gpv = (
            DiscreteFilterBank(gps_design.gpv_filter(), config.dt, n)
            if config.obs_mode != "raw" or with_gpv
            else None
        )
        space = observation_space(config.obs_mode)
        self._obs_low, self._obs_high = space.low, space.high
        gpv_space = observation_space("gpv")
        self._gpv_low, self._gpv_high = gpv_space.low, gpv_space.high
        self.u_d = np.zeros((n, 3))
        self.y = np.zeros((n, 3))
        self.u_reading = np.zeros((n, 3))
        self.steps = np.zeros(n, dtype=np.int64)
        self.onset = np.full(n, np.inf)  # earliest fault onset; inf: fault-free
        self.fault_mask = np.zeros((n, len(COMPONENTS)), dtype=bool)  # faulty components
        self.faults: list[list[dict]] = [[] for _ in range(n)]
        self.faults_by_row = np.empty(n, dtype=object)  # the same lists, for vector infos
        self.gpv_obs = np.zeros((n, len(GPV_NAMES)))

    def reset_rows(self, rows: np.ndarray, options: Sequence[Mapping | None],
                   rng: np.random.Generator) -> None:  # fmt: skip
        """Start new episodes in ``rows``, forced by ``options[k]`` where given."""
        ops, dets, fault_lists = [], [], []
        for opt in options:
            opt = {} if opt is None else opt
            if not isinstance(opt, Mapping):
                raise ValueError(f"options={opt!r} must be a dict")
            unknown = sorted(set(opt) - set(_RESET_OPTION_KEYS))
            if unknown:
                raise ValueError(
                    f"reset option(s) {unknown} unknown; allowed: {list(_RESET_OPTION_KEYS)}"
                )
            cfg = self.config
            op = opt.get("operating_point")
            ops.append(float(validate_operating_point(op)) if op is not None
                       else float(rng.uniform(*cfg.operating_point)))  # fmt: skip
            det = opt.get("deterioration")
            dets.append(float(validate_deterioration(det)) if det is not None
                        else float(rng.uniform(*cfg.deterioration)))  # fmt: skip
            faults = opt.get("faults")
            fault_lists.append(parse_faults(
                faults if faults is not None else cfg.fault_distribution.sample(rng), COMPONENTS
            ))  # fmt: skip
        self.engine.reset(rows, operating_point=ops, deterioration=dets, faults=fault_lists)
        for k, i in enumerate(rows):
            self.faults[i] = [f.to_dict() for f in fault_lists[k]]
            self.faults_by_row[i] = self.faults[i]
            self.onset[i] = min((f.onset for f in fault_lists[k]), default=np.inf)
            self.fault_mask[i] = [any(f.component == c for f in fault_lists[k])
                                  for c in COMPONENTS]  # fmt: skip
        self.steps[rows] = 0
        self.u_d[rows] = 0.0
        if self.regulator is not None:
            self.regulator.reset(rows)
        y, u = self.engine.readings(self.u_d)
        self.y[rows], self.u_reading[rows] = y[rows], u[rows]
        if self.gpv is not None:
            v = np.hstack([self.y[rows], self.u_reading[rows]])
            self.gpv.reset(v, rows)
            self.gpv_obs[rows] = self._gpv_features(self.gpv.output(v, rows))

    @staticmethod
    def _gpv_features(p: np.ndarray) -> np.ndarray:
        out = np.empty((len(p), len(GPV_NAMES)))
        out[:, :3] = p
        out[:, 3] = np.sqrt(np.sum(p * p, axis=1))
        out[:, 4:10] = gps_design.REFERENCE_LINES.angles(p)
        out[:, 10:12] = gps_design.SENSOR_PLANE_SET.angles(p)
        return out

    def advance(self) -> None:
        """One sample for every engine of the batch."""
        if self.regulator is not None:
            self.u_d = self.regulator.command(self.y)
        self.y, self.u_reading = self.engine.step(self.u_d)
        self.steps += 1
        if self.gpv is not None:
            self.gpv_obs = self._gpv_features(self.gpv.step(np.hstack([self.y, self.u_reading])))

    def observation(self) -> np.ndarray:
        """The batch's observations, float32, inside the space (readings are saturated at
        the raw bounds already; GPV features are clipped to theirs)."""
        mode = self.config.obs_mode
        obs = np.empty((self.n, len(self._obs_low)), dtype=np.float32)
        if mode != "gpv":
            obs[:, :3] = self.y
            obs[:, 3:6] = self.u_reading
        if mode != "raw":
            np.clip(self.gpv_obs, self._gpv_low, self._gpv_high, out=obs[:, -len(GPV_NAMES) :])
        return obs

    def judge(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Rewards, terminated, truncated and outcome codes (-1: still running) after a step
        with ``action`` (declarations end the episode before the plant moves)."""
        cfg = self.config
        t = self.steps * cfg.dt
        active = t >= self.onset
        declared = action > 0
        hit = self.fault_mask[np.arange(self.n), np.maximum(action - 1, 0)]
        outcome = np.full(self.n, -1, dtype=np.int64)
        outcome[declared & active & hit] = 0
        outcome[declared & active & ~hit] = 1
        outcome[declared & ~active] = 2
        truncated = ~declared & (self.steps >= cfg.max_steps)
        ever_active = np.isfinite(self.onset) & (self.onset <= self.steps * cfg.dt)
        outcome[truncated & ever_active] = 3
        outcome[truncated & ~ever_active] = 4
        reward = np.where(active & ~declared, -cfg.step_penalty, 0.0)
        values = np.array([cfg.reward_correct, cfg.reward_wrong, cfg.reward_false_alarm,
                           cfg.reward_missed, 0.0])  # fmt: skip
        ended = outcome >= 0
        reward[ended] += values[outcome[ended]]
        return reward, declared, truncated, outcome

    def info(self, i: int) -> dict:
        t = float(self.steps[i] * self.config.dt)
        return {
            "t": t,
            "operating_point": float(self.engine.operating_point[i]),
            "deterioration": float(self.engine.deterioration[i]),
            "faults": [dict(f) for f in self.faults[i]],
            "fault_active": bool(t >= self.onset[i]),
        }


class GE21Env(gym.Env):
    """A GE-21 turbofan with a randomly injected actuator or sensor fault.

    ## Description

    A two-spool GE-21 engine (states N2, N25; actuators WF36, STP48, A8; sensors N2, N25,
    PS3) runs at an operating point of the paper's scale (1 = low power, 9 = take-off),
    under a FADEC-like regulator (``loop="closed"``) or at constant inputs (``loop="open"``,
    the paper's tests). At a random onset a fault hits one component (paper Sec. 4: bias,
    ramp, sine, stuck, dead or drift). The agent watches the readings and declares which
    component failed. The engine is a surrogate calibrated to the paper (see
    :mod:`fdigym.envs.ge21`).

    ## Action Space

    ``Discrete(7)``: 0 keeps watching; 1, 2, 3 declare actuator WF36, STP48, A8; 4, 5, 6
    declare sensor N2, N25, PS3. A declaration ends the episode.

    ## Observation Space

    ``Box(float32)`` with finite bounds, by ``obs_mode``:

    * ``raw`` (6): ``[y_N2, y_N25, y_PS3, u_WF36, u_STP48, u_A8]``, sensor and actuator
      servo-sensor readings in per-unit deviation from the trim, in ``[-1, 1]``;
    * ``gpv`` (12): ``[p1, p2, p3, |p|, th_WF36 ... th_PS3, ph_N2, ph_N25]``, the generalized
      parity vector of the paper's OP9 design (6.1), its norm, its angles (radians) to the six
      steady-state reference lines and to the N2 and N25 sensor planes;
    * ``both`` (18): ``raw`` then ``gpv``.

    ## Rewards

    A declaration of a faulty component after onset earns ``reward_correct`` (1.0); of
    another component after onset ``reward_wrong`` (-0.5); any declaration before onset or in
    a fault-free episode ``reward_false_alarm`` (-2.0). Each step of an active, undeclared
    fault costs ``step_penalty`` (0.0005), and a fault undeclared at the end of the episode
    costs ``reward_missed`` (-1.0). A fault-free episode watched to the end earns 0. A false
    alarm costs more than a miss (an unneeded engine shutdown), so that watching beats
    declaring at once for an agent that knows nothing yet.

    ## Starting State

    The engine at the trim of its operating point (every deviation zero, or the aged
    engine's offset), the GPV filter at rest. The operating point, deterioration and fault
    are drawn from the kwargs' distributions, or forced by ``reset(options=...)``:
    ``{"operating_point": 8.5, "deterioration": 0.0, "faults": [fault dicts]}``
    (``"faults": []`` is fault-free).

    ## Episode End

    Terminated on a declaration; truncated after ``episode_seconds``.

    ## Info

    Always ``t``, ``operating_point``, ``deterioration``, ``faults`` (the fault dicts: the
    ground truth) and ``fault_active``; at the end also ``outcome`` (one of ``correct,
    wrong, false_alarm, missed, correct_rejection``), ``declared`` (component or None) and
    ``delay`` (declaration time minus onset for declarations after onset, else None).

    ## Arguments

    ``obs_mode`` ("raw"), ``loop`` ("closed"), ``dt`` (0.02 s), ``episode_seconds`` (20),
    ``operating_point`` (a value or a (low, high) range; (1, 9)), ``deterioration`` (range in
    [0, 1]; 0), ``noise`` (dict of ``sensor``, ``servo``, ``process`` standard deviations;
    ``None`` is noise free; default ``DEFAULT_NOISE``), ``fault_distribution`` (dict, see
    :class:`FaultDistribution`), ``reward_correct``, ``reward_wrong``, ``reward_false_alarm``,
    ``reward_missed``, ``step_penalty``, ``render_mode`` (``"rgb_array"`` or None).

    ``fdigym/GE21Paper-v0`` is this env with the paper's conditions: OP9, open loop, noise
    free, 10 s episodes, one ramp bias of -5 % or -10 % (1 s ramp) with onset at 1 s.

    ## Version History

    * v0: initial version.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None, **kwargs: Any):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(
                f"render_mode={render_mode!r} is not one of {self.metadata['render_modes']}"
            )
        self.config = EnvConfig.from_kwargs(**kwargs)
        self.render_mode = render_mode
        self.action_space = spaces.Discrete(len(COMPONENTS) + 1)
        self.observation_space = observation_space(self.config.obs_mode)
        self._core: _Episodes | None = None
        self._history: list[np.ndarray] = []

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._core = _Episodes(
            self.config, 1, self.np_random, with_gpv=self.render_mode is not None
        )
        self._core.reset_rows(np.array([0]), [options], self.np_random)
        # Without rendering, steps run on the scalar fast path, taken over from the core.
        self._single = SingleEngine(self._core) if self.render_mode is None else None
        engine = self._core.engine
        self._static_info = (float(engine.operating_point[0]), float(engine.deterioration[0]),
                             float(self._core.onset[0]), self._core.faults[0])  # fmt: skip
        self._history = []
        self._record()
        return self._core.observation()[0], self._core.info(0)

    def step(self, action):
        core = self._core
        if core is None:
            raise RuntimeError("call reset() before step()")
        a = _action_index(action, self.action_space.n)
        single = self._single
        if single is None:
            if a == 0:
                core.advance()
            rewards, terminated, truncated, outcomes = core.judge(np.array([a]))
            reward, done, cut, outcome = (float(rewards[0]), bool(terminated[0]),
                                          bool(truncated[0]), int(outcomes[0]))  # fmt: skip
            steps, obs = int(core.steps[0]), core.observation()[0]
        else:
            if a == 0:
                single.advance()
            reward, done, cut, outcome = single.judge(a)
            steps, obs = single.steps, single.observation()
        t = steps * self.config.dt
        operating_point, deterioration, onset, faults = self._static_info
        info = {
            "t": t,
            "operating_point": operating_point,
            "deterioration": deterioration,
            "faults": [dict(f) for f in faults],
            "fault_active": t >= onset,
        }
        if outcome >= 0:
            info.update(_ending(t, onset, a, outcome))
        self._record()
        return obs, float(reward), done, cut, info

    def _record(self) -> None:
        if self.render_mode is not None:
            core = self._core
            t = core.steps[0] * core.config.dt
            self._history.append(np.r_[t, core.engine.fault_effect[0], core.gpv_obs[0]])

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; pass render_mode='rgb_array'")
            return None
        from fdigym.envs.rendering import render_history

        return render_history(np.array(self._history), self._core.faults[0])


def _action_index(action: object, n: int) -> int:
    """``action`` as an int in ``0..n-1`` (cheaper than ``Discrete.contains``), else
    ``ValueError`` naming it."""
    try:
        a = int(action)  # type: ignore[call-overload]
    except (TypeError, ValueError):
        a = -1
    if a != action or not 0 <= a < n or isinstance(action, bool):
        raise ValueError(f"action={action!r} is not in Discrete({n})")
    return a


def _ending(t: float, onset: float, action: int, outcome: int) -> dict:
    """The end-of-episode info: outcome name, declared component and delay."""
    delay = t - onset if outcome in (0, 1) else None
    return {
        "outcome": OUTCOMES[outcome],
        "declared": COMPONENTS[action - 1] if action > 0 else None,
        "delay": None if delay is None else float(delay),
    }


class GE21VectorEnv(VectorEnv):
    """``num_envs`` GE-21 engines stepped as one NumPy batch (the ``vector_entry_point``).

    Same kwargs, spaces, rewards and episodes as :class:`GE21Env`. Autoreset follows
    Gymnasium 1.x, by ``autoreset_mode``: ``"next_step"`` (default) ignores a row's action on
    the step after its episode ended, starts a new episode there and returns its first
    observation with reward 0; ``"same_step"`` starts the new episode in the step that ended
    the old one, returns the new first observation and puts the last one in
    ``infos["final_obs"]`` (as stable-baselines3 expects). ``reset(options=...)`` takes one
    options dict for every row, or ``{"per_env": [options_0, ..., options_{n-1}]}``.

    ``infos`` hold, per row, ``t``, ``operating_point``, ``deterioration``, ``fault_active``
    and ``faults`` (object array); ``outcome``, ``declared`` and ``delay`` are set (with their
    ``_outcome`` masks) on the rows whose episode ended at this step.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, autoreset_mode: str = "next_step", **kwargs: Any):
        modes = {"next_step": AutoresetMode.NEXT_STEP, "same_step": AutoresetMode.SAME_STEP}
        if autoreset_mode not in modes:
            raise ValueError(f"autoreset_mode={autoreset_mode!r} is not one of {list(modes)}")
        self.metadata = {**self.metadata, "autoreset_mode": modes[autoreset_mode]}
        self._same_step = autoreset_mode == "same_step"
        if (
            isinstance(num_envs, bool)
            or not isinstance(num_envs, (int, np.integer))
            or (num_envs < 1)
        ):
            raise ValueError(f"num_envs={num_envs!r} must be a positive integer")
        kwargs.pop("render_mode", None)
        self.config = EnvConfig.from_kwargs(**kwargs)
        self.num_envs = int(num_envs)
        self.single_action_space = spaces.Discrete(len(COMPONENTS) + 1)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.single_observation_space = observation_space(self.config.obs_mode)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._core: _Episodes | None = None
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._all = np.arange(self.num_envs)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        per_env = [options] * self.num_envs
        if options is not None and "per_env" in options:
            per_env = list(options["per_env"])
            if len(per_env) != self.num_envs:
                raise ValueError(
                    f"options['per_env'] has {len(per_env)} entries for {self.num_envs} envs"
                )
        self._core = _Episodes(self.config, self.num_envs, self.np_random)
        self._core.reset_rows(self._all, per_env, self.np_random)
        self._autoreset[:] = False
        return self._core.observation(), self._infos()

    def step(self, actions):
        core = self._core
        if core is None:
            raise RuntimeError("call reset() before step()")
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs,) or not np.all(
            (actions >= 0) & (actions < self.single_action_space.n)
        ):
            raise ValueError(f"actions must be {self.num_envs} integers in 0..6, got {actions!r}")
        actions = actions.astype(np.int64)
        restart = self._autoreset
        actions = np.where(restart, 0, actions)
        # A declaration ends the episode before the plant moves (as in GE21Env): judge it now,
        # keep its observation, and let the row's clock stand still while the batch advances.
        declaring = actions > 0
        if declaring.any():
            d_reward, _, _, d_outcome = core.judge(actions)
            d_obs = core.observation()[declaring]
        core.advance()
        reward, terminated, truncated, outcome = core.judge(np.where(declaring, 0, actions))
        if declaring.any():
            core.steps[declaring] -= 1
            reward[declaring], outcome[declaring] = d_reward[declaring], d_outcome[declaring]
            terminated[declaring], truncated[declaring] = True, False
        if restart.any():
            rows = np.flatnonzero(restart)
            core.reset_rows(rows, [None] * len(rows), self.np_random)
            reward[rows], terminated[rows], truncated[rows], outcome[rows] = 0.0, False, False, -1
        infos = self._infos()
        ended = np.flatnonzero(outcome >= 0)
        if len(ended):
            names = np.empty(self.num_envs, dtype=object)
            declared = np.empty(self.num_envs, dtype=object)
            delay = np.full(self.num_envs, np.nan)
            mask = np.zeros(self.num_envs, dtype=bool)
            for i in ended:
                end = _ending(
                    float(core.steps[i] * self.config.dt),
                    float(core.onset[i]),
                    int(actions[i]),
                    int(outcome[i]),
                )
                names[i], declared[i] = end["outcome"], end["declared"]
                delay[i] = np.nan if end["delay"] is None else end["delay"]
                mask[i] = True
            infos.update(outcome=names, _outcome=mask, declared=declared, _declared=mask.copy(),
                         delay=delay, _delay=mask.copy())  # fmt: skip
        obs = core.observation()
        if declaring.any():
            obs[declaring] = d_obs
        if self._same_step:
            if len(ended):
                final = np.empty(self.num_envs, dtype=object)
                final[ended] = list(obs[ended])
                core.reset_rows(ended, [None] * len(ended), self.np_random)
                obs = core.observation()
                infos.update(final_obs=final, _final_obs=mask.copy())
        else:
            self._autoreset = terminated | truncated
        return obs, reward, terminated, truncated, infos

    def _infos(self) -> dict:
        core = self._core
        t = core.steps * self.config.dt
        faults = core.faults_by_row.copy()
        ones = np.ones(self.num_envs, dtype=bool)
        return {
            "t": t, "_t": ones,
            "operating_point": core.engine.operating_point.copy(), "_operating_point": ones,
            "deterioration": core.engine.deterioration.copy(), "_deterioration": ones,
            "fault_active": t >= core.onset, "_fault_active": ones,
            "faults": faults, "_faults": ones,
        }  # fmt: skip


def simulate_observations(
    n_episodes: int,
    *,
    seed: int,
    steps: int | None = None,
    options: Sequence[Mapping] | None = None,
    **env_kwargs: Any,
) -> np.ndarray:
    """Observations ``(n_episodes, steps + 1, obs_dim)`` of episodes watched without declaring.

    Runs :class:`GE21VectorEnv` (one row per episode) with ``env_kwargs``; ``options[i]``
    forces episode ``i``. ``steps`` defaults to the whole episode.
    """
    venv = GE21VectorEnv(num_envs=n_episodes, **env_kwargs)
    steps = venv.config.max_steps if steps is None else int(steps)
    if not 0 <= steps <= venv.config.max_steps:
        raise ValueError(f"steps={steps!r} must be in 0..{venv.config.max_steps}")
    obs, _ = venv.reset(seed=seed, options=None if options is None else {"per_env": options})
    out = np.empty((n_episodes, steps + 1, obs.shape[1]), dtype=np.float32)
    out[:, 0] = obs
    watch = np.zeros(n_episodes, dtype=np.int64)
    for k in range(steps):
        out[:, k + 1] = venv.step(watch)[0]
    return out
