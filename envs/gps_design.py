"""The paper's GPS design for the GE-21 at operating point 9 (Sec. 6.1-6.2, with
docs/ERRATA.md E1-E5).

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

import control
import numpy as np
import scipy.linalg

from fdigym.envs.ge21 import A_OP9, B_OP9, C_OP9, E_OP9, linear_model_op9
from fdigym.factorization import CoprimeFactors, doubly_coprime_factors
from fdigym.parity import ReferenceLines, ReferencePlanes
from fdigym.residuals import (
    decoupled_actuator_relations,
    parity_vector_filter,
    single_sensor_relation,
)

#: Filter pole of J(s) (Sec. 6.2): roughly twice the magnitude of the eigenvalues of A.
SIGMA = 5.0
#: The transformation T of (6.10), with the sign of T[0, 0] of docs/ERRATA.md E1.
T = np.array([[-0.245, 1.255, -0.738], [0.914, 0.744, 2.180], [-0.167, 0.124, -3.357]])

C3 = C_OP9[2:3]
E3 = E_OP9[2:3]
#: (6.2): B_n = T [B; E_3].
B_N = T @ np.vstack([B_OP9, E3])
#: (6.2): E_d = T diag(1, 1, 0).
E_D = T @ np.diag([1.0, 1.0, 0.0])
#: (6.2): B_d = T [[-(sigma I + A), 0], [-C_3, 1]].
B_D = T @ np.block([[-(SIGMA * np.eye(2) + A_OP9), np.zeros((2, 1))], [-C3, np.ones((1, 1))]])
#: (6.9) with docs/ERRATA.md E3: steady-state sensor directions.
B_S = SIGMA * E_D + B_D
#: The six steady-state reference directions (columns): WF36, STP48, A8, N2, N25, PS3.
REFERENCE_DIRECTIONS = np.hstack([B_N, B_S])
#: The planes of the N2 and N25 sensor GPVs, span(E_d^i, B_d^i) (docs/ERRATA.md E4): (2, 3, 2).
SENSOR_PLANES = np.stack([np.column_stack([E_D[:, i], B_D[:, i]]) for i in (0, 1)])
#: The reference lines and sensor planes, prepared once for the per-sample angle computations.
REFERENCE_LINES = ReferenceLines(REFERENCE_DIRECTIONS)
SENSOR_PLANE_SET = ReferencePlanes(SENSOR_PLANES)


def steady_state_gpv(y: np.ndarray, u_d: np.ndarray) -> np.ndarray:
    """The steady-state GPV ``(B_s y - B_n u_d) / sigma`` of constant readings (final value
    theorem on (6.1)); ``y`` and ``u_d`` have a trailing axis of 3."""
    return (np.asarray(y) @ B_S.T - np.asarray(u_d) @ B_N.T) / SIGMA


def ge21_factors() -> CoprimeFactors:
    """Doubly coprime factors of Table 3.2 with ``F = [A + sigma I, 0]`` (3.3) and ``K = 0``
    (``A`` is stable), so that ``Nbar = CB/(s + sigma) + E`` (3.4) and ``Dbar`` is (3.5)."""
    F = np.hstack([A_OP9 + SIGMA * np.eye(2), np.zeros((2, 1))])
    return doubly_coprime_factors(linear_model_op9(), K=np.zeros((3, 2)), F=F)


def weighting_J() -> control.StateSpace:
    """``J(s) = T [[I_2, 0], [-C_3/(s + sigma), 1/(s + sigma)]]`` of (6.2), docs/ERRATA.md E2."""
    return control.ss(
        [[-SIGMA]], np.hstack([-C3, np.ones((1, 1))]), T[:, 2:3], T @ np.diag([1.0, 1.0, 0.0])
    )


def gpv_filter() -> control.StateSpace:
    """The GE-21 GPV generator (6.1): inputs ``[y; u_d]`` (6), outputs ``p`` (3), 3 states."""
    return parity_vector_filter(ge21_factors(), weighting_J())


def hermite_sensor_filter() -> control.StateSpace:
    """Sensor parity vector in lower-triangular (Hermite) form, Sec. 5.4.1.1 for the GE-21.

    ``T^-1 J Dbar = [[(sI - A)/(s + sigma), 0], [-C_3/(s + sigma), 1/(s + sigma)]]``; the
    unimodular ``U = [[(s - a22)/(s + sigma), a12/(s + sigma), 0], [0, 1, 0], [0, 0, 1]]``
    (a unit because ``a22 < 0``) zeroes its (1, 2) entry, so ``p_v = U T^-1 p`` has
    ``p_v1`` depending on N2 only, ``p_v2`` on N2 and N25, ``p_v3`` on all three sensors.
    """
    a12, a22 = A_OP9[0, 1], A_OP9[1, 1]
    U = control.ss([[-SIGMA]], [[-(SIGMA + a22), a12, 0.0]], [[1.0], [0.0], [0.0]], np.eye(3))
    gpv = gpv_filter()
    untransformed = control.ss(gpv.A, gpv.B, np.linalg.solve(T, gpv.C), np.linalg.solve(T, gpv.D))
    return control.series(untransformed, U)


def diagonal_actuator_filter() -> control.StateSpace:
    """Actuator parity vector with ``J Nbar`` diagonal (5.17), Sec. 5.4.1.2: ``B_n^-1 p``."""
    return decoupled_actuator_relations(gpv_filter(), B_N)


#: Observer poles of the single-sensor relations (5.8): near sigma, distinct for ``place``.
SENSOR_RELATION_POLES = (-5.0, -6.0)


def voting_relations() -> control.StateSpace:
    """The six parity relations of the voting scheme of Sec. 5.4.1 for the GE-21.

    Outputs ``[pbar_1, pbar_2, pbar_3, ptilde_1, ptilde_2, ptilde_3]``: ``pbar_j`` (5.8)
    involves sensor ``j`` and every actuator; ``ptilde_j`` (5.10, in the diagonal form of
    5.4.1.2) involves actuator ``j`` and every sensor. Inputs ``[y; u_d]``.
    """
    plant = linear_model_op9()
    relations = [single_sensor_relation(plant, j, SENSOR_RELATION_POLES) for j in range(3)]
    relations.append(diagonal_actuator_filter())
    return _stack_outputs(relations)


def _stack_outputs(systems: list[control.StateSpace]) -> control.StateSpace:
    """Systems with the same inputs, side by side: outputs stacked, states block-diagonal."""
    A = scipy.linalg.block_diag(*[np.asarray(s.A) for s in systems])
    B = np.vstack([np.asarray(s.B) for s in systems])
    C = scipy.linalg.block_diag(*[np.asarray(s.C) for s in systems])
    D = np.vstack([np.asarray(s.D) for s in systems])
    return control.ss(A, B, C, D)


#: Which voting relation (rows) involves which component (columns WF36 STP48 A8 N2 N25 PS3).
VOTING_STRUCTURE = np.array(
    [
        [1, 1, 1, 1, 0, 0],
        [1, 1, 1, 0, 1, 0],
        [1, 1, 1, 0, 0, 1],
        [1, 0, 0, 1, 1, 1],
        [0, 1, 0, 1, 1, 1],
        [0, 0, 1, 1, 1, 1],
    ],
    dtype=bool,
)
