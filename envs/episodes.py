"""Episode generators of the benchmark's seeded suites (GE-21 specific): every random choice
of an episode (operating point, deterioration, fault) is drawn from its seed, so a suite is a
fixed list of fully specified reset options.

* ``standard_options``: ops in [3, 9], shapes bias, ramp, sine and drift, stratified over the
  six components and fault-free episodes (one in seven); magnitudes log-uniform from half of
  each component's smallest detectable fault (:func:`noise_limited_magnitudes`) to 10 %.
* ``nominal_options``: fault-free engines over the whole envelope (operating points 1-9),
  new to fully aged (deterioration 0-1), under the default closed loop and noise: the
  false-alarm rate of the board.
* ``shift_options``: ops in [1, 3), deterioration 0.3-1, stuck and dead components (stuck
  sensors hold their reading, stuck actuators seize 5-15 % away from their trim), 10-20 %
  biases and fast sines; the suite runs open loop with twice the noise
  (:data:`SHIFT_ENV_KWARGS`).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np

from fdigym.envs.ge21 import ACTUATORS, COMPONENTS, linear_model_op9
from fdigym.envs.ge21_env import DEFAULT_NOISE

STANDARD_SHAPES = ("bias", "ramp", "sine", "drift")
#: Env kwargs of the ``shift`` suite: open loop, twice the default noise.
SHIFT_ENV_KWARGS = {"loop": "open", "noise": {k: 2 * v for k, v in DEFAULT_NOISE.items()}}
#: Range of the position (per-unit deviation from the trim, either sign) at which a stuck
#: actuator of ``shift`` seizes.
SHIFT_STUCK_ACTUATOR_OFFSET = (0.05, 0.15)


@lru_cache(maxsize=1)
def noise_limited_magnitudes() -> dict[str, float]:
    """Half the smallest bias per component that moves the GE-21 GPV 5 sigma in one sample
    under the default noise (from the fault-to-noise gap of the residual analysis)."""
    from fdigym.envs import gps_design
    from fdigym.residuals import (
        fault_to_noise_gap,
        fault_transfer,
        residual_covariance,
        smallest_detectable_fault,
    )

    std = np.r_[[DEFAULT_NOISE["sensor"]] * 3, [DEFAULT_NOISE["servo"]] * 3]
    gpv = gps_design.gpv_filter()
    covariance = residual_covariance(
        gpv, 0.02, std, linear_model_op9(), np.full(2, DEFAULT_NOISE["process"])
    )
    gap = fault_to_noise_gap(fault_transfer(gpv, linear_model_op9()), covariance)
    return {
        c: 0.5 * float(m)
        for c, m in zip(COMPONENTS, smallest_detectable_fault(gap, 5.0), strict=True)
    }


def standard_options(seed: int, k: int) -> dict:
    """Reset options of the ``k``-th episode of ``standard/*``, drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    op = round(float(rng.uniform(3.0, 9.0)), 4)
    if k % 7 == 6:
        return {"operating_point": op, "faults": []}
    return {"operating_point": op, "faults": [standard_fault(rng, COMPONENTS[k % 7])]}


def standard_fault(rng: np.random.Generator, component: str, onset: tuple = (2.0, 10.0)) -> dict:
    """A fault of ``standard/*`` on ``component``: a shape of :data:`STANDARD_SHAPES`, a
    magnitude log-uniform from half the component's smallest detectable fault to 10 %, an
    onset uniform in ``onset`` (seconds)."""
    shape = STANDARD_SHAPES[int(rng.integers(len(STANDARD_SHAPES)))]
    low = noise_limited_magnitudes()[component]
    size = float(np.exp(rng.uniform(np.log(low), np.log(0.10))))
    magnitude = round(float(rng.choice([-1.0, 1.0])) * size, 6)
    fault: dict[str, Any] = {
        "component": component,
        "shape": shape,
        "onset": round(float(rng.uniform(*onset)), 2),
    }
    if shape in ("bias", "ramp", "sine"):
        fault["magnitude"] = magnitude
    if shape == "ramp":
        fault["ramp_time"] = round(float(rng.uniform(0.5, 5.0)), 2)
    elif shape == "sine":
        fault["period"] = round(float(rng.uniform(1.0, 5.0)), 2)
    elif shape == "drift":
        fault["rate"] = round(magnitude / float(rng.uniform(5.0, 15.0)), 8)
    return fault


def nominal_options(seed: int, k: int) -> dict:
    """Reset options of the ``k``-th episode of ``nominal``, drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    return {
        "operating_point": round(float(rng.uniform(1.0, 9.0)), 4),
        "deterioration": round(float(rng.uniform(0.0, 1.0)), 3),
        "faults": [],
    }


def shift_options(seed: int, k: int) -> dict:
    """Reset options of the ``k``-th episode of ``shift``, drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    options: dict[str, Any] = {
        "operating_point": round(float(rng.uniform(1.0, 2.999)), 4),
        "deterioration": round(float(rng.uniform(0.3, 1.0)), 3),
    }
    if k % 7 == 6:
        return {**options, "faults": []}
    return {**options, "faults": [shift_fault(rng, COMPONENTS[k % 7])]}


def shift_fault(rng: np.random.Generator, component: str, onset: tuple = (2.0, 10.0)) -> dict:
    """A fault of ``shift`` on ``component``: stuck, dead, a 10-20 % bias or a fast sine, with an
    onset uniform in ``onset`` (seconds)."""
    onset = round(float(rng.uniform(*onset)), 2)
    kind = int(rng.integers(4))
    if kind == 0:
        fault = {"component": component, "shape": "stuck", "onset": onset}
        if component in ACTUATORS:
            # Held where it was, an actuator would keep its (constant, open-loop) command:
            # a fault without any observable effect. It seizes away from its trim instead.
            held = rng.choice([-1, 1]) * rng.uniform(*SHIFT_STUCK_ACTUATOR_OFFSET)
            fault["value"] = round(float(held), 6)
    elif kind == 1:
        fault = {"component": component, "shape": "dead", "onset": onset}
    elif kind == 2:
        fault = {
            "component": component,
            "shape": "bias",
            "onset": onset,
            "magnitude": round(float(rng.choice([-1, 1]) * rng.uniform(0.10, 0.20)), 6),
        }
    else:
        fault = {
            "component": component,
            "shape": "sine",
            "onset": onset,
            "magnitude": round(float(rng.uniform(0.05, 0.15)), 6),
            "period": round(float(rng.uniform(0.3, 0.9)), 2),
        }
    return fault
