"""Doubly coprime factorization of a state-space plant (paper Sec. 2.3, (2.11)-(2.12)).

For a stabilizable, detectable ``P = C (sI - A)^-1 B + E`` and gains ``K`` (``A - B K``
stable) and ``F`` (``A - F C`` stable), Nett, Jacobson and Balas (1984) give

    ``[[Y, X], [-Nbar, Dbar]] = [[I, 0], [-E, I]] + [[K], [-C]] (sI - A + F C)^-1 [B - F E, F]``
    ``[[D, -Xbar], [N, Ybar]] = [[I, 0], [E, I]] + [[-K], [C - E K]] (sI - A + B K)^-1 [B, F]``

so that ``P = N D^-1 = Dbar^-1 Nbar`` and the generalized Bezout identity (2.8)
``[[Y, X], [-Nbar, Dbar]] [[D, -Xbar], [N, Ybar]] = I`` holds. (The transcription prints the
lower-left block of (2.12) as ``-N``; the identity needs ``+N``, checked by
:func:`bezout_residual`.) python-control 0.10 has no coprime-factor routine, so the factors are
built here from their realizations.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import control
import numpy as np


def _check_stable(M: np.ndarray, what: str) -> None:
    eig = np.linalg.eigvals(M)
    if np.any(eig.real >= 0.0):
        raise ValueError(f"{what} is not stable: eigenvalues {np.round(eig, 6).tolist()}")


@dataclass(frozen=True)
class CoprimeFactors:
    """The eight stable factors of a plant, as continuous-time python-control systems.

    ``D, N`` (right factors), ``Dbar, Nbar`` (left factors) and the Bezout partners
    ``X, Y, Xbar, Ybar``, with the gains ``K`` and ``F`` that built them.
    """

    D: control.StateSpace
    N: control.StateSpace
    X: control.StateSpace
    Y: control.StateSpace
    Dbar: control.StateSpace
    Nbar: control.StateSpace
    Xbar: control.StateSpace
    Ybar: control.StateSpace
    K: np.ndarray
    F: np.ndarray


def doubly_coprime_factors(
    plant: control.StateSpace,
    K: np.ndarray | None = None,
    F: np.ndarray | None = None,
    *,
    state_feedback_poles: np.ndarray | None = None,
    observer_poles: np.ndarray | None = None,
) -> CoprimeFactors:
    """Doubly coprime factorization (2.11)-(2.12) of a continuous-time ``plant``.

    Parameters
    ----------
    plant : control.StateSpace
        ``(A, B, C, E)``, stabilizable and detectable.
    K, F : ndarray, optional
        State-feedback gain (m x n) and observer gain (n x p). Either gives the gain, or
        the matching ``*_poles`` argument places it with :func:`control.place` (distinct
        poles). With neither, the plant must be stable and the gain is zero.

    Raises
    ------
    ValueError
        If the plant is discrete-time, a gain has the wrong shape, or ``A - B K`` or
        ``A - F C`` is not stable.
    """
    if not control.isctime(plant, strict=False) or plant.dt not in (0, None):
        raise ValueError(f"plant must be continuous-time, got dt={plant.dt!r}")
    A, B, C, E = (np.asarray(M, dtype=float) for M in (plant.A, plant.B, plant.C, plant.D))
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    K = _gain(K, state_feedback_poles, lambda poles: control.place(A, B, poles), (m, n), "K")
    F = _gain(F, observer_poles, lambda poles: control.place(A.T, C.T, poles).T, (n, p), "F")
    Ao, Ac = A - F @ C, A - B @ K
    _check_stable(Ao, "A - F C")
    _check_stable(Ac, "A - B K")
    Bo = B - F @ E
    Cc = C - E @ K
    return CoprimeFactors(
        Y=control.ss(Ao, Bo, K, np.eye(m)),
        X=control.ss(Ao, F, K, np.zeros((m, p))),
        Nbar=control.ss(Ao, Bo, C, E),
        Dbar=control.ss(Ao, -F, C, np.eye(p)),
        D=control.ss(Ac, B, -K, np.eye(m)),
        Xbar=control.ss(Ac, F, K, np.zeros((m, p))),
        N=control.ss(Ac, B, Cc, E),
        Ybar=control.ss(Ac, F, Cc, np.eye(p)),
        K=K,
        F=F,
    )


def _gain(
    gain: np.ndarray | None,
    poles: np.ndarray | None,
    place: Callable[[np.ndarray], np.ndarray],
    shape: tuple[int, int],
    name: str,
) -> np.ndarray:
    """A given gain, or one placing ``poles``, or zero; checked against its shape."""
    if gain is None:
        gain = place(poles) if poles is not None else np.zeros(shape)
    gain = np.asarray(gain, dtype=float)
    if gain.shape != shape:
        raise ValueError(f"{name} has shape {gain.shape}, expected {shape}")
    return gain


def frequency_response(sys: control.StateSpace, s: complex) -> np.ndarray:
    """The transfer matrix ``C (sI - A)^-1 B + D`` of ``sys`` at one complex ``s``."""
    A = np.asarray(sys.A)
    if A.shape[0] == 0:
        return np.asarray(sys.D, dtype=complex)
    return np.asarray(sys.C) @ np.linalg.solve(s * np.eye(A.shape[0]) - A, np.asarray(sys.B)) + (
        np.asarray(sys.D)
    )


def bezout_residual(factors: CoprimeFactors, omegas: np.ndarray | None = None) -> float:
    """Largest deviation of the generalized Bezout identity (2.8) from ``I`` over ``j omegas``.

    Also checks ``Dbar N - Nbar D = 0`` (2.7), which (2.8) contains.
    """
    omegas = np.logspace(-3, 3, 61) if omegas is None else np.asarray(omegas, dtype=float)
    worst = 0.0
    for w in omegas:
        s = 1j * w
        left = np.block(
            [
                [frequency_response(factors.Y, s), frequency_response(factors.X, s)],
                [-frequency_response(factors.Nbar, s), frequency_response(factors.Dbar, s)],
            ]
        )
        right = np.block(
            [
                [frequency_response(factors.D, s), -frequency_response(factors.Xbar, s)],
                [frequency_response(factors.N, s), frequency_response(factors.Ybar, s)],
            ]
        )
        worst = max(worst, float(np.abs(left @ right - np.eye(left.shape[0])).max()))
    return worst
