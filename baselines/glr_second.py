"""The second-fault test of ``glr-sets``: with one component ``a`` declared, the GLR of each
other component ``b`` starting at a candidate onset, with ``a``'s fault explained by a profile
of its own and a free amplitude, both fitted on the same window.

``a``'s onset is that of its largest statistic when it is declared. Its profile is the one of
:class:`HeldProfiles` (a step, ramps, a drift, sines on a grid of periods, each from that
onset) that best explains the innovations over the oldest live candidate window; it is
re-chosen where another beats it by a margin. For a candidate onset ``theta`` and profile
``f`` of ``b``, the columns of ``a`` and of ``b`` are fitted together on the innovations
from ``theta``; the test's statistic is the gain of the joint fit over ``a``'s alone,

    ``Gamma_b(t) = max_{theta, f} [v' G^-1 v - v_a' G_a^-1 v_a]``,

``v`` the correlations of both columns with the innovations and ``G`` their Gram matrix (the
cross terms accumulated per candidate, since ``a``'s age differs from ``b``'s; recomputed
from the window's innovations where ``a``'s profile changes). A fault of ``a`` that is not a
constant in the innovations (a sine, a drift) is so explained by its shape, where the pair
hypotheses of :mod:`fdigym.baselines.glr_sets` hold it settled.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fdigym._jit import compiled
from fdigym.baselines.glr import grams, signature_tables
from fdigym.envs.innovations import InnovationFilter

#: Seconds after which every response of the innovation filter is steady (its step response
#: is within 1e-3 of its final value after 1 s at every node).
SETTLE_SECONDS = 3.0
#: A column is left out of a fit where its energy is below this fraction of the largest, or
#: where all but this fraction of it lies in the span of the columns before it (rounding).
COLUMN_FLOOR = 1e-8


@dataclass(frozen=True)
class HeldProfiles:
    """The profiles a held component's fault is explained by, each tabulated from its onset
    until its response is steady and continued from there: ``period[p]`` samples periodic (1:
    constant), or 0, linear (a drift). ``table`` ``(nodes, rows, 6, 2, 3)`` holds profile
    ``p``'s whitened signatures in rows ``offset[p]`` to ``offset[p] + length[p]``."""

    table: np.ndarray
    offset: np.ndarray
    length: np.ndarray
    period: np.ndarray

    @property
    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(table, offset, length, period)``, as the kernels take them."""
        return self.table, self.offset, self.length, self.period

    @classmethod
    def build(
        cls,
        designs: Sequence[tuple[InnovationFilter, InnovationFilter]],
        dt: float,
        ramp_times: Sequence[float],
        periods: Sequence[float],
    ) -> HeldProfiles:
        """The step, the ramps, the drift and a sine of each period (rounded to whole
        samples) on the ``designs`` (each node's filter and its quadratic input design)."""
        settle = int(round(SETTLE_SECONDS / dt))
        shapes: list[tuple[np.ndarray, int]] = [(np.ones((settle, 1)), 1)]
        for r in ramp_times:
            t = np.arange(int(round(r / dt)) + settle) * dt
            shapes.append((np.minimum(t / r, 1.0)[:, None], 1))
        t = np.arange(settle) * dt
        shapes.append((np.stack([t, np.ones(settle)], axis=1), 0))
        for n in sorted({max(int(round(p / dt)), 2) for p in periods}):
            t = np.arange(settle + n)
            shapes.append((np.stack([np.sin(2 * np.pi * t / n), np.cos(2 * np.pi * t / n)], 1), n))
        length = np.array([len(c) for c, _ in shapes], dtype=np.int64)
        offset = np.concatenate([[0], np.cumsum(length)[:-1]]).astype(np.int64)
        table = np.zeros((len(designs), int(length.sum()), 6, 2, 3))
        for nd, (design, quadratic) in enumerate(designs):
            for (columns, _), start, n in zip(shapes, offset, length, strict=True):
                profile = np.zeros((1, 2, n))
                profile[0, : columns.shape[1]] = columns.T
                sig = signature_tables(design, profile, quadratic)[0]
                table[nd, start : start + n] = sig[:, :, 0]
        period = np.array([p for _, p in shapes], dtype=np.int64)
        return cls(np.ascontiguousarray(table, dtype=np.float32), offset, length, period)


@compiled(inline="always")
def _held_row(ha, p, profiles):
    """Row of the table (``profiles``: :attr:`HeldProfiles.arrays`) holding profile ``p`` at
    age ``ha``, and how many samples past it a linear profile is extrapolated."""
    offset, length, period = profiles[1], profiles[2], profiles[3]
    n = length[p]
    if ha < n:
        return offset[p] + ha, 0
    if period[p] > 0:
        return offset[p] + n - period[p] + (ha - n) % period[p], 0
    return offset[p] + n - 1, ha - n + 1


@compiled(inline="always")
def _held_column(held, nd, row, extra, a, out):
    """``a``'s two columns at a table ``row`` (extrapolated ``extra`` samples) into ``out``
    ``(2, 3)``."""
    for r in range(2):
        for m in range(3):
            w = held[nd, row, a, r, m]
            if extra > 0:
                w += extra * (w - held[nd, row - 1, a, r, m])
            out[r, m] = w


@compiled(inline="always")
def _fit(G, v, k, chol, z):
    """``v' G^-1 v`` over the first ``k`` columns, leaving out those of (near) zero energy
    (a profile's unused column); ``chol`` and ``z`` are scratch."""
    top = 0.0
    for r in range(k):
        top = max(top, G[r, r])
    if top <= 0.0:
        return 0.0
    total = 0.0
    for r in range(k):
        if G[r, r] <= COLUMN_FLOOR * top:
            for c in range(k):
                chol[r, c] = 0.0
            z[r] = 0.0
            continue
        for c in range(r + 1):
            if G[c, c] <= COLUMN_FLOOR * top:
                chol[r, c] = 0.0
                continue
            s = G[r, c]
            for m in range(c):
                s -= chol[r, m] * chol[c, m]
            if c == r:
                if s <= COLUMN_FLOOR * G[r, r]:  # collinear with earlier columns: nothing new
                    chol[r, r] = 0.0
                else:
                    chol[r, r] = np.sqrt(s)
            elif chol[c, c] > 0.0:
                chol[r, c] = s / chol[c, c]
            else:
                chol[r, c] = 0.0
        if chol[r, r] <= 0.0:
            z[r] = 0.0
            continue
        s = v[r]
        for m in range(r):
            s -= chol[r, m] * z[m]
        z[r] = s / chol[r, r]
        total += z[r] * z[r]
    return total


@compiled(allocates=True)
def second_start(
    rows,
    held,
    held_age,
    node,
    history,
    position,
    age,
    sig,
    profiles,
    state,
):
    """Start the test of each of ``rows``, which holds ``held`` at age ``held_age`` now: its
    every candidate's sums from the row's last innovations (``history``, this sample in slot
    ``position``), and the profile it holds (``_select``); ``state``: the test's
    :attr:`SecondFaultTest.state`."""
    fit, profile, va, cross = state
    n_cand, depth = age.shape[1], history.shape[1]
    col = np.zeros((2, 3))
    for i in rows:
        a, nd, now, at = held[i], node[i], held_age[i], position[i]
        for j in range(n_cand):
            fit[i, j] = 0.0
            span = age[i, j]
            for k in range(max(span, 0)):
                back = span - 1 - k
                if now - back >= 0:
                    e = history[i, (at - back) % depth]
                    _fit_held(i, j, nd, a, now - back, e, profiles, col, fit)
        profile[i] = _select(i, age, fit, -1, 0.0)
        _cross_from_history(i, nd, a, profile[i], now, history, at, age, sig, profiles, col, state)


@compiled(inline="always")
def _fit_held(i, j, nd, a, ha, e, profiles, col, fit):
    """Add one sample (``a`` at age ``ha``, innovation ``e``) to the correlations and Gram
    entries ``fit[i, j, p] = (v1, v2, g11, g12, g22)`` of ``a``'s every held profile."""
    for p in range(len(profiles[1])):
        row, extra = _held_row(ha, p, profiles)
        _held_column(profiles[0], nd, row, extra, a, col)
        w1, w2, w11, w12, w22 = 0.0, 0.0, 0.0, 0.0, 0.0
        for m in range(3):
            w1 += col[0, m] * e[m]
            w2 += col[1, m] * e[m]
            w11 += col[0, m] * col[0, m]
            w12 += col[0, m] * col[1, m]
            w22 += col[1, m] * col[1, m]
        fit[i, j, p, 0] += w1
        fit[i, j, p, 1] += w2
        fit[i, j, p, 2] += w11
        fit[i, j, p, 3] += w12
        fit[i, j, p, 4] += w22


@compiled(inline="always")
def _explained(f):
    """``v' G^-1 v`` of one held profile's entry ``f = (v1, v2, g11, g12, g22)`` (a column
    of zeros left out)."""
    v1, v2, g11, g12, g22 = f[0], f[1], f[2], f[3], f[4]
    det = g11 * g22 - g12 * g12
    if g22 > COLUMN_FLOOR * g11 and det > COLUMN_FLOOR * g11 * g22:
        return (g22 * v1 * v1 - 2.0 * g12 * v1 * v2 + g11 * v2 * v2) / det
    return v1 * v1 / g11 if g11 > 0.0 else 0.0


@compiled(inline="always")
def _select(i, age, fit, current, switch):
    """The held profile that best explains row ``i``'s oldest live candidate window: the
    best one where it beats the ``current`` one by ``switch``."""
    oldest, span = -1, 0
    for j in range(age.shape[1]):
        if age[i, j] > span:
            oldest, span = j, age[i, j]
    if oldest < 0:
        return max(current, 0)
    best, arg, now = -1.0, 0, -1.0
    for p in range(fit.shape[2]):
        lam = _explained(fit[i, oldest, p])
        if p == current:
            now = lam
        if lam > best:
            best, arg = lam, p
    return arg if current < 0 or best > now + switch else current


@compiled(inline="always")
def _cross_from_history(i, nd, a, p, now, history, at, age, sig, profiles, col, state):
    """Row ``i``'s correlations of ``a``'s profile ``p`` and its cross terms with every other
    component's profiles, every live candidate from its onset (``a`` at age ``now`` now)."""
    va, cross = state[2], state[3]
    depth = history.shape[1]
    for j in range(age.shape[1]):
        va[i, j] = 0.0
        cross[i, j] = 0.0
        span = age[i, j]
        for k in range(max(span, 0)):
            back = span - 1 - k
            if now - back >= 0:
                row, extra = _held_row(now - back, p, profiles)
                _held_column(profiles[0], nd, row, extra, a, col)
                e = history[i, (at - back) % depth]
                _accumulate(i, j, k, nd, a, col, e, sig, va, cross)


@compiled(inline="always")
def _accumulate(i, j, k, nd, a, col, e, sig, va, cross):
    """Add one sample (``a``'s held columns ``col``, the candidate at age ``k``, innovation
    ``e``) to row ``i``'s candidate ``j``: ``a``'s correlations and the cross terms with
    every other component's profiles."""
    n_comp, n_prof = sig.shape[2], sig.shape[3]
    for r in range(2):
        s = 0.0
        for m in range(3):
            s += col[r, m] * e[m]
        va[i, j, r] += s
    for b in range(n_comp):
        if b == a:
            continue
        for q in range(n_prof):
            for r in range(2):
                for c in range(2):
                    g = 0.0
                    for m in range(3):
                        g += col[r, m] * sig[nd, k, b, q, c, m]
                    cross[i, j, b, q, r, c] += g


@compiled(allocates=True)
def second_step(
    held,
    held_age,
    node,
    eps,
    acc,
    age,
    sig,
    gram,
    profiles,
    history,
    position,
    switch,
    state,
    gain,
):
    """One sample of every row holding one declared component (``held >= 0``, its age
    ``held_age``): the sums of every live candidate, the held profile (``_select``; the
    cross terms recomputed where it changes) and ``gain[i, b]`` (``Gamma_b``; 0 for the
    held component and rows holding none)."""
    fit, profile, va, cross = state
    n_rows, n_cand = age.shape
    G, v = np.zeros((4, 4)), np.zeros(4)
    chol, z = np.zeros((4, 4)), np.zeros(4)
    col = np.zeros((2, 3))
    for i in range(n_rows):
        gain[i] = 0.0
        a = held[i]
        if a < 0:
            continue
        nd, ha = node[i], held_age[i]
        held_age[i] += 1
        for j in range(n_cand):
            if age[i, j] == 1:  # restarted this sample
                fit[i, j] = 0.0
            if age[i, j] >= 1:
                _fit_held(i, j, nd, a, ha, eps[i], profiles, col, fit)
        p = _select(i, age, fit, profile[i], switch)
        if p != profile[i]:
            profile[i] = p
            _cross_from_history(
                i, nd, a, p, ha, history, position[i], age, sig, profiles, col, state
            )
        else:
            row, extra = _held_row(ha, p, profiles)
            _held_column(profiles[0], nd, row, extra, a, col)
            for j in range(n_cand):
                if age[i, j] == 1:
                    va[i, j] = 0.0
                    cross[i, j] = 0.0
                if age[i, j] >= 1:
                    _accumulate(i, j, age[i, j] - 1, nd, a, col, eps[i], sig, va, cross)
        _row_gains(i, a, nd, p, age, acc, gram, fit, va, cross, G, v, chol, z, gain)


@compiled(inline="always")
def _row_gains(i, a, nd, p, age, acc, gram, fit, va, cross, G, v, chol, z, gain):
    """``gain[i, b]``: the largest over live candidates and ``b``'s profiles of the joint
    fit's gain over ``a``'s alone (``G``, ``v``, ``chol``, ``z``: scratch)."""
    n_comp, n_prof = gain.shape[1], gram.shape[3]
    for j in range(age.shape[1]):
        span = age[i, j]  # the kernel has aged it: this sample was its age span - 1
        if span < 1:
            continue
        k = span - 1
        f = fit[i, j, p]
        v[0], v[1] = va[i, j, 0], va[i, j, 1]
        G[0, 0], G[0, 1], G[1, 0], G[1, 1] = f[2], f[3], f[3], f[4]
        alone = _fit(G, v, 2, chol, z)
        for b in range(n_comp):
            if b == a:
                continue
            for q in range(n_prof):
                for r in range(2):
                    v[2 + r] = acc[i, j, b, q, r]
                    for c in range(2):
                        G[r, 2 + c] = cross[i, j, b, q, r, c]
                        G[2 + c, r] = cross[i, j, b, q, r, c]
                G[2, 2] = gram[nd, k, b, q, 0]
                G[2, 3] = G[3, 2] = gram[nd, k, b, q, 1]
                G[3, 3] = gram[nd, k, b, q, 2]
                g = _fit(G, v, 4, chol, z) - alone
                if g > gain[i, b]:
                    gain[i, b] = g


class SecondFaultTest:
    """The test of the module docstring for the rows of a :class:`fdigym.baselines.glr.GLRBank`
    over sets: their innovations of the last window, the component each holds, and the sums
    of every candidate onset.

    Parameters
    ----------
    designs : sequence of (InnovationFilter, InnovationFilter)
        Each grid node's filter and quadratic input design (the bank's).
    signatures : ndarray
        The bank's single-component signatures ``(nodes, steps, 6, P, 2, 3)``.
    dt : float
        Sample time (seconds).
    ramp_times, periods : sequence of float
        Seconds of the ramps and periods of the sines a held fault is explained by.
    candidates : int
        The bank's candidate onsets per row.
    switch : float
        Log-likelihood (twice its log) by which another profile must explain the held fault
        better before it replaces the one held.
    """

    def __init__(
        self,
        designs: Sequence[tuple[InnovationFilter, InnovationFilter]],
        signatures: np.ndarray,
        dt: float,
        ramp_times: Sequence[float],
        periods: Sequence[float],
        candidates: int,
        switch: float,
    ):
        self.profiles = HeldProfiles.build(designs, dt, ramp_times, periods)
        self.signatures = np.ascontiguousarray(signatures)
        self.grams = np.ascontiguousarray(np.stack([grams(s) for s in self.signatures]))
        self.candidates = int(candidates)
        self.switch = float(switch)

    def start(self, n: int) -> None:
        """Start ``n`` rows, none holding a component."""
        steps, n_comp, n_prof = self.signatures.shape[1:4]
        self.held = np.full(n, -1, dtype=np.int64)
        self.held_age = np.zeros(n, dtype=np.int64)
        self.profile = np.zeros(n, dtype=np.int64)
        self.history = np.zeros((n, steps, 3))
        self.fit = np.zeros((n, self.candidates, len(self.profiles.offset), 5))
        self.va = np.zeros((n, self.candidates, 2))
        self.cross = np.zeros((n, self.candidates, n_comp, n_prof, 2, 2))
        #: The kernels' per-row sums: each held profile's fit, the profile held, and the
        #: held column's correlations and cross terms with every other component's.
        self.state = (self.fit, self.profile, self.va, self.cross)
        #: ``Gamma_b`` per row and component this sample (0 where none is held).
        self.gain = np.zeros((n, n_comp))

    def step(
        self,
        node: np.ndarray,
        innovation: np.ndarray,
        acc: np.ndarray,
        age: np.ndarray,
        position: np.ndarray,
    ) -> None:
        """One sample after the bank's kernel (its rows' grid nodes, innovations, candidate
        sums and ages): the innovations into each row's history (slot ``position``) and the
        gains of the rows that hold a component."""
        self.history[np.arange(len(position)), position] = innovation
        x = self.profiles
        second_step(
            self.held,
            self.held_age,
            node,
            innovation,
            acc,
            age,
            self.signatures,
            self.grams,
            x.arrays,
            self.history,
            position,
            self.switch,
            self.state,
            self.gain,
        )

    def hold(
        self,
        rows: np.ndarray,
        held: np.ndarray,
        node: np.ndarray,
        acc: np.ndarray,
        age: np.ndarray,
        ginv: np.ndarray,
        position: np.ndarray,
    ) -> None:
        """``rows`` have just declared ``held``: its onset is that of its largest statistic
        in the bank now (candidate sums ``acc``, ages ``age``, inverse Grams ``ginv``), its
        profile the one that explains it best (``_select``)."""
        nd, span = node[rows], age[rows]
        k = np.maximum(span - 1, 0)
        live = (span >= 1)[..., None, None]  # a dead candidate's sums are stale
        b = np.where(live, acc[rows[:, None], np.arange(self.candidates)[None], held[:, None]], 0)
        g = np.where(live, ginv[nd[:, None], k, held[:, None]], 0)  # (rows, candidates, P, 3)
        lam = g[..., 0] * b[..., 0] ** 2 + 2 * g[..., 1] * b[..., 0] * b[..., 1]
        lam += g[..., 2] * b[..., 1] ** 2
        lam[span < 1] = -np.inf
        now = k[np.arange(len(rows)), lam.max(axis=2).argmax(axis=1)]
        self.held[rows], self.held_age[rows] = held, now
        x = self.profiles
        second_start(
            rows,
            self.held,
            self.held_age,
            node,
            self.history,
            position,
            age,
            self.signatures,
            x.arrays,
            self.state,
        )
        self.held_age[rows] = now + 1
