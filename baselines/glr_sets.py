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
  ``second_threshold`` and beats the next ``b``'s by the margin is the candidate;
* a candidate that stays the candidate for ``persistence`` samples is declared, one
  component per sample. At most two components are declared (the hypotheses are pairs),
  and stale sensor readings are declared as in ``glr-bank``.

``second_threshold`` (1.5) was chosen on ``multi/dev`` (600 episodes): score 0.618, against
0.610 at 0.7, 0.587 at 3, 0.564 at 5 and 0.529 at 10. Calibrating it instead for a 2 % rate of
false second declarations on single-fault engines of every age (the tail of their gains) gave
21 and 0.488: aged engines misfit the new-engine model enough to hold it there.
"""

from __future__ import annotations

from itertools import combinations
from typing import ClassVar

import numpy as np

from fdigym.baselines.glr import GLRBank, gram_inverses, signature_tables
from fdigym.envs.ge21 import COMPONENTS
from fdigym.envs.innovations import InnovationFilter, signatures
from fdigym.isolation import (
    FIRST_DECLARATION,
    KEEP_WATCHING,
)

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


class GLRSetBank(GLRBank):
    """``glr-sets``: the GLR bank over sets of the module docstring.

    Parameters
    ----------
    second_threshold : float
        Least gain of a pair over a single member (module docstring) that names the pair.
    **kwargs
        Those of :class:`fdigym.baselines.glr.GLRBank` (its ramps, sines and window must keep a
        step first and a ramp second).
    """

    name: ClassVar[str] = "glr-sets"
    declares_sets: ClassVar[bool] = True

    def __init__(self, *, second_threshold: float = 1.5, **kwargs):
        if not second_threshold > 0:
            raise ValueError(f"second_threshold={second_threshold!r} must be > 0")
        self.second_threshold = float(second_threshold)
        super().__init__(**kwargs)

    def tables(self, design, profiles, quadratic):
        return set_signature_tables(design, profiles, quadratic)

    def kernel_threshold(self) -> float:
        return np.inf  # the kernel computes the statistics; the sets are decided here

    def detection_statistic(self) -> np.ndarray:
        return self.component_statistics[:, : len(COMPONENTS)].max(axis=1)

    def _start(self, n: int) -> None:
        super()._start(n)
        self._declared = np.zeros((n, len(COMPONENTS)), dtype=bool)
        self._pending = np.zeros((n, len(COMPONENTS)), dtype=bool)
        self._candidate = np.full(n, -1, dtype=np.int64)
        self._lasting = np.zeros(n, dtype=np.int64)

    def act(self, obs: np.ndarray, done: np.ndarray) -> np.ndarray:
        """Actions ``(n,)``: at most one component declared per row and sample."""
        restart = np.asarray(done, dtype=bool) | self._fresh
        for state in (self._declared, self._pending):
            state[restart] = False
        self._candidate[restart], self._lasting[restart] = -1, 0
        stale = super().act(obs, done)  # the kernel declares only stale sensors here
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
        self._declared[rows, choice[rows]] = True
        self._pending[rows, choice[rows]] = False
        return np.where(go, FIRST_DECLARATION + choice, KEEP_WATCHING)

    def _candidates(self) -> np.ndarray:
        """Each row's candidate hypothesis this sample (-1: none)."""
        stats = self.component_statistics
        n_comp = len(COMPONENTS)
        single, pairs = stats[:, :n_comp], stats[:, n_comp:]
        rows = np.arange(len(stats))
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
        # one declared: the pair with it that gains most over it alone
        held = np.argmax(self._declared, axis=1)
        with_held = stats[rows[:, None], np.maximum(PAIR_HYPOTHESIS[held], 0)]
        alone = single[rows, held][:, None]
        raw = np.where(PAIR_HYPOTHESIS[held] >= 0, with_held - alone, -np.inf)
        raw[self._declared] = -np.inf
        other = raw.argmax(axis=1)
        best_raw, next_raw = raw.max(axis=1), np.partition(raw, -2, axis=1)[:, -2]
        best_gain = best_raw / np.sqrt(alone[:, 0] + threshold)
        second = PAIR_HYPOTHESIS[held, other]
        # the rivals compare in log-likelihood, as every margin of the bank
        second_ok = (best_gain >= self.second_threshold) & (best_raw - next_raw >= self.margin)
        candidate = np.where(count == 0, first, np.where(second_ok, second, -1))
        return np.where(detected & (count < 2), candidate, -1)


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
