"""Geometry of the generalized parity space: angles between a parity vector and reference lines
and planes (the isolation logic of Sec. 5.4.2 and 6.2 of the paper).

Angles are between *lines*, not rays (a bias of either sign isolates the same way), so they lie
in ``[0, pi/2]``: ``arccos(|<p, r>| / (|p| |r|))`` (ERRATA E6).
"""

from __future__ import annotations

import numpy as np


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
    unit = directions / np.linalg.norm(directions, axis=0)
    norm = np.linalg.norm(p, axis=-1, keepdims=True)
    cosine = np.abs(p @ unit) / np.where(norm > 0.0, norm, np.inf)
    return np.arccos(np.clip(cosine, 0.0, 1.0))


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
    bases = np.linalg.qr(planes)[0]  # (k, n, 2) orthonormal columns
    coords = np.einsum("kni,...n->...ki", bases, p)
    norm = np.linalg.norm(p, axis=-1, keepdims=True)
    cosine = np.linalg.norm(coords, axis=-1) / np.where(norm > 0.0, norm, np.inf)
    return np.arccos(np.clip(cosine, 0.0, 1.0))
