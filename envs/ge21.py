"""The GE-21 turbofan engine: Table 3.2 at operating point 9 and a calibrated nonlinear surrogate.

Variables are per-unit deviations from the trim of the engine's operating point, normalized by
that trim's own values: states ``x = [N2, N25]`` (LP and HP rotor speeds), actuator outputs
``u = [WF36, STP48, A8]`` (fuel flow, LP turbine stator, outer nozzle area) and sensed outputs
``y = [N2, N25, PS3]``. A -10 % bias is -0.10; a dead component (absolute zero) is -1.0.

The paper's nonlinear GE-21 simulation (Kapasouris, 1984) is not public. The engine here is a
*surrogate*: its Jacobian at the OP9 trim is Table 3.2 exactly (target C1) and its
nonlinearity is calibrated so that the paper's GPS isolator sees what the paper reports
(targets C3-C6 of the design notes). The equations, for an engine at operating point
``op`` (a float on the paper's scale, 1 = low power ... 9 = take-off) and deterioration level
``d`` (0 = new), are

.. math::

    v &= L \\tanh(u / L)  \\quad\\text{(tanh by its (7, 6) Pade approximant)} \\\\
    \\dot x &= A(op) (x - d\\,x_{shift}) - \\kappa(op) \\circ x \\circ x
             + B(op) u + G_2(op) (v \\circ v) + G_3(op) (v \\circ v \\circ v) + w \\\\
    y_{1,2} &= x, \\qquad
    y_3 = C_3 x + E_3(op) u + H_2(op) (v \\circ v) + H_3(op) (v \\circ v \\circ v)
          + d\\, y_{3,shift}

with the schedules (each constant below says which target it serves):

* ``A(op) = s(op) (1 - 0.2 d) A_9``, ``s(op) = 0.35 + 0.65 (op - 1)/8``: the rotors respond
  about three times slower at low power than at take-off, and an aged engine spools slower.
  ``A_9`` is Table 3.2, so ``s(9) = 1`` serves C1.
* ``kappa(op) = s(op) kappa_9``: rotor speeds enter their own torque balance (aerodynamic
  load grows with the square of speed). Scaled with ``A`` so that every state in the
  envelope ``[-1, 1]`` keeps a stable Jacobian. Quadratic, so its Jacobian at the trim is 0.
* ``B(op)`` and ``E_3(op)`` follow from the linear DC gain ``K(op) = C (-A)^-1 B + E``, which
  is scheduled from ``K_9`` (Table 3.2) at OP9 to ``K_8.5`` (fitted to the actuator rows of
  Table 6.5, target C5) with ``phi(op) = 1 - ((op - 8.5)/0.5)^2`` on ``[8.5, 9]`` and held at
  ``K_8.5`` below 8.5; an aged engine's columns are scaled by
  ``1 - [0.08, 0.05, -0.05] d`` (less thrust per unit of fuel and stator, more per unit of
  nozzle area).
* ``G_k``, ``H_k`` realize the static nonlinear gains ``W_k`` (``y_ss`` increments per unit of
  ``v^k``) through the torque balance: ``G_k = -A W_k[0:2]``, ``H_k = W_k[2] - C_3 W_k[0:2]``.
  The WF36 and STP48 columns of ``W_2`` (fitted to Tables 6.2/6.3, target C3) are the same
  over the envelope; the A8 columns of ``W_2`` and ``W_3`` (fitted to Tables 6.2-6.4, target
  C4, with the GPV magnitude kept within C6) fade below take-off as
  ``g(op) = exp(-((9 - op)/0.25)^2)``, because Table 6.5 shows the A8 isolation error almost
  gone half an operating point below take-off (C5).
* ``L = 0.3``: the nonlinear terms saturate smoothly for large inputs, so that a dead
  actuator (-1.0) or a 200 % fault keeps the polynomial terms bounded.

Sensor noise, servo-sensor (``u_d`` reading) noise and process disturbance ``w`` are white and
Gaussian (drawn in float32: ample for noise, twice as fast), configured by :class:`NoiseConfig`;
all zero reproduces the paper's conditions.
Actuator outputs, states and readings saturate at ``[-1, 1]`` per unit (0 to twice the
trim value): that is the documented physical range, and it keeps every signal finite.

The fitted constants (``DC_GAIN_OP85``, ``QUADRATIC_GAIN_OP9``, ``CUBIC_GAIN_OP9``) come from
one weighted nonlinear least-squares fit (scipy ``least_squares``, Levenberg-Marquardt, from
the linear model ``W = 0``, ``K_8.5 = K_9`` and random restarts) of the static steady-state
GPV ``(B_s y_ss - B_n u_d)/sigma`` to: the WF36 and STP48 rows of Tables 6.2/6.3 (1 per
degree, magnitude kept at the linear value), Table 6.4 (2 per degree), the A8 rows of Tables
6.2/6.3 (0.3 per degree, magnitude 20 per unit of log-ratio), the actuator rows of Table 6.5
(1 per degree), with a ridge of 0.5 on ``W``. :func:`fdigym.envs.calibration.calibration_report`
measures targets C1 and C3-C6 on the constants as shipped; the tests assert them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import cached_property

import control
import numpy as np

from fdigym.faults import Fault, FaultSchedule

STATES: tuple[str, ...] = ("N2", "N25")
ACTUATORS: tuple[str, ...] = ("WF36", "STP48", "A8")
SENSORS: tuple[str, ...] = ("N2", "N25", "PS3")
#: Every faultable component, actuators first: the order of the env's declarations.
COMPONENTS: tuple[str, ...] = ACTUATORS + SENSORS

# Table 3.2: GE-21 state-space model at operating point 9, exactly as printed.
A_OP9 = np.array([[-3.370, 1.636], [-0.325, -1.896]])
B_OP9 = np.array([[0.586, -1.419, 1.252], [0.410, 1.118, 0.139]])
C_OP9 = np.array([[1.0, 0.0], [0.0, 1.0], [0.731, 0.786]])
E_OP9 = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.267, -0.025, -0.146]])

#: Lowest and highest operating point of the envelope (9 = take-off).
OP_MIN, OP_MAX = 1.0, 9.0
#: Physical range of every actuator output, state and reading, per unit deviation.
SIGNAL_RANGE = (-1.0, 1.0)

#: Time-scale factor at OP1 relative to OP9 (rotor dynamics about 3x slower at low power).
TIME_SCALE_OP1 = 0.35
#: Speed-squared load coefficients of the two rotors at OP9 (state nonlinearity).
KAPPA_OP9 = np.array([0.5, 0.5])
#: Saturation level of the nonlinear input terms, per unit.
NONLINEAR_INPUT_LIMIT = 0.3
#: Width, in operating points, of the fade of the A8 nonlinearity below take-off (C4 with C5).
A8_NONLINEARITY_WIDTH = 0.25
#: Linear DC gain (y per u) halfway between OP8 and OP9, fitted to Table 6.5 (target C5).
DC_GAIN_OP85 = np.array(
    [
        [0.210155, -0.127270, 0.429740],
        [0.151025, 0.577506, 0.016333],
        [0.467597, 0.295457, 0.198732],
    ]
)
#: Static quadratic gains (y_ss per v^2), columns WF36, STP48, A8 (targets C3, C4, C6).
QUADRATIC_GAIN_OP9 = np.array(
    [
        [0.048767, 0.234369, 2.864160],
        [-0.119599, 0.046439, -1.242414],
        [-0.086220, -0.000222, 2.706463],
    ]
)
#: Static cubic gains (y_ss per v^3): A8 only (target C4; it widens the C4/C6 window).
CUBIC_GAIN_OP9 = np.array(
    [
        [0.0, 0.0, 8.244237],
        [0.0, 0.0, -7.780213],
        [0.0, 0.0, 8.077907],
    ]
)
#: Deterioration at level 1: trim shift of the rotor speeds and of PS3, per unit.
DETERIORATION_X_SHIFT = np.array([-0.010, -0.015])
DETERIORATION_PS3_SHIFT = -0.010
#: Deterioration at level 1: relative change of the DC gain of each actuator column.
DETERIORATION_GAIN = np.array([-0.08, -0.05, 0.05])
#: Deterioration at level 1: relative slow-down of the rotor dynamics.
DETERIORATION_SLOWDOWN = 0.2


def linear_model_op9() -> control.StateSpace:
    """Table 3.2 as a python-control state-space system (inputs u, outputs y)."""
    return control.ss(
        A_OP9,
        B_OP9,
        C_OP9,
        E_OP9,
        inputs=list(ACTUATORS),
        outputs=list(SENSORS),
        states=list(STATES),
        name="GE21-OP9",
    )


def dc_gain_op9() -> np.ndarray:
    """``C (-A)^-1 B + E`` of Table 3.2: the steady-state response of y to u at OP9."""
    return C_OP9 @ np.linalg.solve(-A_OP9, B_OP9) + E_OP9


def validate_operating_point(op: object) -> np.ndarray:
    """Operating point(s) as a float array, or ``ValueError`` naming the bad value."""
    arr = np.asarray(op, dtype=float)
    if not np.all(np.isfinite(arr)) or np.any(arr < OP_MIN) or np.any(arr > OP_MAX):
        raise ValueError(f"operating_point={op!r} must lie in [{OP_MIN}, {OP_MAX}]")
    return arr


def validate_deterioration(level: object) -> np.ndarray:
    """Deterioration level(s) as a float array in [0, 1], or ``ValueError``."""
    arr = np.asarray(level, dtype=float)
    if not np.all(np.isfinite(arr)) or np.any(arr < 0.0) or np.any(arr > 1.0):
        raise ValueError(f"deterioration={level!r} must lie in [0, 1] (0 = new engine)")
    return arr


@dataclass(frozen=True)
class SurrogateParameters:
    """The surrogate's matrices for a batch of engines (leading axis: engine).

    Build with :meth:`at`; the fields are those of the module's equations.
    """

    A: np.ndarray  # (n, 2, 2)
    B: np.ndarray  # (n, 2, 3)
    E3: np.ndarray  # (n, 3)
    G2: np.ndarray  # (n, 2, 3)
    H2: np.ndarray  # (n, 3)
    G3: np.ndarray  # (n, 2, 3)
    H3: np.ndarray  # (n, 3)
    kappa: np.ndarray  # (n, 2)
    x_shift: np.ndarray  # (n, 2)
    ps3_shift: np.ndarray  # (n,)

    @cached_property
    def columns(self) -> dict[str, np.ndarray]:
        """Every coefficient as a contiguous ``(n,)`` array (``"A01"`` is ``A[:, 0, 1]``):
        the layout the integrator works in, one elementwise product per coefficient."""
        cols: dict[str, np.ndarray] = {}
        for name in ("A", "B", "G2", "G3"):
            M = getattr(self, name)
            for i in range(M.shape[1]):
                for j in range(M.shape[2]):
                    cols[f"{name}{i}{j}"] = np.ascontiguousarray(M[:, i, j])
        for name in ("E3", "H2", "H3", "kappa", "x_shift"):
            M = getattr(self, name)
            for j in range(M.shape[1]):
                cols[f"{name}{j}"] = np.ascontiguousarray(M[:, j])
        cols["ps3_shift"] = np.ascontiguousarray(self.ps3_shift)
        return cols

    @classmethod
    def at(cls, operating_point: object, deterioration: object = 0.0) -> SurrogateParameters:
        """Parameters at operating point(s) ``op`` and deterioration level(s)."""
        op = np.atleast_1d(validate_operating_point(operating_point))
        d = np.broadcast_to(np.atleast_1d(validate_deterioration(deterioration)), op.shape)
        scale = TIME_SCALE_OP1 + (1.0 - TIME_SCALE_OP1) * (op - OP_MIN) / (OP_MAX - OP_MIN)
        A = (scale * (1.0 - DETERIORATION_SLOWDOWN * d))[:, None, None] * A_OP9
        phi = np.where(op <= 8.5, 1.0, 1.0 - ((op - 8.5) / 0.5) ** 2)
        K = dc_gain_op9() + phi[:, None, None] * (DC_GAIN_OP85 - dc_gain_op9())
        K = K * (1.0 + d[:, None, None] * DETERIORATION_GAIN)
        fade = np.exp(-(((OP_MAX - op) / A8_NONLINEARITY_WIDTH) ** 2))
        column_scale = np.stack([np.ones_like(op), np.ones_like(op), fade], axis=1)[:, None, :]
        W2 = QUADRATIC_GAIN_OP9 * column_scale
        W3 = CUBIC_GAIN_OP9 * column_scale
        C3 = C_OP9[2]

        def through_torque_balance(W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return -A @ W[:, :2], W[:, 2] - np.einsum("j,njk->nk", C3, W[:, :2])

        B, E3 = through_torque_balance(K)
        G2, H2 = through_torque_balance(W2)
        G3, H3 = through_torque_balance(W3)
        return cls(
            A=A,
            B=B,
            E3=E3,
            G2=G2,
            H2=H2,
            G3=G3,
            H3=H3,
            kappa=scale[:, None] * KAPPA_OP9,
            x_shift=d[:, None] * DETERIORATION_X_SHIFT,
            ps3_shift=d * DETERIORATION_PS3_SHIFT,
        )


def state_derivative(p: SurrogateParameters, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``dx/dt`` of the surrogate for states ``x (n, 2)`` and actuator outputs ``u (n, 3)``."""
    c = p.columns
    d0, d1 = _drive(c, u[:, 0], u[:, 1], u[:, 2])
    f0, f1 = _derivative(c, x[:, 0], x[:, 1], d0, d1)
    return np.column_stack([f0, f1])


def outputs(p: SurrogateParameters, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """True sensed outputs ``y_d (n, 3)`` (before sensor noise, faults and saturation)."""
    out = np.empty((len(x), 3))
    out[:, :2] = x
    out[:, 2] = _ps3(p.columns, x[:, 0], x[:, 1], u[:, 0], u[:, 1], u[:, 2])
    return out


def saturate(u: np.ndarray) -> np.ndarray:
    """``L tanh(u / L)`` with tanh by its (7, 6) Pade approximant, 2.5x faster than
    ``np.tanh`` and equal to it within 2e-16 for ``|u| <= 0.15`` and 1e-4 everywhere (the
    argument is clipped at 4.97, beyond the physical range ``|u| <= 1``)."""
    z = np.clip(u * (1.0 / NONLINEAR_INPUT_LIMIT), -4.97, 4.97)
    z2 = z * z
    numerator = z * (135135.0 + z2 * (17325.0 + z2 * (378.0 + z2)))
    return (
        NONLINEAR_INPUT_LIMIT * numerator / (135135.0 + z2 * (62370.0 + z2 * (3150.0 + z2 * 28.0)))
    )


def _powers(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = saturate(u)
    v2 = v * v
    return v2, v2 * v


def _drive(c: dict, u0: np.ndarray, u1: np.ndarray, u2: np.ndarray) -> tuple[np.ndarray, ...]:
    """The input terms ``B u + G2 v^2 + G3 v^3`` of the two torque balances."""
    out = []
    powers = [_powers(u) for u in (u0, u1, u2)]
    for i in (0, 1):
        d = c[f"B{i}0"] * u0 + c[f"B{i}1"] * u1 + c[f"B{i}2"] * u2
        for k, (v2, v3) in enumerate(powers):
            d += c[f"G2{i}{k}"] * v2 + c[f"G3{i}{k}"] * v3
        out.append(d)
    return tuple(out)


def _derivative(c: dict, x0: np.ndarray, x1: np.ndarray, d0: np.ndarray, d1: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """``dx/dt = A (x - x_shift) - kappa x^2 + drive``, state by state."""
    e0, e1 = x0 - c["x_shift0"], x1 - c["x_shift1"]
    f0 = c["A00"] * e0 + c["A01"] * e1 - c["kappa0"] * x0 * x0 + d0
    f1 = c["A10"] * e0 + c["A11"] * e1 - c["kappa1"] * x1 * x1 + d1
    return f0, f1


def _ps3(c: dict, x0, x1, u0, u1, u2) -> np.ndarray:
    c31, c32 = C_OP9[2]
    y = c31 * x0 + c32 * x1 + c["ps3_shift"]
    for k, u in enumerate((u0, u1, u2)):
        v2, v3 = _powers(u)
        y = y + c[f"E3{k}"] * u + c[f"H2{k}"] * v2 + c[f"H3{k}"] * v3
    return y


def _free_derivative(p: SurrogateParameters, x: np.ndarray) -> np.ndarray:
    zero = np.zeros(len(x))
    f0, f1 = _derivative(p.columns, x[:, 0], x[:, 1], zero, zero)
    return np.column_stack([f0, f1])


def _input_drive(p: SurrogateParameters, u: np.ndarray) -> np.ndarray:
    return np.column_stack(_drive(p.columns, u[:, 0], u[:, 1], u[:, 2]))


def steady_state(p: SurrogateParameters, u: np.ndarray, iterations: int = 30) -> np.ndarray:
    """Equilibrium states ``(n, 2)`` for constant actuator outputs ``u (n, 3)`` (Newton, at
    most ``iterations`` steps)."""
    drive = _input_drive(p, u)
    x = np.linalg.solve(-p.A, (drive - np.einsum("nij,nj->ni", p.A, p.x_shift))[..., None])[..., 0]
    for _ in range(iterations):
        residual = _free_derivative(p, x) + drive
        jac = p.A - 2.0 * p.kappa[:, :, None] * np.eye(2) * x[:, :, None]
        delta = np.linalg.solve(jac, residual[..., None])[..., 0]
        x = x - delta
        if np.abs(delta).max(initial=0.0) < 1e-15:  # Newton has converged to rounding
            break
    return x


@dataclass(frozen=True)
class NoiseConfig:
    """Standard deviations of the white Gaussian noises, per unit (all zero: the paper).

    Parameters
    ----------
    sensor : float or sequence of 3 floats
        Noise on the sensed outputs ``y`` (N2, N25, PS3), per sample.
    servo : float or sequence of 3 floats
        Noise on the actuator servo-sensor readings ``u_d`` (WF36, STP48, A8), per sample.
    process : float or sequence of 2 floats
        Disturbance on the rotor torque balances, as a spectral density: the state
        increment over a step of ``dt`` seconds has standard deviation ``process * sqrt(dt)``.
    """

    sensor: float | Sequence[float] = 0.0
    servo: float | Sequence[float] = 0.0
    process: float | Sequence[float] = 0.0

    def __post_init__(self) -> None:
        for name, size in (("sensor", 3), ("servo", 3), ("process", 2)):
            value = np.broadcast_to(np.asarray(getattr(self, name), dtype=float), (size,))
            if not np.all(np.isfinite(value)) or np.any(value < 0.0):
                raise ValueError(f"noise {name}={getattr(self, name)!r} must be >= 0 and finite")
            object.__setattr__(self, name, tuple(float(v) for v in value))

    @property
    def is_zero(self) -> bool:
        """True when every noise is off (the paper's conditions)."""
        return not any(any(getattr(self, name)) for name in ("sensor", "servo", "process"))


class GE21Engine:
    """A batch of GE-21 surrogate engines with faults, noise and saturation.

    Parameters
    ----------
    n_engines : int
        Number of engines advanced by each call.
    dt : float
        Sample time in seconds (readings are taken every ``dt``; inputs are held over it).
    substeps : int or None
        Runge-Kutta (RK4) substeps per sample; by default enough for steps of at most 20 ms
        (RK4 at 20 ms is accurate to about 1e-8 on rotor time constants of 0.4 s).
    noise : NoiseConfig or None
        Noise standard deviations; ``None`` is noise free.
    rng : numpy.random.Generator or None
        The batch's random generator (noise). Seed it for reproducible noise.

    Notes
    -----
    A step from ``t`` to ``t + dt`` holds the commanded actuator outputs ``u_d`` (zero-order
    hold) with the actuator faults evaluated at ``t``; readings are then taken at ``t + dt``
    with the sensor faults evaluated there.
    """

    def __init__(
        self,
        n_engines: int,
        *,
        dt: float = 0.02,
        substeps: int | None = None,
        noise: NoiseConfig | None = None,
        rng: np.random.Generator | None = None,
    ):
        if int(n_engines) < 1:
            raise ValueError(f"n_engines={n_engines!r} must be >= 1")
        if not np.isfinite(dt) or dt <= 0.0 or dt > 0.5:
            raise ValueError(f"dt={dt!r} must be in (0, 0.5] seconds")
        self.n_engines = int(n_engines)
        self.dt = float(dt)
        self.substeps = (
            int(substeps) if substeps is not None else max(1, int(np.ceil(dt / 0.02 - 1e-9)))
        )
        if self.substeps < 1:
            raise ValueError(f"substeps={substeps!r} must be >= 1")
        self.noise = noise if noise is not None else NoiseConfig()
        self.rng = rng if rng is not None else np.random.default_rng()
        n = self.n_engines
        self.params = SurrogateParameters.at(np.full(n, OP_MAX))
        self.operating_point = np.full(n, OP_MAX)
        self.deterioration = np.zeros(n)
        self.x = np.zeros((n, 2))
        self.t = np.zeros(n)
        self.actuator_faults = FaultSchedule(n, ACTUATORS)
        self.sensor_faults = FaultSchedule(n, SENSORS)
        self._sensor_std = np.asarray(self.noise.sensor)
        self._servo_std = np.asarray(self.noise.servo)
        self._process_std = np.asarray(self.noise.process) * np.sqrt(self.dt / self.substeps)
        self._effect_parts = (np.zeros((n, 3)),) * 4

    def reset(
        self,
        engines: np.ndarray | Sequence[int] | None = None,
        *,
        operating_point: object = OP_MAX,
        deterioration: object = 0.0,
        faults: Sequence[Sequence[Fault]] | None = None,
    ) -> None:
        """Put ``engines`` (all by default) at the trim of their operating point at ``t = 0``.

        ``operating_point`` and ``deterioration`` are scalars or one value per engine;
        ``faults[k]`` lists the faults of ``engines[k]`` (fault free by default).
        """
        idx = np.arange(self.n_engines) if engines is None else np.asarray(engines, np.intp)
        op = np.broadcast_to(validate_operating_point(operating_point), idx.shape)
        d = np.broadcast_to(validate_deterioration(deterioration), idx.shape)
        fresh = SurrogateParameters.at(op, d)
        if len(idx) == self.n_engines and np.array_equal(idx, np.arange(self.n_engines)):
            self.params = fresh
        else:
            for name in SurrogateParameters.__dataclass_fields__:
                getattr(self.params, name)[idx] = getattr(fresh, name)
            self.params = replace(self.params)  # a fresh object: its column cache is rebuilt
        self.operating_point[idx] = op
        self.deterioration[idx] = d
        self.x[idx] = steady_state(fresh, np.zeros((len(idx), 3)))
        self.t[idx] = 0.0
        faults = faults if faults is not None else [[] for _ in idx]
        self.actuator_faults.set(idx, faults)
        self.sensor_faults.set(idx, faults)

    @property
    def fault_effect(self) -> np.ndarray:
        """Fault signals at the last reading, ``(n, 6)`` ``[a, s]``: faulty minus true values
        (computed on demand: only rendering needs them)."""
        u, u_d, faulty, y = self._effect_parts
        return np.hstack([u - u_d, faulty - np.clip(y, *SIGNAL_RANGE)])

    def actuator_outputs(self, u_d: np.ndarray) -> np.ndarray:
        """Actual actuator outputs ``u = u_d + a(t)`` at the current time, saturated."""
        u = self.actuator_faults.apply(self.t, u_d)
        return np.clip(u, *SIGNAL_RANGE)

    def step(self, u_d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance every engine by ``dt`` with commanded actuator outputs ``u_d (n, 3)``.

        Returns
        -------
        y : ndarray (n, 3)
            Sensor readings at the new time: true outputs plus noise and sensor faults,
            saturated to :data:`SIGNAL_RANGE`.
        u_d_reading : ndarray (n, 3)
            Actuator servo-sensor readings: ``u_d`` plus servo noise, saturated.
        """
        u_d = np.clip(np.asarray(u_d, dtype=float), *SIGNAL_RANGE)
        u = self.actuator_outputs(u_d)
        c = self.params.columns
        d0, d1 = _drive(c, u[:, 0], u[:, 1], u[:, 2])
        h = self.dt / self.substeps
        x0, x1 = self.x[:, 0].copy(), self.x[:, 1].copy()
        low, high = SIGNAL_RANGE
        for _ in range(self.substeps):
            a0, a1 = _derivative(c, x0, x1, d0, d1)
            b0, b1 = _derivative(c, x0 + 0.5 * h * a0, x1 + 0.5 * h * a1, d0, d1)
            c0, c1 = _derivative(c, x0 + 0.5 * h * b0, x1 + 0.5 * h * b1, d0, d1)
            e0, e1 = _derivative(c, x0 + h * c0, x1 + h * c1, d0, d1)
            x0 = x0 + (h / 6.0) * (a0 + 2.0 * b0 + 2.0 * c0 + e0)
            x1 = x1 + (h / 6.0) * (a1 + 2.0 * b1 + 2.0 * c1 + e1)
            if self._process_std.any():
                w = self.rng.standard_normal((2, len(x0)), dtype=np.float32)
                x0 = x0 + self._process_std[0] * w[0]
                x1 = x1 + self._process_std[1] * w[1]
            np.clip(x0, low, high, out=x0)
            np.clip(x1, low, high, out=x1)
        self.x = np.column_stack([x0, x1])
        self.t = self.t + self.dt
        return self.readings(u_d)

    def readings(self, u_d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sensor and servo-sensor readings at the current time for commands ``u_d``."""
        u_d = np.clip(np.asarray(u_d, dtype=float), *SIGNAL_RANGE)
        u = self.actuator_outputs(u_d)
        y = outputs(self.params, self.x, u)
        if self._sensor_std.any():
            y = y + self._sensor_std * self.rng.standard_normal(y.shape, dtype=np.float32)
        faulty = np.clip(self.sensor_faults.apply(self.t, y), *SIGNAL_RANGE)
        self._effect_parts = (u, u_d, faulty, y)
        y = faulty
        reading = u_d
        if self._servo_std.any():
            reading = u_d + self._servo_std * self.rng.standard_normal(u_d.shape, dtype=np.float32)
        return y, np.clip(reading, *SIGNAL_RANGE)
