"""The isolation SNR of an episode, from the linearized signatures: ``sqrt(min_{c' != c}
|w_c a|^2 - (w_c a . w_c')^2 / |w_c'|^2)`` over the deadline window, for the true
component ``c`` and amplitude ``a``: the distance, in noise standard deviations, between the
true hypothesis and its nearest rival's best fit (the x axis of the recall-by-SNR figure).
"""

from __future__ import annotations

import numpy as np

from fdigym.envs.ge21 import COMPONENTS
from fdigym.envs.innovations import InnovationFilter, signatures
from fdigym.faults import DEAD_VALUE, Fault

#: Fault shapes that replace a reading (stuck, dead) rather than add to it.
REPLACING = ("stuck", "dead")


def isolation_snr(
    fault: Fault, design: InnovationFilter, unit: np.ndarray, first: int, last: int, dt: float
) -> float:
    """The isolation SNR (module docstring) of ``fault`` on samples ``first..last``, whitened
    by ``design``; ``unit``: every component's signatures ``(6, samples, 3)`` of the fault's
    unit profile on those samples."""
    true = COMPONENTS.index(fault.component)
    t = np.arange(last + 1) * dt
    if fault.shape in REPLACING:
        held = DEAD_VALUE if fault.shape == "dead" else float(fault.value or 0.0)
        effect = held * (t >= fault.onset)
    else:
        effect = fault.apply(t, np.zeros(len(t)))
    w_true = signatures(design, effect)[true, first:]
    e_true = float(np.sum(w_true * w_true))
    gaps = []
    for c in range(len(COMPONENTS)):
        if c == true:
            continue
        energy = float(np.sum(unit[c] * unit[c]))
        cross = float(np.sum(w_true * unit[c]))
        gaps.append(e_true - (cross * cross / energy if energy > 0 else 0.0))
    return float(np.sqrt(max(min(gaps), 0.0)))


def episode_snr(columns: dict) -> np.ndarray:
    """The isolation SNR of each episode of a limit entry (NaN for fault-free episodes)."""
    return np.array([np.nan if x is None else x for x in columns["snr"]], dtype=float)
