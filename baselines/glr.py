"""``glr-bank``: a sequential generalized-likelihood-ratio isolator over the six component
hypotheses, on the whitened innovations of a scheduled steady-state Kalman filter.

The model (:mod:`fdigym.envs.innovations`): the surrogate linearized for a new engine at the node
of a grid of operating points nearest the episode's power setting (a known input: the
isolator asks the env for ``observe_operating_point``; the node at OP9 is the OP9 design of
Table 3.2), its steady-state Kalman filter designed from the env's noise and run as an LTI
system of the readings. The health reference: an aged engine sits at other trim readings
than a new one, so the first ``reference_time`` seconds of each episode (fault free: suites
keep onsets at 1 s or later) give the row's trim readings, and the filter runs on the
deviations from them (the reference is frozen afterwards, so no fault is absorbed). Only the
readings whose trim is unknown are learned: in closed loop the regulator integrates all three
sensed outputs, so their trim is zero and the actuators' positions are learned; in open loop
the inputs are held at trim and the outputs' offsets are learned. (A learned reference's
error is a constant offset that the GLR's long windows would accumulate.)

The test (Willsky and Jones' window-limited GLR): a fault on component ``c`` with time
profile ``f`` and unknown amplitude, starting at onset ``theta``, adds ``a w_cf(t - theta)``
to the whitened innovations ``eps``, where ``w_cf`` is the filter's whitened response to a
unit fault of that profile (:func:`fdigym.envs.innovations.signatures`). With the amplitude
maximized out, the log-likelihood ratio against no fault is

    ``lambda_cf(theta, t) = b' M^-1 b``, ``b = sum_{s = theta}^t w_cf(s - theta)' eps(s)``,
    ``M = sum_{s = theta}^t w_cf(s - theta) w_cf(s - theta)'``

(twice the log-likelihood ratio). Profiles: a step (bias, and stuck or dead components), a
ramp, an unbounded drift, and sines of a few periods with unknown phase (an in-phase and a
quadrature column, so ``b`` has two entries); candidate onsets start every
``onset_stride`` seconds and are kept for ``window`` seconds, and ``b`` of each is updated
recursively (``M`` depends only on the candidate's age and is tabulated). Per component,
``Lambda_c(t)`` is the largest ``lambda_cf(theta, t)`` over profiles and onsets.

Decision: the detection statistic is ``max_c Lambda_c``; when, for ``persistence`` samples
in a row, it stays above the threshold and the same component beats its best rival by the
isolation margin ``2 ln(isolation_odds)`` (posterior odds of at least ``isolation_odds`` to
one with equal priors, under the linear model), that component is declared. The threshold is set on
fault-free ``standard/train``-seed episodes of the env configuration, over the whole
envelope and engines of every age (deterioration 0-1), for the false-alarm target per
episode: the per-episode peaks' tail above their 90 % quantile is exponential (peaks over a
threshold, the shape-0 generalized Pareto law of maxima of chi-square statistics), fitted
there and extrapolated to the target, so that a rate of 1e-3 needs no 10^4 episodes.

A stuck sensor (its reading held) shifts no mean while the engine is steady, so a stale-data
check runs beside the GLR, as in engine controllers: a sensor reading that repeats exactly for
``flatline_samples`` samples, where the env's sensor noise is not zero, is declared. (A stuck
actuator in open loop, whose command is constant anyway, changes nothing that can be seen.)
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import ClassVar

import numpy as np

from fdigym._jit import compiled
from fdigym.baselines import CALIBRATION_CODE
from fdigym.envs.ge21 import COMPONENTS
from fdigym.envs.ge21_env import simulate_observations
from fdigym.envs.innovations import (
    InnovationFilter,
    grid_nodes,
    nearest_node,
    quadratic_input_design,
    scheduled_filters,
    signatures,
    stacked_design,
    whiten_sample,
)
from fdigym.envs.reference import StartupReference
from fdigym.envs.task import Task
from fdigym.isolation import (
    FIRST_DECLARATION,
    FIRST_SENSOR_DECLARATION,
    LOG_LIKELIHOOD_CEILING,
    Family,
    calibrated,
    persistent_level,
    readings_with_operating_point,
)

#: Smallest threshold: in noise-free configurations the statistic is of rounding size.
THRESHOLD_FLOOR = 25.0

#: Smallest energy of A8's quadratic signature, relative to its linear one, that is kept.
QUADRATIC_FLOOR = 1e-3
A8 = COMPONENTS.index("A8")


def profile_columns(
    dt: float, steps: int, ramp_times: tuple[float, ...], sine_periods: tuple[float, ...]
) -> np.ndarray:
    """Unit fault profiles ``(P, 2, steps)`` from onset: pairs of columns (a step and each
    ramp, with a second column of zeros; a drift with a step, so that a drift that began
    before the oldest candidate onset still fits; each sine and its quadrature)."""
    t = np.arange(steps) * dt
    zeros = np.zeros(steps)
    pairs = [(np.ones(steps), zeros)]
    pairs += [(np.minimum(t / r, 1.0), zeros) for r in ramp_times]
    pairs.append((t, np.ones(steps)))  # a drift with an offset: one that began earlier
    pairs += [(np.sin(2 * np.pi * t / p), np.cos(2 * np.pi * t / p)) for p in sine_periods]
    return np.array(pairs)


def signature_tables(
    design: InnovationFilter, profiles: np.ndarray, quadratic: InnovationFilter | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Whitened signatures ``(steps, 6, P, 2, 3)`` of each profile column on each component,
    and the inverse Gram matrices ``(steps, 6, P, 3)`` (entries ``[0, 0], [0, 1], [1, 1]``)
    of each pair summed from onset to each age (a column of zeros gets a zero inverse).

    With a ``quadratic`` design (:func:`fdigym.envs.innovations.quadratic_input_design`), A8's
    single-column profiles get a second column: the signature of the squared profile through
    A8's quadratic terms, with its own free amplitude, where it is not negligible (near OP9
    the direction of an A8 fault turns with its size)."""
    P, _, steps = profiles.shape
    sig = np.zeros((steps, len(COMPONENTS), P, 2, 3))
    for p in range(P):
        for col in range(2):
            if np.any(profiles[p, col]):
                sig[:, :, p, col] = signatures(design, profiles[p, col]).transpose(1, 0, 2)
        if quadratic is not None and not np.any(profiles[p, 1]):
            curved = signatures(quadratic, profiles[p, 0] ** 2)[A8]
            if np.sum(curved**2) > QUADRATIC_FLOOR * np.sum(sig[:, A8, p, 0] ** 2):
                sig[:, A8, p, 1] = curved
    return sig, gram_inverses(sig)


def grams(sig: np.ndarray) -> np.ndarray:
    """The Gram matrices ``(steps, H, P, 3)`` (entries ``[0, 0], [0, 1], [1, 1]``) of
    signatures ``(steps, H, P, 2, 3)``, each pair of columns summed from onset to each age."""
    g11 = np.cumsum(np.sum(sig[..., 0, :] ** 2, axis=-1), axis=0)
    g12 = np.cumsum(np.sum(sig[..., 0, :] * sig[..., 1, :], axis=-1), axis=0)
    g22 = np.cumsum(np.sum(sig[..., 1, :] ** 2, axis=-1), axis=0)
    return np.stack([g11, g12, g22], axis=-1)


def gram_inverses(sig: np.ndarray) -> np.ndarray:
    """The inverse Gram matrices ``(steps, H, P, 3)`` (entries ``[0, 0], [0, 1], [1, 1]``) of
    signatures ``(steps, H, P, 2, 3)``, each pair of columns summed from onset to each age (a
    column of zeros gets a zero inverse)."""
    g11, g12, g22 = np.moveaxis(grams(sig), -1, 0)
    det = g11 * g22 - g12**2
    pair = g22 > 0
    inverse = np.zeros(sig.shape[:3] + (3,))
    with np.errstate(divide="ignore", invalid="ignore"):
        inverse[..., 0] = np.where(pair, g22 / det, np.where(g11 > 0, 1.0 / g11, 0.0))
        inverse[..., 1] = np.where(pair, -g12 / det, 0.0)
        inverse[..., 2] = np.where(pair, g11 / det, 0.0)
    return np.nan_to_num(inverse)


@compiled(inline="always")
def _correlate(i, nd, eps, acc, age, sig, ginv, best, profile_best):
    """Add the whitened innovation ``eps`` to row ``i``'s correlations ``b`` of every
    candidate onset, component and profile (signatures of node ``nd``), age the candidates
    and write ``best[i] = Lambda_c`` and ``profile_best[i] = Lambda_cf`` (the largest over
    onsets, per profile)."""
    n_cand, n_comp, n_prof = acc.shape[1], acc.shape[2], acc.shape[3]
    length = sig.shape[1]
    for c in range(n_comp):
        best[i, c] = 0.0
        for p in range(n_prof):
            profile_best[i, c, p] = 0.0
    for j in range(n_cand):
        a = age[i, j]
        if a < 0:
            continue
        for c in range(n_comp):
            for p in range(n_prof):
                b1 = acc[i, j, c, p, 0]
                b2 = acc[i, j, c, p, 1]
                for r in range(3):
                    b1 += sig[nd, a, c, p, 0, r] * eps[r]
                    b2 += sig[nd, a, c, p, 1, r] * eps[r]
                acc[i, j, c, p, 0] = b1
                acc[i, j, c, p, 1] = b2
                lam = (
                    ginv[nd, a, c, p, 0] * b1 * b1
                    + 2.0 * ginv[nd, a, c, p, 1] * b1 * b2
                    + ginv[nd, a, c, p, 2] * b2 * b2
                )
                if lam > profile_best[i, c, p]:
                    profile_best[i, c, p] = lam
                if lam > best[i, c]:
                    best[i, c] = lam
        age[i, j] = a + 1 if a + 1 < length else -1


@compiled(allocates=True)
def glr_step(
    v,
    node,
    count,
    ref,
    q,
    acc,
    age,
    slot,
    above,
    leader,
    last,
    run,
    Aq,
    By,
    Bu,
    Cq,
    Du,
    W,
    sig,
    ginv,
    referenced,
    flatline,
    reference_steps,
    stride,
    threshold,
    margin,
    persistence,
    live,
    best,
    profile_best,
    stat,
    innovation,
    action,
):
    """One sample of every ``live`` row: the reference while ``count < reference_steps``,
    then the innovation filter, the candidate onsets' correlations and the decision (see the
    module docstring). Writes ``best`` (``Lambda_c``, ``(n, 6)``), ``profile_best``
    (``Lambda_cf``, ``(n, 6, P)``), ``stat`` (``max_c Lambda_c``; all 0 during the reference),
    ``innovation`` (the whitened innovation ``(n, 3)``; 0 during the reference) and
    ``action``; rows not ``live`` are left as they were, their action 0."""
    n_rows, n_cand = age.shape
    n_comp = acc.shape[2]
    eps = np.empty(3)
    for i in range(n_rows):
        if not live[i]:
            action[i] = 0
            continue
        k = count[i]
        count[i] = k + 1
        action[i] = 0
        frozen = -1
        for j in range(3):
            run[i, j] = run[i, j] + 1 if k > 0 and v[i, j] == last[i, j] else 0
            last[i, j] = v[i, j]
            if flatline[j] > 0 and run[i, j] >= flatline[j]:
                frozen = j
        if not whiten_sample(
            i, k, v, node[i], ref, q, Aq, By, Bu, Cq, Du, W, referenced, reference_steps, eps
        ):
            best[i] = 0.0
            profile_best[i] = 0.0
            stat[i] = 0.0
            innovation[i] = 0.0
            continue
        innovation[i] = eps
        nd = node[i]
        if (k - reference_steps) % stride == 0:
            s = slot[i]
            acc[i, s] = 0.0
            age[i, s] = 0
            slot[i] = (s + 1) % n_cand
        _correlate(i, nd, eps, acc, age, sig, ginv, best, profile_best)
        top, second, arg = -1.0, -1.0, 0
        for c in range(n_comp):
            if best[i, c] > top:
                second, top, arg = top, best[i, c], c
            elif best[i, c] > second:
                second = best[i, c]
        stat[i] = top
        # Persistence counts samples in a row that pass the threshold and the margin with the
        # same component (a large fault's first samples can favour a rival for a moment).
        ok = top > threshold and top - second >= margin
        above[i] = above[i] + 1 if ok and (above[i] == 0 or leader[i] == arg) else (1 if ok else 0)
        leader[i] = arg
        if above[i] >= persistence:
            action[i] = FIRST_DECLARATION + arg
        if frozen >= 0:
            action[i] = FIRST_SENSOR_DECLARATION + frozen


class GLRBank:
    """``glr-bank``: the sequential GLR isolator of the module docstring.

    Parameters
    ----------
    threshold : float or None
        Threshold on ``max_c Lambda_c``; ``None`` calibrates at the first :meth:`reset`
        for the task's false-alarm target.
    isolation_odds : float
        Posterior odds (> 1) the declared component must have over its best rival.
    persistence : int
        Consecutive samples above threshold before a declaration.
    window, onset_stride, reference_time : float
        Seconds a candidate onset is kept, between candidate onsets, and of the start-up
        reference.
    ramp_times, sine_periods : tuple of float
        Seconds of the ramp profiles and periods of the sine profiles.
    flatline_samples : int
        A sensor reading that repeats exactly for this many samples is declared stuck
        (where the env's sensor noise is not zero; 0 turns the check off).
    task : Task, dict or None
        What the isolator watches (:class:`~fdigym.envs.task.Task`, or env kwargs): the
        sample time, loop and noise of the design and of the calibration episodes, and the
        false-alarm target they calibrate for.
    """

    #: The board's one line on this entry.
    description = (
        "A sequential GLR bank over the six components (amplitude and onset unknown; step, "
        "ramp, drift and sine profiles) on power-scheduled Kalman innovations"
    )

    name: ClassVar[str] = "glr-bank"
    obs_mode: ClassVar[str] = "raw"
    family: ClassVar[Family] = Family.MODEL_BASED
    observe_operating_point: ClassVar[bool] = True

    def __init__(
        self,
        *,
        threshold: float | None = None,
        isolation_odds: float = 100.0,
        persistence: int = 5,
        window: float = 5.0,
        onset_stride: float = 0.1,
        reference_time: float = 0.8,
        ramp_times: tuple[float, ...] = (2.0,),
        sine_periods: tuple[float, ...] = (0.5, 1.5, 3.5),
        flatline_samples: int = 5,
        task: Task | dict | None = None,
    ):
        self.task = Task.of(task)
        self.config = self.task.config
        dt = self.config.dt
        if not isolation_odds > 1.0:
            raise ValueError(f"isolation_odds={isolation_odds!r} must be > 1")
        if int(persistence) < 1:
            raise ValueError(f"persistence={persistence!r} must be >= 1")
        if int(flatline_samples) < 0:
            raise ValueError(f"flatline_samples={flatline_samples!r} must be >= 0")
        if not (dt <= onset_stride <= window):
            raise ValueError(
                f"onset_stride={onset_stride!r} and window={window!r} must satisfy "
                f"dt={dt} <= onset_stride <= window"
            )
        self.margin = 2.0 * float(np.log(isolation_odds))
        self.persistence = int(persistence)
        self.stride = max(int(round(onset_stride / dt)), 1)
        self.length = max(int(round(window / dt)), self.stride)
        self.candidates = -(-self.length // self.stride)
        self.reference_steps = StartupReference.steps_for(float(reference_time), dt)
        self._referenced = StartupReference.unknown_trims(self.config.loop)
        # A noisy reading never repeats exactly; a stuck sensor's does.
        noisy = np.broadcast_to(np.asarray(self.config.noise.sensor, dtype=float), 3) > 0
        self._flatline = np.where(noisy, int(flatline_samples), 0).astype(np.int64)
        self.threshold = None if threshold is None else float(threshold)
        filters = scheduled_filters(self.config)
        self._design = stacked_design(filters)
        self.ramp_times, self.sine_periods = tuple(ramp_times), tuple(sine_periods)
        profiles = profile_columns(dt, self.length, self.ramp_times, self.sine_periods)
        #: Each grid node's innovation filter and its quadratic input design.
        self.designs = [
            (f, quadratic_input_design(f, float(op), self.config))
            for f, op in zip(filters, grid_nodes(), strict=True)
        ]
        tables = [self.tables(f, profiles, quadratic) for f, quadratic in self.designs]
        self._sig = np.ascontiguousarray(np.stack([t[0] for t in tables]))
        #: Fault profiles of the test (a step, the ramps, a drift, the sines).
        self.n_profiles = self._sig.shape[3]
        self._ginv = np.ascontiguousarray(np.stack([t[1] for t in tables]))

    def tables(
        self, design: InnovationFilter, profiles: np.ndarray, quadratic: InnovationFilter
    ) -> tuple[np.ndarray, np.ndarray]:
        """The signatures and inverse Gram matrices of the hypotheses at one grid node
        (:func:`signature_tables`: the six components)."""
        return signature_tables(design, profiles, quadratic)

    def reset(self, n_envs: int, seed: int | None = None) -> None:
        """Start ``n_envs`` rows (calibrating the threshold first if it is not set)."""
        if self.threshold is None:
            self.threshold = self.calibrate()
        self._start(int(n_envs))

    def _start(self, n: int) -> None:
        n_comp, n_prof = self._sig.shape[2], self._sig.shape[3]
        self.n = n
        self._node = np.zeros(n, dtype=np.int64)
        self._count = np.zeros(n, dtype=np.int64)
        self._ref = np.zeros((n, 6))
        self._q = np.zeros((n, 2))
        self._acc = np.zeros((n, self.candidates, n_comp, n_prof, 2))
        self._age = np.full((n, self.candidates), -1, dtype=np.int64)
        self._slot = np.zeros(n, dtype=np.int64)
        self._above = np.zeros(n, dtype=np.int64)
        self._leader = np.zeros(n, dtype=np.int64)
        self._last = np.zeros((n, 3))
        self._run = np.zeros((n, 3), dtype=np.int64)
        self._fresh = np.ones(n, dtype=bool)
        self._live = np.ones(n, dtype=bool)
        self.statistic = np.zeros(n)
        self.component_statistics = np.zeros((n, n_comp))
        self.profile_statistics = np.zeros((n, n_comp, n_prof))
        #: The whitened innovation of each row's last sample (0 during the reference).
        self.innovation = np.zeros((n, 3))

    def retire(self, rows: np.ndarray) -> None:
        """Rows (mask ``(n,)``) whose actions no longer count: they are not computed (their
        statistics keep their last values, their actions are 0) until the next reset."""
        self._live = ~np.asarray(rows, dtype=bool)

    @property
    def referenced(self) -> np.ndarray:
        """Rows ``(n,)`` whose start-up reference is learned (their statistics are live)."""
        return self._count > self.reference_steps

    @property
    def stale_readings(self) -> np.ndarray:
        """Sensors ``(n, 3)`` whose reading has repeated exactly for ``flatline_samples``
        samples (where the env's sensor noise is not zero)."""
        return (self._flatline > 0) & (self._run >= self._flatline)

    def act(self, obs: np.ndarray, done: np.ndarray) -> np.ndarray:
        """Actions ``(n,)`` for raw observations with the operating point ``(n, 7)``; ``done``
        rows restart."""
        obs = readings_with_operating_point(obs, "glr-bank")
        restart = np.asarray(done, dtype=bool) | self._fresh
        self._fresh[:] = False
        if restart.any():
            rows = np.flatnonzero(restart)
            self._node[rows] = nearest_node(obs[rows, 6])
            self._count[rows] = 0
            self._ref[rows] = 0.0
            self._q[rows] = 0.0
            self._age[rows] = -1
            self._slot[rows] = 0
            self._above[rows] = 0
            self._run[rows] = 0
        action = np.empty(self.n, dtype=np.int64)
        glr_step(
            np.ascontiguousarray(obs),
            self._node,
            self._count,
            self._ref,
            self._q,
            self._acc,
            self._age,
            self._slot,
            self._above,
            self._leader,
            self._last,
            self._run,
            *self._design,
            self._sig,
            self._ginv,
            self._referenced,
            self._flatline,
            self.reference_steps,
            self.stride,
            self.kernel_threshold(),
            self.margin,
            self.persistence,
            self._live,
            self.component_statistics,
            self.profile_statistics,
            self.statistic,
            self.innovation,
            action,
        )
        return action

    def detection_statistic(self) -> np.ndarray:
        """The statistic the threshold is calibrated on, per row: ``max_c Lambda_c``."""
        return self.statistic

    def kernel_threshold(self) -> float:
        """The threshold the kernel's own decision uses (infinite while uncalibrated)."""
        return np.inf if self.threshold is None else self.threshold

    def calibration_kwargs(self) -> dict:
        """Env kwargs of the calibration episodes: the watched configuration, fault free,
        engines of every age."""
        return self.task.calibration_kwargs(self)

    def fault_free_peaks(
        self, seeds: Sequence[int], options: Sequence[dict] | None = None
    ) -> np.ndarray:
        """Per fault-free engine of ``seeds`` (``options``, where given, the reset options of
        each), the highest level ``max_c Lambda_c`` exceeds for ``persistence`` samples
        (:func:`fdigym.isolation.persistent_level`)."""
        kwargs = self.calibration_kwargs()
        n_episodes = len(seeds)
        forced = None if options is None else list(options)
        obs = simulate_observations(n_episodes, seed=list(seeds), options=forced, **kwargs)
        threshold, self.threshold = self.threshold, None
        self._start(n_episodes)
        stats = np.empty(obs.shape[:2])
        done = np.ones(n_episodes, dtype=bool)
        for k in range(obs.shape[1]):
            self.act(obs[:, k], done)
            stats[:, k] = self.detection_statistic()
            done[:] = False
        self.threshold = threshold
        return persistent_level(stats, self.persistence)

    def calibrate(self) -> float:
        """Threshold for the false-alarm target (module docstring: exponential tail of the
        fault-free peaks above their 90 % quantile)."""
        spec = self.task.false_alarms
        rule = (spec.rate, self.persistence, self.length, self.stride)
        key = [
            self.name,
            self.task.env_kwargs,
            spec.episodes,
            rule,
            self.reference_steps,
            self._sig.shape,
        ]
        return calibrated(
            [*key, spec.key()],
            lambda: spec.threshold(
                self.fault_free_peaks(*spec.calibration_engines()), THRESHOLD_FLOOR
            ),
            CALIBRATION_CODE,
            (THRESHOLD_FLOOR, LOG_LIKELIHOOD_CEILING),
        )
