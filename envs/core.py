"""The engine batch behind both environments: the arrays the compiled kernel steps, and the
episode bookkeeping around it (per-episode seeds, reset options, fault ground truth).

An episode is a pure function of its seed and its reset options: the seed draws the operating
point, deterioration and fault that the options leave open (always in that order, so forcing
one leaves the others as they were) and keys the episode's counter-based noise. A row's
``k``-th episode after the one seeded ``s`` (autoreset, or ``reset()`` without a seed) has the
seed :func:`episode_seed` ``(s, k)``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from fdigym.checks import real
from fdigym.envs import gps_design, kernel
from fdigym.envs.config import GPV_NAMES, RESET_OPTION_KEYS, EnvConfig
from fdigym.envs.ge21 import (
    ACTUATORS,
    COMPONENTS,
    OP_MAX,
    OP_MIN,
    SurrogateParameters,
    closed_loop_trim,
    steady_state,
)
from fdigym.envs.innovation_features import InnovationStream
from fdigym.envs.noise import noise_key
from fdigym.envs.regulator import regulator_gains
from fdigym.envs.spaces import INNOVATION_BOUND, observation_space
from fdigym.faults import Fault, FaultSchedule, parse_faults

_AUTORESET_STREAM = 0x6175746F  # "auto": keeps derived seeds apart from other uses of a seed
#: Largest episode seed drawn or derived (seeds given by users may be any non-negative int).
SEED_BOUND = 2**63 - 1


def episode_seed(first_seed: int, k: int) -> int:
    """The seed of a row's ``k``-th episode after the one seeded ``first_seed`` (``k = 0``:
    ``first_seed`` itself; later ones a 63-bit hash of ``(first_seed, k)``)."""
    if k == 0:
        return int(first_seed)
    words = np.random.SeedSequence([int(first_seed), int(k), _AUTORESET_STREAM])
    return int(words.generate_state(1, np.uint64)[0] >> np.uint64(1))


def validate_seed(seed: object) -> int:
    """A seed as a non-negative int, or ``ValueError`` naming it."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed={seed!r} must be a non-negative integer")
    return int(seed)


def validate_actions(actions: object, n: int, n_actions: int) -> np.ndarray:
    """Actions as an int64 array ``(n,)`` in ``0 .. n_actions - 1``; booleans, non-integral or
    out-of-range values raise ``ValueError`` naming them."""
    a = np.asarray(actions)
    if a.dtype == np.int64 and a.shape == (n,):  # the common case: two reductions, no copy
        if a.min() >= 0 and a.max() < n_actions:
            return a
    if a.shape != (n,) and not (n == 1 and a.shape == ()):
        raise ValueError(f"actions must have shape ({n},), got {a.shape}")
    a = a.reshape(n)
    if a.dtype.kind not in "iuf":
        raise ValueError(f"actions={actions!r} must be integers in 0..{n_actions - 1}")
    if a.dtype.kind == "f":
        bad = ~np.isfinite(a) | (a != np.round(a))
        if bad.any():
            raise ValueError(
                f"actions {a[bad][:3].tolist()} are not integers in 0..{n_actions - 1}"
            )
    bad = (a < 0) | (a >= n_actions)  # before the cast: 1e300 is no int64
    if bad.any():
        raise ValueError(f"actions {a[bad][:3].tolist()} are outside 0..{n_actions - 1}")
    return a.astype(np.int64)


@lru_cache(maxsize=8)
def _gpv_matrices(dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The GPV filter (6.1) discretized with a zero-order hold: ``[Cd Dd]``, ``[Ad Bd]`` and
    the map from constant inputs to the state at rest ``[0 (I - Ad)^-1 Bd]`` (each ``(3, 9)``)."""
    sysd = gps_design.gpv_filter().sample(dt, method="zoh")
    A, B, C, D = (np.asarray(m) for m in (sysd.A, sysd.B, sysd.C, sysd.D))
    rest = np.hstack([np.zeros_like(A), np.linalg.solve(np.eye(len(A)) - A, B)])
    return (
        np.ascontiguousarray(np.hstack([C, D])),
        np.ascontiguousarray(np.hstack([A, B])),
        np.ascontiguousarray(rest),
    )


def _draw_episodes(
    cfg: EnvConfig, seeds: Sequence[int], options: Sequence[Mapping | None]
) -> tuple[list[float], list[float], list[list]]:
    """Operating points, ages and fault lists of episodes: drawn from each seed, overridden
    by the reset options given (validated)."""
    ops, dets, fault_lists = [], [], []
    for seed, opt in zip(seeds, options, strict=True):
        opt = {} if opt is None else opt
        if not isinstance(opt, Mapping):
            raise ValueError(f"options={opt!r} must be a dict")
        unknown = sorted(set(opt) - set(RESET_OPTION_KEYS))
        if unknown:
            raise ValueError(
                f"reset option(s) {unknown} unknown; allowed: {list(RESET_OPTION_KEYS)}"
            )
        rng = np.random.default_rng(seed)
        op = float(rng.uniform(*cfg.operating_point))
        det = float(rng.uniform(*cfg.deterioration))
        faults = cfg.fault_distribution.sample(rng)
        if opt.get("operating_point") is not None:
            op = real("operating_point", opt["operating_point"], low=OP_MIN, high=OP_MAX)
        if opt.get("deterioration") is not None:
            det = real("deterioration", opt["deterioration"], low=0.0, high=1.0)
        if opt.get("faults") is not None:
            faults = opt["faults"]
        ops.append(op)
        dets.append(det)
        fault_lists.append(parse_faults(faults, COMPONENTS))
    return ops, dets, fault_lists


def _onsets(faults: Sequence) -> tuple[float, float, float, int]:
    """The kernel's ``S_ONSET, S_ONSET_U, S_ONSET_Y, S_FAULTY`` of a row's faults: earliest
    onset of any, of an actuator and of a sensor fault (inf: none), and the faulty components
    as a bit mask."""
    onsets = [(f.onset, COMPONENTS.index(f.component)) for f in faults]
    n_actuators = len(ACTUATORS)
    return (
        min((t for t, _ in onsets), default=np.inf),
        min((t for t, c in onsets if c < n_actuators), default=np.inf),
        min((t for t, c in onsets if c >= n_actuators), default=np.inf),
        sum({1 << c for _, c in onsets}),
    )


@dataclass(frozen=True)
class Episode:
    """One fully specified episode: its seed and the reset options it runs with, validated
    (faults as :class:`~fdigym.faults.Fault` objects). Resetting with :attr:`options` runs the
    same episode bit for bit; :meth:`to_dict` is its JSON shape (suites, results files)."""

    seed: int
    operating_point: float
    deterioration: float
    faults: tuple[Fault, ...] = ()

    @classmethod
    def resolve(cls, config: EnvConfig, seed: object, options: Mapping | None = None) -> Episode:
        """The episode ``(seed, options)``: what ``options`` gives, and what it leaves open
        (operating point, deterioration, faults) as the seed draws it in ``config``'s env."""
        (op,), (det,), (faults,) = _draw_episodes(config, [validate_seed(seed)], [options])
        return cls(validate_seed(seed), op, det, tuple(faults))

    @property
    def options(self) -> dict:
        """The reset options of the episode (faults as :class:`~fdigym.faults.Fault`)."""
        return {
            "operating_point": self.operating_point,
            "deterioration": self.deterioration,
            "faults": list(self.faults),
        }

    @property
    def onset(self) -> float:
        """The earliest fault onset in seconds (``inf`` for a fault-free episode)."""
        return min((f.onset for f in self.faults), default=np.inf)

    def to_dict(self) -> dict:
        """The episode's JSON shape: ``{"seed", "options"}`` with the faults as dicts."""
        return {"seed": self.seed, "options": {**self.options, "faults": self.fault_dicts()}}

    def fault_dicts(self) -> list[dict]:
        """The faults as the dicts of docs/DESIGN.md."""
        return [f.to_dict() for f in self.faults]


class EngineBatch:
    """``n`` engines' episodes: state, coefficients, faults and noise keys of every row, stepped
    by :func:`fdigym.envs.kernel.env_step`.

    Parameters
    ----------
    config : EnvConfig
        The env's validated kwargs.
    n : int
        Rows.
    with_gpv : bool
        Run the GPV filter even in ``raw`` mode (rendering draws it).
    """

    def __init__(self, config: EnvConfig, n: int, with_gpv: bool = False):
        self.config, self.n = config, int(n)
        self.cfg, self.icfg = config.kernel_config(with_gpv)
        Kx, Ki = regulator_gains()
        self.gains = np.ascontiguousarray(np.hstack([Kx, Ki]))
        self._integral_gain_inv = np.linalg.inv(Ki)
        self.gpv_out, self.gpv_state, self.gpv_rest = _gpv_matrices(config.dt)
        self.lines = np.ascontiguousarray(gps_design.REFERENCE_LINES.unit.T)
        self.planes = np.ascontiguousarray(gps_design.SENSOR_PLANE_SET.basis.T)
        gpv_space = observation_space("gpv")
        self.feat_low = gpv_space.low.astype(float)
        self.feat_high = gpv_space.high.astype(float)
        n = self.n
        self.state = np.zeros((n, kernel.N_STATE))
        self.coef = np.zeros((n, kernel.N_COEF))
        self.steps = np.zeros(n, dtype=np.int64)
        self.keys = np.zeros(n, dtype=np.uint64)
        self.faults = FaultSchedule(n, COMPONENTS)
        self.obs = np.zeros(
            (n, observation_space(config.kernel_obs_mode).shape[0]), dtype=np.float32
        )
        self._power_column = config.observe_operating_point
        self._innovations = None
        if config.obs_mode == "innovations":
            self._innovations = InnovationStream(config)
            self._innovations.reset(n)
            self._innovation_obs = np.zeros((n, InnovationStream.features), dtype=np.float32)
        self.reward = np.zeros(n)
        self.outcome = np.full(n, kernel.RUNNING, dtype=np.int64)
        self.terminated = np.zeros(n, dtype=bool)
        self.truncated = np.zeros(n, dtype=bool)
        self.time = np.zeros(n)  # each row's time after the last step (restarted rows: 0)
        self.fault_active = np.zeros(n, dtype=bool)
        self.operating_point = np.zeros(n)
        self.deterioration = np.zeros(n)
        self.fault_lists = np.empty(n, dtype=object)  # the ground truth: fault dicts per row
        #: Each row's onset of a fault on each component (inf: that component does not fail).
        self.component_onset = np.full((n, len(COMPONENTS)), np.inf)
        self.seeds: list[int] = [0] * n  # the seed of each row's current episode
        self.first_seeds: list[int] = [0] * n  # the seed of each row's first episode
        self.episode_count = np.zeros(n, dtype=np.int64)

    @property
    def onset(self) -> np.ndarray:
        """Earliest fault onset of each row's episode (inf: fault-free)."""
        return self.state[:, kernel.S_ONSET]

    def start(
        self, rows: np.ndarray, seeds: Sequence[int], options: Sequence[Mapping | None]
    ) -> None:
        """Start first episodes with ``seeds`` in ``rows`` (the next ones: :meth:`restart`)."""
        # Fresh info arrays: those handed out with the last step stay as they were.
        self.time, self.fault_active = self.time.copy(), self.fault_active.copy()
        for i, s in zip(rows, seeds, strict=True):
            self.first_seeds[i] = int(s)
        self.episode_count[rows] = 0
        self._reset_rows(rows, seeds, options)

    def restart(self, rows: np.ndarray, options: Sequence[Mapping | None] | None = None) -> None:
        """Start each row's next episode, seeded by :func:`episode_seed`, forced by
        ``options[k]`` where given (else drawn from the kwargs)."""
        self.episode_count[rows] += 1
        seeds = [episode_seed(self.first_seeds[i], int(self.episode_count[i])) for i in rows]
        self._reset_rows(rows, seeds, [None] * len(rows) if options is None else options)

    def _reset_rows(
        self, rows: np.ndarray, seeds: Sequence[int], options: Sequence[Mapping | None]
    ) -> None:
        rows = np.asarray(rows, dtype=np.intp)
        cfg = self.config
        ops, dets, fault_lists = _draw_episodes(cfg, seeds, options)
        params = SurrogateParameters.at(np.array(ops), np.array(dets))
        self.coef[rows] = params.coefficients
        self.state[rows] = 0.0
        # Every engine starts at the trim of its loop: in closed loop where the regulator holds
        # it (an aged engine at other actuator positions, its integrators to match), in open
        # loop at the constant inputs (an aged engine's outputs off their nominal values).
        trim = np.zeros((len(rows), 3))
        if cfg.loop == "closed":
            trim = closed_loop_trim(params)
            self.state[rows, kernel.S_UD : kernel.S_UD + 3] = trim
            # Elementwise, not a matrix product: BLAS rounds differently by batch size.
            self.state[rows, kernel.S_XI : kernel.S_XI + 3] = -(
                trim[:, None, :] * self._integral_gain_inv[None]
            ).sum(axis=2)
        self.state[rows, kernel.S_X : kernel.S_X + 2] = steady_state(params, trim)
        self.component_onset[rows] = np.inf
        for k, i in enumerate(rows):
            self.state[i, kernel.S_ONSET : kernel.S_FAULTY + 1] = _onsets(fault_lists[k])
            for f in fault_lists[k]:
                c = COMPONENTS.index(f.component)
                self.component_onset[i, c] = min(self.component_onset[i, c], f.onset)
        self.steps[rows] = 0
        self.keys[rows] = [noise_key(s) for s in seeds]
        self.faults.set(rows, fault_lists)
        # Copy on write: the arrays handed out in infos are never changed afterwards.
        self.operating_point, self.deterioration = (
            self.operating_point.copy(),
            self.deterioration.copy(),
        )
        self.fault_lists = self.fault_lists.copy()
        self.operating_point[rows], self.deterioration[rows] = ops, dets
        for k, i in enumerate(rows):
            self.seeds[i] = int(seeds[k])
            self.fault_lists[i] = [f.to_dict() for f in fault_lists[k]]
        for handed_out in (self.operating_point, self.deterioration, self.fault_lists):
            handed_out.flags.writeable = False
        self.time[rows] = 0.0
        self.fault_active[rows] = self.state[rows, kernel.S_ONSET] <= 0.0
        kernel.env_reset_rows(
            rows, *self._rows_state(), self.gpv_out, self.gpv_rest, *self._features_out()
        )
        self._update_innovations(rows, restart=True)

    def step(self, actions: np.ndarray, skip: np.ndarray) -> tuple[int, int]:
        """One step of every row not in ``skip``, into fresh :attr:`obs`, :attr:`reward`,
        :attr:`outcome` (:data:`fdigym.envs.kernel.RUNNING` while an episode goes on),
        :attr:`terminated`, :attr:`truncated`, :attr:`time` and :attr:`fault_active` arrays,
        so that arrays handed out earlier stay as they were. The observations of skipped rows
        are left unwritten: restart those rows next. Returns the numbers of rows that ended
        and of rows skipped."""
        n = self.n
        self.obs = np.empty_like(self.obs)
        self.reward = np.empty(n)
        self.outcome = np.empty(n, dtype=np.int64)
        self.terminated = np.empty(n, dtype=bool)
        self.truncated = np.empty(n, dtype=bool)
        self.time = np.empty(n)
        self.fault_active = np.empty(n, dtype=bool)
        counts = kernel.env_step(
            actions,
            skip,
            *self._rows_state(),
            self.gains,
            self.gpv_out,
            self.gpv_state,
            *self._features_out(),
            self.reward,
            self.outcome,
            self.terminated,
            self.truncated,
            self.time,
            self.fault_active,
        )
        if self._innovations is not None:
            self._update_innovations(np.flatnonzero(~skip), restart=False)
        return counts

    def _update_innovations(self, rows: np.ndarray, restart: bool) -> None:
        """Feed the rows' new readings to the innovation stream (``innovations`` mode)."""
        if self._innovations is None or not len(rows):
            return
        raw = np.hstack([self.obs, self.operating_point[:, None].astype(np.float32)])
        flags = np.zeros(self.n, dtype=bool)
        flags[rows] = restart
        features, _ = self._innovations.update(raw, flags, rows)
        # A fresh array: the observations handed out earlier stay as they were.
        self._innovation_obs = self._innovation_obs.copy()
        self._innovation_obs[rows] = np.clip(features[rows, 0], -INNOVATION_BOUND, INNOVATION_BOUND)

    def observations(self) -> np.ndarray:
        """The rows' observations as the env hands them out: :attr:`obs` (the innovation
        features in ``innovations`` mode), with each row's operating point as a last column
        when the kwargs ``observe_operating_point``."""
        obs = self.obs if self._innovations is None else self._innovation_obs
        if not self._power_column:
            return obs
        return np.hstack([obs, self.operating_point[:, None].astype(np.float32)])

    def _rows_state(self) -> tuple:
        """The kernel's per-row arrays and configuration (the fault arrays may be reallocated
        when an episode brings more faults, so they are read at each call)."""
        faults = self.faults
        return (
            self.steps,
            self.keys,
            self.state,
            self.coef,
            faults.codes,
            faults.values,
            self.cfg,
            self.icfg,
        )

    def _features_out(self) -> tuple:
        return self.lines, self.planes, self.feat_low, self.feat_high, self.obs

    def fault_effect(self, i: int) -> np.ndarray:
        """Row ``i``'s fault signals at the last reading ``[a, s]`` (faulty minus true)."""
        return self.state[i, kernel.S_EFFECT : kernel.S_EFFECT + 6].copy()

    def gpv_features(self, i: int) -> np.ndarray:
        """Row ``i``'s GPV features (``GPV_NAMES``), unclipped."""
        return self.state[i, kernel.S_FEAT : kernel.S_FEAT + len(GPV_NAMES)].copy()
