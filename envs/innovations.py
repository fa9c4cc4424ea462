"""Kalman innovations of the linearized engine: the surrogate linearized at the trim of an
operating point, age and loop, the steady-state Kalman filter of that model as an LTI system
of the readings, its whitened fault signatures, and a grid of such designs over the envelope
(gain scheduling on the power setting).

Used by the limits (which know the engine's age) and by the scheduled model-based
isolators (which know only the power setting, and design for a new engine).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import control
import numpy as np
import scipy.linalg

from fdigym._jit import compiled
from fdigym.envs.config import EnvConfig
from fdigym.envs.ge21 import (
    COMPONENTS,
    NONLINEAR_INPUT_LIMIT,
    OP_MAX,
    OP_MIN,
    SurrogateParameters,
    closed_loop_trim,
    outputs,
    saturate,
    steady_state,
)

#: Noise floors (per unit): keep the filter well posed for noise-free configurations.
SENSOR_FLOOR, PROCESS_FLOOR = 1e-4, 1e-4
#: Spacing of the scheduled designs' operating points (a node falls on OP9 and on OP1).
GRID_STEP = 0.25


def trim(
    operating_point: float, deterioration: float = 0.0, loop: str = "open"
) -> tuple[np.ndarray, np.ndarray]:
    """``(x, u)`` of the engine at rest: in open loop at zero input, in closed loop where the
    regulator holds it (:func:`fdigym.envs.ge21.closed_loop_trim`)."""
    p = SurrogateParameters.at(operating_point, deterioration)
    u = closed_loop_trim(p) if loop == "closed" else np.zeros((1, 3))
    return steady_state(p, u)[0], u[0]


def linear_model(
    operating_point: float, deterioration: float = 0.0, loop: str = "open"
) -> tuple[np.ndarray, ...]:
    """``(A, B, C, D)`` of the surrogate linearized at the :func:`trim` of an operating point,
    age and loop: ``A = A(op) - 2 diag(kappa x)``, ``B = B(op) + (2 G2 v + 3 G3 v^2) s'(u)``,
    ``C = [I; C3]``, ``D = [0; 0; E3 + (2 H2 v + 3 H3 v^2) s'(u)]`` with ``v = s(u)`` the
    saturated input and ``s'(u) = 1 - (v / L)^2`` (the nonlinear input terms are flat at zero
    input, so a new engine in either loop has ``B(op)`` and ``E3(op)``)."""
    p = SurrogateParameters.at(operating_point, deterioration)
    x0, u0 = trim(operating_point, deterioration, loop)
    v = saturate(u0[None])[0]
    slope = 1.0 - (v / NONLINEAR_INPUT_LIMIT) ** 2
    A = p.A[0] - 2.0 * np.diag(p.kappa[0] * x0)
    B = p.B[0] + (2.0 * p.G2[0] * v + 3.0 * p.G3[0] * v**2) * slope
    C = np.vstack([np.eye(2), p.coefficients[0, -2:]])
    D = np.vstack([np.zeros((2, 3)), p.E3[0] + (2.0 * p.H2[0] * v + 3.0 * p.H3[0] * v**2) * slope])
    return A, B, C, D


def fault_free_readings(
    operating_point: float, deterioration: float, loop: str = "open"
) -> np.ndarray:
    """The readings ``[y; u_d]`` of the fault-free engine at rest: zero for a new engine; an
    aged engine's output offsets (open loop) or actuator positions (closed loop)."""
    p = SurrogateParameters.at(operating_point, deterioration)
    x0, u0 = trim(operating_point, deterioration, loop)
    return np.r_[outputs(p, x0[None], u0[None])[0], u0]


@dataclass(frozen=True)
class InnovationFilter:
    """The steady-state Kalman filter of a linear model at the env's sample time, as an LTI
    system of the readings ``[y; u_d]`` with the kernel's timing (the command ``u_k`` read
    at sample ``k`` moved the state from sample ``k - 1``): ``q' = Aq q + By y + Bu u``,
    ``e = Cq q + y + Du u``; the discretized plant ``(F, G, H, D)`` and the whitening ``W``
    (``W' W = S^-1``, so ``W e`` has unit covariance)."""

    Aq: np.ndarray
    By: np.ndarray
    Bu: np.ndarray
    Cq: np.ndarray
    Du: np.ndarray
    F: np.ndarray
    G: np.ndarray
    H: np.ndarray
    D: np.ndarray
    W: np.ndarray


def innovation_filter(
    operating_point: float, deterioration: float, config: EnvConfig
) -> InnovationFilter:
    """The :class:`InnovationFilter` of :func:`linear_model` at an operating point and age in
    the loop of ``config``, with noise covariances from its noise (floors for noise-free
    configurations)."""
    A, B, H, D = linear_model(operating_point, deterioration, config.loop)
    sysd = control.ss(A, B, H, D).sample(config.dt, method="zoh")
    F, G = np.asarray(sysd.A), np.asarray(sysd.B)
    sensor = np.maximum(np.asarray(config.noise.sensor), SENSOR_FLOOR)
    servo = np.asarray(config.noise.servo)
    process = np.maximum(np.asarray(config.noise.process), PROCESS_FLOOR)
    Q = np.diag(process**2 * config.dt) + G @ np.diag(servo**2) @ G.T
    R = np.diag(sensor**2) + D @ np.diag(servo**2) @ D.T
    P = scipy.linalg.solve_discrete_are(F.T, H.T, Q, R)  # prior covariance
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    return InnovationFilter(
        Aq=F - K @ H @ F,
        By=K,
        Bu=G - K @ H @ G - K @ D,
        Cq=-H @ F,
        Du=-(H @ G + D),
        F=F,
        G=G,
        H=H,
        D=D,
        W=np.linalg.cholesky(np.linalg.inv(S)).T,
    )


def quadratic_input_design(
    design: InnovationFilter, operating_point: float, config: EnvConfig
) -> InnovationFilter:
    """``design`` with the plant's input matrices ``(G, D)`` replaced by those of the
    actuators' quadratic terms (``G2 v^2`` in the torque balances, ``H2 v^2`` in PS3) at a new
    engine's trim, discretized like ``B``: the signatures of the part of an actuator fault
    that grows with its square (A8 near OP9, Table 6.4)."""
    p = SurrogateParameters.at(operating_point, 0.0)
    A, *_ = linear_model(operating_point, 0.0, config.loop)
    sysd = control.ss(A, p.G2[0], np.eye(2), np.zeros((2, 3))).sample(config.dt, method="zoh")
    D = np.vstack([np.zeros((2, 3)), p.H2[0]])
    return replace(design, G=np.asarray(sysd.B), D=D)


def grid_nodes(step: float = GRID_STEP) -> np.ndarray:
    """Operating points of the scheduled designs, ``OP_MIN`` to ``OP_MAX`` every ``step``."""
    return np.round(np.arange(OP_MIN, OP_MAX + step / 2, step), 10)


def nearest_node(operating_point: np.ndarray, step: float = GRID_STEP) -> np.ndarray:
    """Index of each operating point's nearest node of :func:`grid_nodes`."""
    op = np.clip(np.asarray(operating_point, dtype=float), OP_MIN, OP_MAX)
    return np.rint((op - OP_MIN) / step).astype(np.int64)


def scheduled_filters(config: EnvConfig, step: float = GRID_STEP) -> tuple[InnovationFilter, ...]:
    """The new-engine :class:`InnovationFilter` at every node of :func:`grid_nodes` (the
    node at OP9 is the OP9 design of Table 3.2), for the loop, sample time and noise of
    ``config``."""
    noise = config.noise
    key = (
        config.loop,
        config.dt,
        *(tuple(np.atleast_1d(v)) for v in (noise.sensor, noise.servo, noise.process)),
        step,
    )
    if key not in _SCHEDULED:
        _SCHEDULED[key] = tuple(
            innovation_filter(float(op), 0.0, config) for op in grid_nodes(step)
        )
    return _SCHEDULED[key]


_SCHEDULED: dict[tuple, tuple[InnovationFilter, ...]] = {}


@compiled
def _affine(M, N, s, v, k, out):
    """``out = M s + N v[k]``."""
    for r in range(M.shape[0]):
        acc = 0.0
        for j in range(s.shape[0]):
            acc += M[r, j] * s[j]
        for j in range(v.shape[1]):
            acc += N[r, j] * v[k, j]
        out[r] = acc


@compiled(allocates=True)
def lti_response(A, B, C, D, v, out):
    """``out[k] = C s[k] + D v[k]``, ``s[k + 1] = A s[k] + B v[k]`` from ``s[0] = 0``: a
    discrete LTI system's response ``(T, p)`` to inputs ``v (T, m)``."""
    s = np.zeros(A.shape[0])
    nxt = np.zeros(A.shape[0])
    for k in range(v.shape[0]):
        _affine(C, D, s, v, k, out[k])
        _affine(A, B, s, v, k, nxt)
        s[:] = nxt


@compiled
def whiten_sample(i, k, v, nd, ref, q, Aq, By, Bu, Cq, Du, W, referenced, reference_steps, eps):
    """Sample ``k`` of row ``i``'s readings ``v[i, :6]`` through the scheduled filter of node
    ``nd`` (stacked :class:`InnovationFilter` matrices ``Aq .. W``, one per node): while
    ``k < reference_steps`` it adds to the start-up reference ``ref[i]`` of the ``referenced``
    readings and returns False; afterwards it writes the whitened innovation of the readings
    less their reference into ``eps`` (3), advances the filter state ``q[i]`` and returns True.
    """
    if k < reference_steps:
        for j in range(6):
            if referenced[j]:
                ref[i, j] += v[i, j] / reference_steps
        return False
    for r in range(3):
        acc = Cq[nd, r, 0] * q[i, 0] + Cq[nd, r, 1] * q[i, 1] + (v[i, r] - ref[i, r])
        for j in range(3):
            acc += Du[nd, r, j] * (v[i, 3 + j] - ref[i, 3 + j])
        eps[r] = acc
    q0, q1 = q[i, 0], q[i, 1]
    for r in range(2):
        nxt = Aq[nd, r, 0] * q0 + Aq[nd, r, 1] * q1
        for j in range(3):
            nxt += By[nd, r, j] * (v[i, j] - ref[i, j]) + Bu[nd, r, j] * (
                v[i, 3 + j] - ref[i, 3 + j]
            )
        q[i, r] = nxt
    e0, e1, e2 = eps[0], eps[1], eps[2]
    for r in range(3):
        eps[r] = W[nd, r, 0] * e0 + W[nd, r, 1] * e1 + W[nd, r, 2] * e2
    return True


def stacked_design(filters: tuple[InnovationFilter, ...]) -> tuple[np.ndarray, ...]:
    """The matrices ``(Aq, By, Bu, Cq, Du, W)`` of scheduled filters stacked over the nodes,
    as :func:`whiten_sample` takes them."""
    return tuple(
        np.ascontiguousarray(np.stack([getattr(f, name) for f in filters]))
        for name in ("Aq", "By", "Bu", "Cq", "Du", "W")
    )


def signatures(design: InnovationFilter, profile: np.ndarray) -> np.ndarray:
    """Whitened innovation signatures ``(6, T, 3)`` of a fault profile (its signal at each
    sample) on each component. An actuator's signal at sample ``k`` is held over the
    integration into ``k + 1`` and enters the reading at ``k`` through ``D``; a sensor's adds
    to its reading."""
    T = len(profile)
    v = np.ascontiguousarray(np.asarray(profile, dtype=float)[:, None])
    out = np.empty((len(COMPONENTS), T, 3))
    y = np.empty((T, 3))
    e = np.empty((T, 3))
    for c in range(len(COMPONENTS)):
        if c < 3:
            lti_response(
                design.F,
                np.ascontiguousarray(design.G[:, c : c + 1]),
                design.H,
                np.ascontiguousarray(design.D[:, c : c + 1]),
                v,
                y,
            )
        else:
            y[:] = 0.0
            y[:, c - 3] = profile
        lti_response(design.Aq, design.By, design.Cq, np.eye(3), y, e)
        out[c] = e @ design.W.T
    return out


def whitened_innovations(design: InnovationFilter, readings: np.ndarray) -> np.ndarray:
    """Whitened innovations ``(T, 3)`` of one episode's raw readings ``(T, 6)`` (deviations
    from the trim the design assumes), the filter started at rest."""
    e = np.empty((len(readings), 3))
    lti_response(
        design.Aq,
        np.hstack([design.By, design.Bu]),
        design.Cq,
        np.hstack([np.eye(3), design.Du]),
        np.ascontiguousarray(readings, dtype=float),
        e,
    )
    return e @ design.W.T
