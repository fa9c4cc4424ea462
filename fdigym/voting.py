"""The voting logic of Sec. 5.4.1: from which parity relations are violated to which component
failed, for any structure (signature) matrix of relations against components.

"All the components involved in parity relations that hold are declared to be unfailed, while
the component common to all violated parity relations is readily identified as failed."
"""

from __future__ import annotations

from itertools import combinations

import numpy as np


def decode(structure: np.ndarray, violated: np.ndarray) -> np.ndarray:
    """Components the voting logic names failed, for one or many violation patterns.

    Every component involved in a relation that holds is unfailed; the rest are named failed
    when, failed together, they would violate exactly the violated relations.

    Parameters
    ----------
    structure : ndarray of bool (n_relations, n_components)
        ``structure[i, c]``: relation ``i`` involves component ``c``.
    violated : ndarray of bool (..., n_relations)

    Returns
    -------
    ndarray of bool (..., n_components); all False when nothing is violated or the pattern
    is inconsistent with any set of failures (e.g. a transient).
    """
    S = np.asarray(structure, dtype=bool)
    v = np.asarray(violated, dtype=bool)
    candidates = ~((~v)[..., :, None] & S).any(axis=-2)
    explained = (candidates[..., None, :] & S).any(axis=-1)
    consistent = (explained == v).all(axis=-1) & v.any(axis=-1)
    return candidates & consistent[..., None]


def nameable_faults(structure: np.ndarray, max_faults: int = 2) -> dict[tuple[int, ...], tuple]:
    """Sets of up to ``max_faults`` failed components whose pattern the logic names uniquely.

    A set of components violates every relation involving any of them. It is nameable when no
    other set of that size or smaller gives the same pattern. Returns ``{components: pattern}``.
    """
    S = np.asarray(structure, dtype=bool)
    patterns: dict[tuple, list[tuple[int, ...]]] = {}
    for k in range(1, max_faults + 1):
        for combo in combinations(range(S.shape[1]), k):
            pattern = tuple(S[:, list(combo)].any(axis=1).tolist())
            patterns.setdefault(pattern, []).append(combo)
    return {combos[0]: p for p, combos in patterns.items() if len(combos) == 1}
