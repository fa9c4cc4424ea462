"""Episode generators of the multi-fault suites (GE-21 specific): sets of faults drawn from a
seed, every kind in one suite, so that an isolator that always names two is punished.

Episode ``k`` is, by ``k % 10``: fault free (0), a single fault (1, 2), a pair of actuators
(3, 4), a pair of sensors (5, 6) or an actuator with a sensor (7, 8, 9). A pair starts
together (a common cause) or staggered, the second fault 1-10 s after the first (a second
failure while the first is being handled), one or the other with equal chance. Onsets leave
the deadline of :data:`fdigym.metrics.DEFAULT_DEADLINE_S` inside the 20 s episode: a single
fault starts in 2-15 s, a pair's first fault in 2-5 s.

* :func:`multi_options`: the faults of ``standard/*`` (bias, ramp, sine, drift; magnitudes
  from half the smallest detectable fault to 10 %) under the ``standard`` conditions;
* :func:`multi_shift_options`: the faults of ``shift`` (stuck, dead, 10-20 % biases, fast
  sines) and its engines (ops in [1, 3), deterioration 0.3-1; the suite runs open loop with
  twice the noise);
* :func:`multi_paper_options`: the double failures the voting relations of Sec. 5.4.1 name
  (pairs of actuators, pairs of sensors: "with p2 holding and the other five violated, the
  sensors of y1 and y3 have both failed"), -5 % and -10 % ramps at OP9, with singles and a
  fault-free episode.
"""

from __future__ import annotations

from collections.abc import Callable
from itertools import combinations, product
from typing import Any

import numpy as np

from fdigym.envs.episodes import shift_fault, standard_fault
from fdigym.envs.ge21 import ACTUATORS, COMPONENTS, SENSORS
from fdigym.metrics import SetKind

#: The pairs of each kind.
PAIRS: dict[SetKind, list[tuple[str, str]]] = {
    SetKind.ACTUATOR_PAIR: list(combinations(ACTUATORS, 2)),
    SetKind.SENSOR_PAIR: list(combinations(SENSORS, 2)),
    SetKind.MIXED_PAIR: list(product(ACTUATORS, SENSORS)),
}
#: The kind of episode ``k`` by ``k % 10``.
KIND_CYCLE = (SetKind.NONE, *[SetKind.SINGLE] * 2, *[SetKind.ACTUATOR_PAIR] * 2)
KIND_CYCLE += (*[SetKind.SENSOR_PAIR] * 2, *[SetKind.MIXED_PAIR] * 3)
#: Onset ranges (seconds): of a single fault, of a pair's first fault, and the stagger.
SINGLE_ONSET, FIRST_ONSET, STAGGER = (2.0, 15.0), (2.0, 5.0), (1.0, 10.0)


def _faults(rng: np.random.Generator, k: int, draw: Callable[..., dict]) -> list[dict[str, Any]]:
    """The faults of episode ``k`` (kind by :data:`KIND_CYCLE`), each drawn by ``draw``."""
    kind = KIND_CYCLE[k % len(KIND_CYCLE)]
    if kind is SetKind.NONE:
        return []
    if kind is SetKind.SINGLE:
        index = 2 * (k // len(KIND_CYCLE)) + k % len(KIND_CYCLE) - 1  # both singles differ
        return [draw(rng, COMPONENTS[index % len(COMPONENTS)], SINGLE_ONSET)]
    pairs = PAIRS[kind]
    pair = pairs[int(rng.integers(len(pairs)))]
    order = pair if rng.random() < 0.5 else pair[::-1]
    first = draw(rng, order[0], FIRST_ONSET)
    simultaneous = rng.random() < 0.5
    lag = 0.0 if simultaneous else round(float(rng.uniform(*STAGGER)), 2)
    second = draw(rng, order[1], FIRST_ONSET)
    second["onset"] = round(first["onset"] + lag, 2)
    return [first, second]


def multi_options(seed: int, k: int) -> dict:
    """Reset options of the ``k``-th episode of ``multi/train``, ``multi/dev`` and
    ``multi/test``, drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    op = round(float(rng.uniform(3.0, 9.0)), 4)
    return {"operating_point": op, "faults": _faults(rng, k, standard_fault)}


def multi_shift_options(seed: int, k: int) -> dict:
    """Reset options of the ``k``-th episode of ``multi/shift``, drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    options: dict[str, Any] = {
        "operating_point": round(float(rng.uniform(1.0, 2.999)), 4),
        "deterioration": round(float(rng.uniform(0.3, 1.0)), 3),
    }
    return {**options, "faults": _faults(rng, k, shift_fault)}


def _ramp(component: str, magnitude: float, onset: float) -> dict:
    return {
        "component": component,
        "shape": "ramp",
        "magnitude": magnitude,
        "onset": onset,
        "ramp_time": 1.0,
    }


def multi_paper_options() -> list[dict]:
    """Reset options of ``multi/paper``: every pair the voting relations name (three actuator
    pairs, three sensor pairs) at -5 % and -10 % from 1 s; the paper's y1 + y3 case (N2, PS3)
    staggered, PS3 2 s after N2; each single fault at -5 %; a fault-free engine."""
    episodes = []
    for kind in (SetKind.ACTUATOR_PAIR, SetKind.SENSOR_PAIR):
        for a, b in PAIRS[kind]:
            for m in (-0.05, -0.10):
                episodes.append([_ramp(a, m, 1.0), _ramp(b, m, 1.0)])
    for m in (-0.05, -0.10):
        episodes.append([_ramp("N2", m, 1.0), _ramp("PS3", m, 3.0)])
    episodes += [[_ramp(c, -0.05, 1.0)] for c in COMPONENTS]
    episodes.append([])
    return [{"operating_point": 9.0, "faults": faults} for faults in episodes]
