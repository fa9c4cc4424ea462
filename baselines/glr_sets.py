"""``glr-sets``: the GLR bank of :mod:`fdigym.baselines.glr` over sets of failed components,
for ``fdigym/GE21Multi-v0``: the six single hypotheses and the fifteen pairs, tested on the
same whitened innovations by the same window-limited GLR, declaring sequentially.

Hypotheses: each single component with the profiles of ``glr-bank`` and one more, a fault
that began before the window and has settled (the filter's steady response to a step, a
constant in the innovations: the model of a component declared some time ago). Each pair
``{a, b}`` with two free amplitudes, one column per component, as six profiles: both
starting together as steps or as ramps (a common cause), and one settled while the other
starts as a step or a ramp (a second failure while the first is being handled).

Decision, with ``Lambda_h`` the GLR of hypothesis ``h`` (largest over onsets and profiles)
and ``h_d`` the detection threshold:

* detection as ``glr-bank``: the largest single ``Lambda_c`` above ``h_d``, calibrated on
  fault-free engines for the false-alarm target;
* a pair's gain over a single component ``a`` is ``(Lambda_ab - Lambda_a) / sqrt(Lambda_a +
  h_d)``: the gain in units of the spread of ``Lambda_a`` itself (a noncentral chi-square's
  standard deviation grows as the square root of its mean), so that the small misfit of a
  large single fault to its profiles does not read as a second fault;
* with nothing declared, the leading single component is the candidate when it beats its
  rival by the isolation margin, unless the leading pair's gain over it is at least
  ``second_threshold`` (and the pair beats the other pairs by the margin): then the pair is;
* with one component ``a`` declared, the pair ``{a, b}`` whose gain over ``a`` is at least
  ``second_threshold`` and beats the next ``b``'s by the margin is the candidate; where no
  pair is, the second-fault test (:mod:`fdigym.baselines.glr_second`) names ``b``: ``a``'s
  fault explained by the profile that fits it best (a step, a ramp, a drift or a sine of one
  of ``explained_periods``, from its estimated onset), ``b``'s gain ``Gamma_b`` over ``a``
  alone at least ``h_d``, ``explained_threshold`` spreads ``sqrt(Lambda_a + h_d)`` and
  ``explained_fraction`` of ``Lambda_a`` (a large fault's misfit grows with it), beating the
  next ``b``'s by the margin. A pair hypothesis holds ``a`` settled, a constant: it misses a
  second fault after a sine or a drift, which the test explains by its shape;
* a candidate that stays the candidate for ``persistence`` samples is declared, one
  component per sample. At most two components are declared (the hypotheses are pairs),
  and stale sensor readings are declared as in ``glr-bank``.

``second_threshold`` (1.5) was chosen on ``multi/dev`` (600 episodes): score 0.618, against
0.610 at 0.7, 0.587 at 3, 0.564 at 5 and 0.529 at 10. Calibrating it instead for a 2 % rate of
false second declarations on single-fault engines of every age (the tail of their gains) gave
21 and 0.488: aged engines misfit the new-engine model enough to hold it there.

The second-fault test was designed on ``multi/dev`` (1000 episodes) and on 600 episodes of
``multi/shift``'s generator on ``multi/dev`` seeds (9,500,000 on; open loop, twice the noise),
where the pairs' rule alone scores 0.594 and 0.639; as shipped, 0.662 and 0.658.
``explained_fraction`` 0 / 0.02 / 0.1 / 0.2 gave 0.657 / 0.659 / 0.655 / 0.629 and 0.617 /
0.622 / 0.656 / 0.657 (without it, aged engines and large single faults misfit enough for
false second declarations). With ``explained_fraction`` 0 on ``multi/dev``: sines at 10 / 16
/ 24 periods in 0.5-6 s, or the shipped 32 in 0.4-8 s, 0.632 / 0.650 / 0.659 / 0.660 (a held
sine's period mismatch leaks into ``Gamma_b``); ``explained_threshold`` 3 / 5 / 8 at 16
periods 0.650 / 0.648 / 0.632, 2 at 24 periods 0.651; the test in place of the pairs' rule
(not after it) 0.636 at 2, 0.623 at 4.
"""

from __future__ import annotations

from itertools import combinations
from typing import ClassVar

import numpy as np

from fdigym.baselines.glr import GLRBank, gram_inverses, signature_tables
from fdigym.baselines.glr_second import SecondFaultTest
from fdigym.envs.ge21 import COMPONENTS
from fdigym.envs.innovations import InnovationFilter, signatures
from fdigym.isolation import (
    FIRST_DECLARATION,
    KEEP_WATCHING,
)

#: Periods (seconds) of the sines a declared component's fault is explained by: 32 from 0.4 to
#: 8 s in equal ratios (a held sine's period must be matched over many cycles).
EXPLAINED_PERIODS: tuple[float, ...] = tuple(round(float(p), 3) for p in np.geomspace(0.4, 8.0, 32))
#: The fifteen pairs of components, in hypothesis order after the six singles.
PAIRS: tuple[tuple[int, int], ...] = tuple(combinations(range(len(COMPONENTS)), 2))
#: ``PAIR_HYPOTHESIS[a, b]``: the hypothesis index of the pair ``{a, b}`` (-1 on the diagonal).
PAIR_HYPOTHESIS = np.full((len(COMPONENTS), len(COMPONENTS)), -1, dtype=np.int64)
for _k, (_a, _b) in enumerate(PAIRS):
    PAIR_HYPOTHESIS[_a, _b] = PAIR_HYPOTHESIS[_b, _a] = len(COMPONENTS) + _k


def set_signature_tables(
    design: InnovationFilter, profiles: np.ndarray, quadratic: InnovationFilter
) -> tuple[np.ndarray, np.ndarray]:
    """Signatures ``(steps, 21, P + 1, 2, 3)`` and inverse Gram matrices of the hypotheses of
    the module docstring (profile 0 is the step, profile 1 the first ramp)."""
    single, _ = signature_tables(design, profiles, quadratic)
    steps, n_comp, P = single.shape[:3]
    settled = signatures(design, np.ones(3 * steps))[:, -1]  # (6, 3): the steady response
    sig = np.zeros((steps, n_comp + len(PAIRS), P + 1, 2, 3))
    sig[:, :n_comp, :P] = single
    sig[:, :n_comp, P, 0] = settled[None]
    for k, (a, b) in enumerate(PAIRS):
        h = n_comp + k
        for p in (0, 1):  # together: steps, ramps
            sig[:, h, p, 0], sig[:, h, p, 1] = single[:, a, p, 0], single[:, b, p, 0]
            sig[:, h, 2 + p, 0], sig[:, h, 2 + p, 1] = settled[a], single[:, b, p, 0]
            sig[:, h, 4 + p, 0], sig[:, h, 4 + p, 1] = single[:, a, p, 0], settled[b]
    return sig, gram_inverses(sig)


class GLRSetStatistics(GLRBank):
    """The statistics ``Lambda_h`` of the hypotheses of the module docstring, every sample,
    with no decision (the kernel declares only stale sensors): what ``glr-sets`` decides on,
    and what a learned isolator may read."""

    name: ClassVar[str] = "glr-set-statistics"

    def tables(self, design, profiles, quadratic):
        return set_signature_tables(design, profiles, quadratic)

    def kernel_threshold(self) -> float:
        return np.inf  # the kernel computes the statistics; the sets are decided above it

    def detection_statistic(self) -> np.ndarray:
        return self.component_statistics[:, : len(COMPONENTS)].max(axis=1)


class GLRSetBank(GLRSetStatistics):
    """``glr-sets``: the GLR bank over sets of the module docstring.

    Parameters
    ----------
    second_threshold : float
        Least gain of a pair over a single member (module docstring) that names the pair.
    explained_threshold, explained_fraction : float
        Least ``Gamma_b`` of the second-fault test that names ``b``, in spreads
        ``sqrt(Lambda_a + h_d)`` and as a fraction of ``Lambda_a`` (module docstring).
    explained_periods : tuple of float
        Periods (seconds) of the sines a declared component's fault is explained by.
    **kwargs
        Those of :class:`fdigym.baselines.glr.GLRBank` (its ramps, sines and window must keep a
        step first and a ramp second).
    """

    #: The board's one line on this entry.
    description = (
        "glr-bank over sets: after each declaration a GLR test of one more fault on the "
        "components not yet named"
    )

    name: ClassVar[str] = "glr-sets"
    declares_sets: ClassVar[bool] = True

    def __init__(
        self,
        *,
        second_threshold: float = 1.5,
        explained_threshold: float = 3.0,
        explained_fraction: float = 0.05,
        explained_periods: tuple[float, ...] = EXPLAINED_PERIODS,
        **kwargs,
    ):
        for key, value in (
            ("second_threshold", second_threshold),
            ("explained_threshold", explained_threshold),
        ):
            if not value > 0:
                raise ValueError(f"{key}={value!r} must be > 0")
        if not 0 <= explained_fraction < 1:
            raise ValueError(f"explained_fraction={explained_fraction!r} must be in [0, 1)")
        if not explained_periods or min(explained_periods) <= 0:
            raise ValueError(f"explained_periods={explained_periods!r} must be positive seconds")
        self.second_threshold = float(second_threshold)
        self.explained_threshold = float(explained_threshold)
        self.explained_fraction = float(explained_fraction)
        self.explained_periods = tuple(float(p) for p in explained_periods)
        super().__init__(**kwargs)
        self._second = SecondFaultTest(
            self.designs,
            self._sig[:, :, : len(COMPONENTS)],
            self.config.dt,
            self.ramp_times,
            self.explained_periods,
            self.candidates,
            switch=self.margin,
        )

    def _start(self, n: int) -> None:
        super()._start(n)
        self._declared = np.zeros((n, len(COMPONENTS)), dtype=bool)
        self._pending = np.zeros((n, len(COMPONENTS)), dtype=bool)
        self._candidate = np.full(n, -1, dtype=np.int64)
        self._lasting = np.zeros(n, dtype=np.int64)
        self._second.start(n)

    def act(self, obs: np.ndarray, done: np.ndarray) -> np.ndarray:
        """Actions ``(n,)``: at most one component declared per row and sample."""
        restart = np.asarray(done, dtype=bool) | self._fresh
        for state in (self._declared, self._pending):
            state[restart] = False
        self._candidate[restart], self._lasting[restart] = -1, 0
        stale = super().act(obs, done)  # the kernel declares only stale sensors here
        position = (self._count - 1) % self.length
        self._second.held[restart | ~self._live] = -1
        self._second.step(self._node, self.innovation, self._acc, self._age, position)
        candidate = self._candidates()
        same = (candidate >= 0) & (candidate == self._candidate)
        self._lasting = np.where(same, self._lasting + 1, (candidate >= 0).astype(np.int64))
        self._candidate = candidate
        commit = self._lasting >= self.persistence
        self._pending[commit] |= _members(candidate[commit])
        self._pending &= ~self._declared
        flat = (stale > KEEP_WATCHING) & (self._declared.sum(axis=1) < 2)
        self._pending[flat, stale[flat] - FIRST_DECLARATION] = True
        single = self.component_statistics[:, : len(COMPONENTS)]
        choice = np.argmax(np.where(self._pending, single, -np.inf), axis=1)
        go = self._pending.any(axis=1) & self._live
        rows = np.flatnonzero(go)
        firsts = rows[~self._declared[rows].any(axis=1)]
        self._declared[rows, choice[rows]] = True
        self._pending[rows, choice[rows]] = False
        self._second.held[self._declared.sum(axis=1) != 1] = -1
        if len(firsts):
            self._second.hold(
                firsts, choice[firsts], self._node, self._acc, self._age, self._ginv, position
            )
        return np.where(go, FIRST_DECLARATION + choice, KEEP_WATCHING)

    def _candidates(self) -> np.ndarray:
        """Each row's candidate hypothesis this sample (-1: none)."""
        stats = self.component_statistics
        n_comp = len(COMPONENTS)
        single, pairs = stats[:, :n_comp], stats[:, n_comp:]
        top, leader = single.max(axis=1), single.argmax(axis=1)
        threshold = np.inf if self.threshold is None else self.threshold
        detected = (top > threshold) & self._live & ~self._pending.any(axis=1)
        count = self._declared.sum(axis=1)
        # nothing declared: the best single, or the best pair when it gains enough
        rival = np.partition(single, -2, axis=1)[:, -2]
        pair_top, pair_best = pairs.max(axis=1), pairs.argmax(axis=1)
        pair_rival = np.partition(pairs, -2, axis=1)[:, -2]
        opening = (pair_top - top) / np.sqrt(top + threshold)
        pair_ok = (pair_top - pair_rival >= self.margin) & (opening >= self.second_threshold)
        first = np.where(
            pair_ok, n_comp + pair_best, np.where(top - rival >= self.margin, leader, -1)
        )
        candidate = np.where(count == 0, first, self._second_candidates(threshold))
        return np.where(detected & (count < 2), candidate, -1)

    def _second_candidates(self, threshold: float) -> np.ndarray:
        """With one component ``a`` declared, each row's candidate pair (-1: none): the pair
        with ``a`` that gains most over it alone, else the second-fault test's best."""
        stats = self.component_statistics
        single = stats[:, : len(COMPONENTS)]
        rows = np.arange(len(stats))
        held = np.argmax(self._declared, axis=1)
        alone = single[rows, held]
        spread = np.sqrt(alone + threshold)
        with_held = stats[rows[:, None], np.maximum(PAIR_HYPOTHESIS[held], 0)]
        raw = np.where(PAIR_HYPOTHESIS[held] >= 0, with_held - alone[:, None], -np.inf)
        raw[self._declared] = -np.inf
        gain = np.where(self._declared, -np.inf, self._second.gain)
        candidate = np.full(len(stats), -1)
        # the pairs' rule first; the rivals compare in log-likelihood, as every margin
        explained = np.maximum(self.explained_threshold * spread, self.explained_fraction * alone)
        levels = (np.maximum(explained, threshold), self.second_threshold * spread)
        for gains, level in zip((gain, raw), levels, strict=True):
            best, runner = gains.max(axis=1), np.partition(gains, -2, axis=1)[:, -2]
            runner = np.where(np.isfinite(runner), runner, -1e300)  # one rival: none to beat
            ok = (best >= level) & (best - runner >= self.margin)
            candidate = np.where(ok, PAIR_HYPOTHESIS[held, gains.argmax(axis=1)], candidate)
        return candidate


def _members(hypotheses: np.ndarray) -> np.ndarray:
    """The components ``(len(hypotheses), 6)`` of each hypothesis index."""
    n_comp = len(COMPONENTS)
    out = np.zeros((len(hypotheses), n_comp), dtype=bool)
    single = hypotheses < n_comp
    out[np.flatnonzero(single), hypotheses[single]] = True
    for k, (a, b) in enumerate(PAIRS):
        rows = hypotheses == n_comp + k
        out[rows, a] = out[rows, b] = True
    return out
