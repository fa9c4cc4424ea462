"""The GE-21 turbofan engine: Table 3.2 at operating point 9 and a calibrated nonlinear surrogate.

Variables are per-unit deviations from the trim of the engine's operating point, normalized by
that trim's own values: states ``x = [N2, N25]`` (LP and HP rotor speeds), actuator outputs
``u = [WF36, STP48, A8]`` (fuel flow, LP turbine stator, outer nozzle area) and sensed outputs
``y = [N2, N25, PS3]``. A -10 % bias is -0.10; a dead component (absolute zero) is -1.0.

The paper's nonlinear GE-21 simulation (Kapasouris, 1984) is not public. The engine here is a
*surrogate*: its Jacobian at the OP9 trim is Table 3.2 exactly (target C1) and its
nonlinearity is calibrated so that the paper's GPS isolator sees what the paper reports
(targets C3-C6 of the design notes, docs/DESIGN.md). The equations, for an engine at
operating point ``op`` (a float on the paper's scale, 1 = low power ... 9 = take-off) and
deterioration level ``d`` (0 = new), are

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
Gaussian, configured by :class:`NoiseConfig`; all zero reproduces the paper's conditions. The
deviates are counter based (:mod:`fdigym.envs.kernel`): a pure function of the episode's noise
key (:func:`noise_key` of its seed), the sample and the channel. The equations above are
written once, in that compiled kernel; this module holds the constants and schedules and
wraps the kernel for NumPy callers (:func:`state_derivative`, :func:`outputs`,
:func:`steady_state`, :class:`GE21Engine`).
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
from dataclasses import dataclass
from functools import cached_property

import control
import numpy as np

from fdigym.envs import kernel
from fdigym.envs.noise import NoiseConfig, noise_key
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
SIGNAL_RANGE = (kernel.LOW, kernel.HIGH)

#: Time-scale factor at OP1 relative to OP9 (rotor dynamics about 3x slower at low power).
TIME_SCALE_OP1 = 0.35
#: Speed-squared load coefficients of the two rotors at OP9 (state nonlinearity).
KAPPA_OP9 = np.array([0.5, 0.5])
#: Saturation level of the nonlinear input terms, per unit.
NONLINEAR_INPUT_LIMIT = kernel.NONLINEAR_INPUT_LIMIT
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
    arr = np.asarray(op, dtype=float) if np.asarray(op).dtype.kind in "iuf" else np.array(np.nan)
    if not np.all(np.isfinite(arr)) or np.any(arr < OP_MIN) or np.any(arr > OP_MAX):
        raise ValueError(f"operating_point={op!r} must lie in [{OP_MIN}, {OP_MAX}]")
    return arr


def validate_deterioration(level: object) -> np.ndarray:
    """Deterioration level(s) as a float array in [0, 1], or ``ValueError``."""
    given = np.asarray(level)
    arr = given.astype(float) if given.dtype.kind in "iuf" else np.array(np.nan)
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
    def coefficients(self) -> np.ndarray:
        """Every coefficient of every engine as one ``(n, N_COEF)`` array, in the layout the
        compiled kernel reads (:mod:`fdigym.envs.kernel`: ``A``, ``B``, ``G2``, ``G3`` row
        major, then ``E3``, ``H2``, ``H3``, ``kappa``, ``x_shift``, ``ps3_shift`` and the PS3
        row of ``C``)."""
        n = len(self.A)
        out = np.concatenate(
            [
                self.A.reshape(n, -1),
                self.B.reshape(n, -1),
                self.G2.reshape(n, -1),
                self.G3.reshape(n, -1),
                self.E3,
                self.H2,
                self.H3,
                self.kappa,
                self.x_shift,
                self.ps3_shift[:, None],
                np.broadcast_to(C_OP9[2], (n, 2)),
            ],
            axis=1,
        )
        assert out.shape[1] == kernel.N_COEF
        return np.ascontiguousarray(out)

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
    x, u = _rows(x, 2), _rows(u, 3)
    out = np.empty((len(x), 2))
    kernel.state_derivative_rows(p.coefficients, x, u, out)
    return out


def outputs(p: SurrogateParameters, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """True sensed outputs ``y_d (n, 3)`` (before sensor noise, faults and saturation)."""
    x, u = _rows(x, 2), _rows(u, 3)
    out = np.empty((len(x), 3))
    kernel.outputs_rows(p.coefficients, x, u, out)
    return out


def saturate(u: np.ndarray) -> np.ndarray:
    """``L tanh(u / L)`` with tanh by its (7, 6) Pade approximant: equal to ``L tanh(u / L)``
    within 2e-16 for ``|u| <= 0.15`` and 1e-4 everywhere (the argument is clipped at 4.97,
    beyond the physical range ``|u| <= 1``)."""
    return np.vectorize(kernel.saturate, otypes=[float])(u)


def steady_state(p: SurrogateParameters, u: np.ndarray, iterations: int = 30) -> np.ndarray:
    """Equilibrium states ``(n, 2)`` for constant actuator outputs ``u (n, 3)`` (Newton, at
    most ``iterations`` steps)."""
    u = _rows(u, 3)
    out = np.empty((len(u), 2))
    kernel.steady_state_rows(p.coefficients, u, int(iterations), out)
    return out


def closed_loop_trim(p: SurrogateParameters, iterations: int = 20) -> np.ndarray:
    """Actuator outputs ``(n, 3)`` that hold every sensed output at zero deviation
    (``dx/dt = 0`` at ``x = 0`` and ``PS3 = 0``): where the regulator, which integrates all
    three sensed outputs, settles each engine. Zero for a new engine; an aged engine needs
    other actuator positions for the same outputs. Newton with a central-difference
    Jacobian, stopped when a step no longer changes the outputs."""
    n = len(p.A)
    coef = p.coefficients
    x = np.zeros((n, 2))

    def residual(u: np.ndarray) -> np.ndarray:
        dx, y = np.empty((n, 2)), np.empty((n, 3))
        kernel.state_derivative_rows(coef, x, u, dx)
        kernel.outputs_rows(coef, x, u, y)
        return np.hstack([dx, y[:, 2:]])

    u = np.zeros((n, 3))
    g = residual(u)
    h = 1e-6
    for _ in range(int(iterations)):
        active = np.abs(g).max(axis=1) > 1e-15
        if not active.any():
            break
        jacobian = np.empty((n, 3, 3))
        for k in range(3):
            step = np.zeros(3)
            step[k] = h
            jacobian[:, :, k] = (residual(u + step) - residual(u - step)) / (2 * h)
        delta = np.linalg.solve(jacobian[active], g[active][:, :, None])[:, :, 0]
        u[active] -= delta
        g = residual(u)
    return u


def _rows(a: np.ndarray, width: int) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=float)
    if a.ndim != 2 or a.shape[1] != width:
        raise ValueError(f"expected an array of shape (n, {width}), got {a.shape}")
    return a


class GE21Engine:
    """A batch of GE-21 surrogate engines with faults, noise and saturation, open loop: the
    plant alone, stepped by the compiled kernel that the environments use.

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
    seed : int or sequence of int
        Noise seed of every engine (engine ``i`` gets ``seed + i``), or one per engine. An
        engine's noise is a pure function of its seed and its sample count.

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
        seed: int | Sequence[int] = 0,
    ):
        if isinstance(n_engines, bool) or int(n_engines) < 1:
            raise ValueError(f"n_engines={n_engines!r} must be >= 1")
        if not np.isfinite(dt) or dt <= 0.0 or dt > 0.5:
            raise ValueError(f"dt={dt!r} must be in (0, 0.5] seconds")
        n = self.n_engines = int(n_engines)
        self.dt = float(dt)
        self.substeps = int(substeps) if substeps is not None else default_substeps(dt)
        if self.substeps < 1:
            raise ValueError(f"substeps={substeps!r} must be >= 1")
        self.noise = noise if noise is not None else NoiseConfig()
        seeds = [int(seed) + i for i in range(n)] if np.ndim(seed) == 0 else list(seed)
        if len(seeds) != n:
            raise ValueError(f"seed has {len(seeds)} entries for {n} engines")
        self.keys = np.array([noise_key(s) for s in seeds], dtype=np.uint64)
        self.config = self.noise.kernel_config(self.dt, self.substeps)
        self.params = SurrogateParameters.at(np.full(n, OP_MAX))
        self.operating_point = np.full(n, OP_MAX)
        self.deterioration = np.zeros(n)
        self.state = np.zeros((n, kernel.N_STATE))
        self.steps = np.zeros(n, dtype=np.int64)
        self.faults = FaultSchedule(n, COMPONENTS)
        self._coef = self.params.coefficients

    @property
    def x(self) -> np.ndarray:
        """States ``(n, 2)`` (N2, N25)."""
        return self.state[:, kernel.S_X : kernel.S_X + 2].copy()

    @property
    def t(self) -> np.ndarray:
        """Each engine's time in seconds."""
        return self.steps * self.dt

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
        self.operating_point[idx], self.deterioration[idx] = op, d
        self._coef[idx] = fresh.coefficients
        self.state[idx] = 0.0
        self.state[idx, kernel.S_X : kernel.S_X + 2] = steady_state(fresh, np.zeros((len(idx), 3)))
        self.steps[idx] = 0
        self.faults.set(idx, faults if faults is not None else [[] for _ in idx])

    @property
    def fault_effect(self) -> np.ndarray:
        """Fault signals at the last reading, ``(n, 6)`` ``[a, s]``: faulty minus true values."""
        return self.state[:, kernel.S_EFFECT : kernel.S_EFFECT + 6].copy()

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
        return self._run(kernel.engine_step, u_d)

    def readings(self, u_d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sensor and servo-sensor readings at the current time for commands ``u_d``."""
        return self._run(kernel.engine_read, u_d)

    def _run(self, entry, u_d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u_d = _rows(np.broadcast_to(u_d, (self.n_engines, 3)), 3)
        faults = self.faults
        entry(
            u_d,
            self.steps,
            self.keys,
            self.state,
            self._coef,
            faults.codes,
            faults.values,
            self.config,
            self.substeps,
        )
        return self._readings()

    def _readings(self) -> tuple[np.ndarray, np.ndarray]:
        return (
            self.state[:, kernel.S_Y : kernel.S_Y + 3].copy(),
            self.state[:, kernel.S_UR : kernel.S_UR + 3].copy(),
        )


def default_substeps(dt: float) -> int:
    """RK4 substeps per sample of ``dt`` seconds: substeps of at most 20 ms."""
    return max(1, int(np.ceil(dt / 0.02 - 1e-9)))
