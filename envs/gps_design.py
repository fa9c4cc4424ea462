"""The paper's GPS design for the GE-21 at operating point 9 (Sec. 6.1-6.2, with ERRATA E1-E5).

With ``F = [A + sigma I, 0]`` (3.3), ``J(s)`` of (6.2) and ``T`` of (6.10) (E1: ``T[0, 0] =
-0.245``), the generalized parity vector ``p = J [Dbar y - Nbar u_d]`` (6.1) is

    ``J Nbar = B_n / (s + sigma)`` (6.3),   ``J Dbar = E_d + B_d / (s + sigma)`` (6.4),

so an actuator fault gives ``p = +B_n a / (s + sigma)`` (E5), a sensor fault
``p = (E_d + B_d / (s + sigma)) s`` (6.6), and for biases the steady-state GPV lies along the
columns of ``B_n`` (actuators) and ``B_s = sigma E_d + B_d`` (sensors, E3): the six
``reference_directions``. Sensors N2 and N25 also have ``sensor_planes``
``span(E_d^i, B_d^i)`` (E4) for time-varying faults.
"""

from __future__ import annotations

import numpy as np

from fdigym.envs.ge21 import A_OP9, B_OP9, C_OP9, E_OP9

#: Filter pole of J(s) (Sec. 6.2): roughly twice the magnitude of the eigenvalues of A.
SIGMA = 5.0
#: The transformation T of (6.10), with the sign of T[0, 0] of ERRATA E1.
T = np.array([[-0.245, 1.255, -0.738], [0.914, 0.744, 2.180], [-0.167, 0.124, -3.357]])

C3 = C_OP9[2:3]
E3 = E_OP9[2:3]
#: (6.2): B_n = T [B; E_3].
B_N = T @ np.vstack([B_OP9, E3])
#: (6.2): E_d = T diag(1, 1, 0).
E_D = T @ np.diag([1.0, 1.0, 0.0])
#: (6.2): B_d = T [[-(sigma I + A), 0], [-C_3, 1]].
B_D = T @ np.block([[-(SIGMA * np.eye(2) + A_OP9), np.zeros((2, 1))], [-C3, np.ones((1, 1))]])
#: (6.9) with ERRATA E3: steady-state sensor directions.
B_S = SIGMA * E_D + B_D
#: The six steady-state reference directions (columns): WF36, STP48, A8, N2, N25, PS3.
REFERENCE_DIRECTIONS = np.hstack([B_N, B_S])
#: The planes of the N2 and N25 sensor GPVs, span(E_d^i, B_d^i) (ERRATA E4): (2, 3, 2).
SENSOR_PLANES = np.stack([np.column_stack([E_D[:, i], B_D[:, i]]) for i in (0, 1)])


def steady_state_gpv(y: np.ndarray, u_d: np.ndarray) -> np.ndarray:
    """The steady-state GPV ``(B_s y - B_n u_d) / sigma`` of constant readings (final value
    theorem on (6.1)); ``y`` and ``u_d`` have a trailing axis of 3."""
    return (np.asarray(y) @ B_S.T - np.asarray(u_d) @ B_N.T) / SIGMA
