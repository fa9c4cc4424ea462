"""The closed-loop FADEC-like regulator: a linear-quadratic servo with integral action on all
three sensed outputs, designed with python-control on the OP9 model of Table 3.2.

It holds the engine at the trim of its operating point by reading the (possibly faulty)
sensors, so a sensor fault moves the actuators, as in a real full-authority controller:

    xi[k+1] = xi[k] - dt * y[k]
    u_d[k]  = -K_x y_12[k] - K_i xi[k]        (y_12 = [N2, N25] measure the states directly)

``[K_x, K_i] = lqr([[A, 0], [-C, 0]], [[B], [-E]], Q, R)`` (continuous time; at the env's
sample times of at most 50 ms the discrete implementation keeps the closed loop stable).
"""

from __future__ import annotations

from functools import lru_cache

import control
import numpy as np

from fdigym.envs.ge21 import A_OP9, B_OP9, C_OP9, E_OP9, SIGNAL_RANGE

#: LQR weights: states (N2, N25), integrators of (N2, N25, PS3), actuators.
STATE_WEIGHT = (1.0, 1.0)
INTEGRAL_WEIGHT = (4.0, 4.0, 4.0)
INPUT_WEIGHT = (1.0, 1.0, 1.0)


@lru_cache(maxsize=1)
def regulator_gains() -> tuple[np.ndarray, np.ndarray]:
    """``(K_x (3, 2), K_i (3, 3))`` of the LQ servo on the OP9 model."""
    A_aug = np.block([[A_OP9, np.zeros((2, 3))], [-C_OP9, np.zeros((3, 3))]])
    B_aug = np.vstack([B_OP9, -E_OP9])
    Q = np.diag([*STATE_WEIGHT, *INTEGRAL_WEIGHT])
    K, _, _ = control.lqr(A_aug, B_aug, Q, np.diag(INPUT_WEIGHT))
    return np.asarray(K[:, :2]), np.asarray(K[:, 2:])


class Regulator:
    """The regulator of a batch of engines (leading axis: engine)."""

    def __init__(self, n_engines: int, dt: float):
        Kx, Ki = regulator_gains()
        self._Kx_T, self._Ki_T = Kx.T.copy(), Ki.T.copy()
        self.dt = float(dt)
        self.xi = np.zeros((int(n_engines), 3))

    def reset(self, rows: np.ndarray | slice = slice(None)) -> None:
        """Zero the integrators of ``rows`` (engines at trim)."""
        self.xi[rows] = 0.0

    def command(self, y: np.ndarray) -> np.ndarray:
        """Actuator commands ``u_d (n, 3)`` for sensor readings ``y (n, 3)``; then integrate."""
        u_d = np.clip(-(y[:, :2] @ self._Kx_T) - self.xi @ self._Ki_T, *SIGNAL_RANGE)
        self.xi -= self.dt * y
        return u_d
