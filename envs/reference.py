"""The start-up health reference of the readings: what every isolator that reads deviations
from trim learns over the first samples of an episode, and how long it listens."""

from __future__ import annotations

import numpy as np

#: Start-up reference (s) of the streams and isolators that learn one: suites keep fault
#: onsets at 1 s or later.
REFERENCE_TIME = 0.8


class StartupReference:
    """Each row's trim readings, learned over the first ``steps`` samples of its episode (a
    health reference: an aged engine's trim differs from a new one's; suites keep onsets at
    1 s or later, so these samples are fault free) and frozen afterwards, so that no fault is
    absorbed. Only the readings whose trim is unknown are learned (:meth:`unknown_trims`).
    """

    def __init__(self, n: int, steps: int, referenced: np.ndarray):
        self.steps = int(steps)
        self.mask = np.asarray(referenced, dtype=float)
        self.count = np.zeros(n, dtype=np.int64)
        self.total = np.zeros((n, len(self.mask)))

    @staticmethod
    def steps_for(reference_time: float | None, dt: float) -> int:
        """Samples of a reference of ``reference_time`` seconds (0 for ``None``)."""
        if reference_time is None:
            return 0
        if not 0.0 < reference_time < 1.0:
            raise ValueError(
                f"reference_time={reference_time!r} must be in (0, 1) s (suites keep onsets "
                "at 1 s or later) or None"
            )
        return max(int(round(reference_time / dt)), 1)

    @staticmethod
    def unknown_trims(loop: str) -> np.ndarray:
        """Which readings ``[y; u_d]`` have an unknown trim: in closed loop the regulator
        integrates all three sensed outputs, so their trim is zero and the actuators'
        positions are learned; in open loop the inputs are the trim and the outputs' offsets
        are learned."""
        closed = loop == "closed"
        return np.array([not closed] * 3 + [closed] * 3, dtype=bool)

    def update(
        self, v: np.ndarray, restart: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Take this sample's readings ``v (n, 6)``; ``restart`` rows begin a new episode.
        Returns the deviations from the reference, which rows are still learning it, and
        which rows start their filters now (the first sample after the reference)."""
        if restart.any():
            self.count[restart] = 0
            self.total[restart] = 0.0
        learning = self.count < self.steps
        self.total[learning] += v[learning] * self.mask
        starting = self.count == self.steps
        self.count += 1
        return v - self.reference, learning, starting

    @property
    def reference(self) -> np.ndarray:
        """Each row's reference ``(n, d)`` (partial while it is being learned; 0 for readings
        that are not learned)."""
        return self.total / max(self.steps, 1)
