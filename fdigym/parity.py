"""Geometry of the generalized parity space: angles between a parity vector and reference lines
and planes (the isolation logic of Sec. 5.4.2 and 6.2 of the paper).

Angles are between *lines*, not rays (a bias of either sign isolates the same way), so they lie
in ``[0, pi/2]``: ``arccos(|<p, r>| / (|p| |r|))`` (docs/ERRATA.md E6).
"""

from __future__ import annotations

import numpy as np


class ReferenceLines:
    """Reference lines (columns of ``directions (n, k)``), normalized once, for many angles."""

    def __init__(self, directions: np.ndarray):
        directions = np.asarray(directions, dtype=float)
        self.unit = directions / np.linalg.norm(directions, axis=0)

    def angles(self, p: np.ndarray) -> np.ndarray:
        """Angles in radians ``(..., k)`` between parity vectors ``p (..., n)`` and the lines
        (a zero vector gives pi/2)."""
        norm = np.sqrt(np.sum(p * p, axis=-1, keepdims=True))
        cosine = np.abs(p @ self.unit) / np.where(norm > 0.0, norm, np.inf)
        return np.arccos(np.minimum(cosine, 1.0))


class ReferencePlanes:
    """Planes through the origin (two spanning columns each, ``planes (k, n, 2)``), with their
    orthonormal bases computed once."""

    def __init__(self, planes: np.ndarray):
        bases = np.linalg.qr(np.asarray(planes, dtype=float))[0]  # (k, n, 2)
        self.basis = np.concatenate(list(bases), axis=1)  # (n, 2k): plane i -> cols 2i, 2i+1

    def angles(self, p: np.ndarray) -> np.ndarray:
        """Angles in radians ``(..., k)``: ``arccos(|P p| / |p|)`` with ``P`` the orthogonal
        projector on each plane."""
        coords = p @ self.basis
        squares = coords * coords
        inside = np.sqrt(squares[..., 0::2] + squares[..., 1::2])
        norm = np.sqrt(np.sum(p * p, axis=-1, keepdims=True))
        return np.arccos(np.minimum(inside / np.where(norm > 0.0, norm, np.inf), 1.0))


def line_angles(p: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Angles in radians between parity vectors and reference lines.

    Parameters
    ----------
    p : ndarray (..., n)
        Parity vectors (a zero vector gives angles of pi/2).
    directions : ndarray (n, k)
        One reference direction per column.

    Returns
    -------
    ndarray (..., k)
    """
    return ReferenceLines(directions).angles(p)


def plane_angles(p: np.ndarray, planes: np.ndarray) -> np.ndarray:
    """Angles in radians between parity vectors and planes through the origin.

    Parameters
    ----------
    p : ndarray (..., n)
    planes : ndarray (k, n, 2)
        Two spanning vectors per plane (columns); they need not be orthonormal.

    Returns
    -------
    ndarray (..., k): ``arccos(|P p| / |p|)`` with ``P`` the orthogonal projector on each plane.
    """
    return ReferencePlanes(planes).angles(p)
