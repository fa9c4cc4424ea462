"""The observation spaces of the GE-21 env, per observation mode: float32 boxes with finite
bounds (the signal range of the readings, the GPV filter's gain, the innovation features'
clip)."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from fdigym.envs import gps_design
from fdigym.envs.ge21 import OP_MAX, OP_MIN, SIGNAL_RANGE
from fdigym.envs.innovation_features import INNOVATION_FEATURES

#: Finite bound of the ``innovations`` observation entries (z-scores, clipped to it).
INNOVATION_BOUND = 1e6


def _gpv_bounds() -> np.ndarray:
    """Finite bounds of ``|p_i|`` for readings in the signal range: the L1 gain of the GPV
    filter (the feedthrough plus ``1/sigma`` times the filter's input matrix), with margin."""
    feedthrough = np.abs(gps_design.E_D).sum(axis=1)
    filtered = np.abs(gps_design.B_D).sum(axis=1) + np.abs(gps_design.B_N).sum(axis=1)
    return (
        1.05
        * max(abs(SIGNAL_RANGE[0]), abs(SIGNAL_RANGE[1]))
        * (feedthrough + filtered / gps_design.SIGMA)
    )


def observation_space(obs_mode: str, observe_operating_point: bool = False) -> spaces.Box:
    """The single-engine observation space of an obs mode (float32, finite bounds), with the
    operating point as a last entry when ``observe_operating_point``."""
    if obs_mode == "innovations":
        low = np.r_[np.full(INNOVATION_FEATURES - 1, -INNOVATION_BOUND), OP_MIN]
        high = np.r_[np.full(INNOVATION_FEATURES - 1, INNOVATION_BOUND), OP_MAX]
        if observe_operating_point:
            low, high = np.r_[low, OP_MIN], np.r_[high, OP_MAX]
        return spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
    raw_low, raw_high = np.full(6, SIGNAL_RANGE[0]), np.full(6, SIGNAL_RANGE[1])
    p = _gpv_bounds()
    gpv_low = np.r_[-p, 0.0, np.zeros(8)]
    gpv_high = np.r_[p, np.linalg.norm(p), np.full(8, np.pi / 2)]
    low, high = {
        "raw": (raw_low, raw_high),
        "gpv": (gpv_low, gpv_high),
        "both": (np.r_[raw_low, gpv_low], np.r_[raw_high, gpv_high]),
    }[obs_mode]
    if observe_operating_point:
        low, high = np.r_[low, OP_MIN], np.r_[high, OP_MAX]
    return spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
