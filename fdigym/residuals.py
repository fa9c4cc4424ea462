"""Parity-space residual generators and their analysis (paper Sec. 5), plant-agnostic.

Every residual generator here is a python-control state-space system whose inputs are the
extended measurement ``v = [y; u_d]`` (5.3) and whose outputs are residuals:

* :func:`parity_vector_filter`: the generalized parity vector ``p = J [Dbar y - Nbar u_d]``
  (5.5)/(6.1);
* :func:`detection_filter`: the detection-filter form (5.13)-(5.14), ``e = y - C x_m - E u_d``
  with ``dx_m/dt = A x_m + B u_d + F e``; with ``E = 0`` it equals the GPV (Sec. 5.3);
* :func:`single_sensor_relation`: the single-sensor parity relation (5.8), a left coprime
  factorization of one output row, ``lambda_j y_j + l^T u_d``;
* :func:`decoupled_actuator_relations`: the single-actuator relations (5.10) of a plant whose
  weighted ``J Nbar`` is diagonal (5.17), e.g. the GE-21 design.

:class:`DiscreteFilterBank` runs one discretized generator on a batch of engines,
:class:`ScheduledFilterBank` one of a schedule of generators per engine. The analysis
functions follow the FDI toolboxes of the control literature (Varga's FDITOOLS): the fault
transfer of a generator, its structure (signature) matrix at steady state and over frequency,
its fault sensitivity condition and its fault-to-noise gap, from which the smallest detectable
fault of each component follows.
"""

from __future__ import annotations

from collections.abc import Sequence

import control
import numpy as np
import scipy.linalg

from fdigym.factorization import CoprimeFactors, frequency_response


def parity_vector_filter(factors: CoprimeFactors, J: control.StateSpace | None = None):
    """The GPV ``p = J [Dbar y - Nbar u_d]`` as a system with inputs ``[y; u_d]``.

    ``J`` (optional, stable and proper, p x p) weights the parity vector as in (6.1).
    """
    Dbar, Nbar = factors.Dbar, factors.Nbar
    # Dbar and Nbar share their state (A - F C); stack them without doubling it.
    base = control.ss(
        Dbar.A,
        np.hstack([Dbar.B, -np.asarray(Nbar.B)]),
        Dbar.C,
        np.hstack([Dbar.D, -np.asarray(Nbar.D)]),
    )
    return base if J is None else control.series(base, J)


def detection_filter(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, F: np.ndarray, E: np.ndarray | None = None
) -> control.StateSpace:
    """The detection filter of Beard and Jones, (5.13), as a system ``[y; u_d] -> e``."""
    A, B, C, F = (np.asarray(M, dtype=float) for M in (A, B, C, F))
    E = np.zeros((C.shape[0], B.shape[1])) if E is None else np.asarray(E, dtype=float)
    return control.ss(A - F @ C, np.hstack([F, B - F @ E]), -C, np.hstack([np.eye(len(C)), -E]))


def single_sensor_relation(
    plant: control.StateSpace, sensor: int, observer_poles: np.ndarray
) -> control.StateSpace:
    """Parity relation (5.8) testing sensor ``sensor``: inputs ``[y; u_d]``, one output.

    It is the left coprime factorization ``dbar_j y_j - nbar_j u_d`` of the plant's row
    ``sensor``, with an observer placed at ``observer_poles`` (distinct, stable): it involves
    that sensor and every actuator, and no other sensor.

    Raises
    ------
    ValueError
        If ``sensor`` is out of range or the row is not detectable with those poles.
    """
    A, B = np.asarray(plant.A, dtype=float), np.asarray(plant.B, dtype=float)
    C, E = np.asarray(plant.C, dtype=float), np.asarray(plant.D, dtype=float)
    p = C.shape[0]
    if not 0 <= sensor < p:
        raise ValueError(f"sensor={sensor!r} must be in 0..{p - 1}")
    Cj, Ej = C[sensor : sensor + 1], E[sensor : sensor + 1]
    Fj = control.place(A.T, Cj.T, observer_poles).T
    select = np.zeros((1, p))
    select[0, sensor] = 1.0
    return control.ss(
        A - Fj @ Cj, np.hstack([-Fj @ select, -(B - Fj @ Ej)]), Cj, np.hstack([select, -Ej])
    )


def decoupled_actuator_relations(gpv: control.StateSpace, Bn: np.ndarray) -> control.StateSpace:
    """Single-actuator relations (5.10) in the diagonal form (5.17)-(5.18).

    When the GPV generator satisfies ``J Nbar = B_n / (s + sigma)`` with ``B_n`` square and
    invertible (the GE-21 design, (6.3)), ``B_n^-1 p`` has ``B_n^-1 J Nbar = I / (s + sigma)``:
    its ``j``-th entry involves actuator ``j`` and no other, and every sensor.
    """
    Bn_inv = np.linalg.inv(np.asarray(Bn, dtype=float))
    return control.ss(gpv.A, gpv.B, Bn_inv @ np.asarray(gpv.C), Bn_inv @ np.asarray(gpv.D))


def fault_transfer(residual: control.StateSpace, plant: control.StateSpace):
    """The transfer from faults ``[a; s]`` (actuators (4.1), then sensors (4.2)) to residuals.

    An actuator fault moves the plant (``y = P (u_d + a)``); a sensor fault adds to ``y``.
    """
    p, m = plant.noutputs, plant.ninputs
    faults_to_v = control.ss(
        plant.A,
        np.hstack([plant.B, np.zeros((plant.nstates, p))]),
        np.vstack([plant.C, np.zeros((m, plant.nstates))]),
        np.block([[plant.D, np.eye(p)], [np.zeros((m, m + p))]]),
    )
    return control.series(faults_to_v, residual)


def signature_matrix(
    fault_tf: control.StateSpace, omegas: np.ndarray | None = None, rtol: float = 1e-6
) -> np.ndarray:
    """Structure matrix: ``S[i, j]`` is True when residual ``i`` responds to fault ``j``.

    With ``omegas=None`` the test is at steady state (``s = 0``); otherwise a response at any
    of the frequencies counts. Entries below ``rtol`` times the largest are structural zeros.
    """
    points = [0.0] if omegas is None else list(omegas)
    gain = np.max([np.abs(frequency_response(fault_tf, 1j * w)) for w in points], axis=0)
    return gain > rtol * gain.max()


def fault_sensitivity_condition(fault_tf: control.StateSpace, omegas: np.ndarray) -> float:
    """``min_j ||R_fj|| / max_j ||R_fj||`` with ``||.||`` the peak gain over ``omegas``.

    1 means every fault moves the residual equally; near 0, some fault barely shows.
    """
    peaks = np.max(
        [np.linalg.norm(frequency_response(fault_tf, 1j * w), axis=0) for w in omegas], axis=0
    )
    return float(peaks.min() / peaks.max())


def residual_covariance(
    residual: control.StateSpace,
    dt: float,
    measurement_std: np.ndarray,
    plant: control.StateSpace | None = None,
    process_std: np.ndarray | None = None,
) -> np.ndarray:
    """Stationary covariance of the sampled residual under white noise.

    ``measurement_std`` are the per-sample standard deviations of ``v = [y; u_d]`` (sensor and
    servo-sensor noise), passed through the ZOH-discretized generator; ``process_std`` (with
    ``plant``) is a white disturbance of that spectral density on the plant's states, whose
    continuous response through the generator adds its stationary covariance.
    """
    rd = residual.sample(dt, method="zoh")
    W = np.diag(np.asarray(measurement_std, dtype=float) ** 2)
    Ad, Bd, Cd, Dd = (np.asarray(M) for M in (rd.A, rd.B, rd.C, rd.D))
    P = scipy.linalg.solve_discrete_lyapunov(Ad, Bd @ W @ Bd.T) if Ad.size else np.zeros((0, 0))
    S = Cd @ P @ Cd.T + Dd @ W @ Dd.T
    if process_std is not None and np.any(process_std):
        if plant is None:
            raise ValueError("process_std needs the plant")
        n = plant.nstates
        w_to_v = control.ss(
            plant.A,
            np.eye(n),
            np.vstack([plant.C, np.zeros((plant.ninputs, n))]),
            np.zeros((plant.noutputs + plant.ninputs, n)),
        )
        chain = control.series(w_to_v, residual)
        Q = np.diag(np.asarray(process_std, dtype=float) ** 2)
        Bc = np.asarray(chain.B)
        Pc = scipy.linalg.solve_continuous_lyapunov(np.asarray(chain.A), -Bc @ Q @ Bc.T)
        S = S + np.asarray(chain.C) @ Pc @ np.asarray(chain.C).T
    return S


def fault_to_noise_gap(fault_tf: control.StateSpace, covariance: np.ndarray) -> np.ndarray:
    """Per fault, the steady-state residual shift of a unit bias in noise standard deviations.

    ``gap_j = sqrt(d_j^T S^+ d_j)`` with ``d_j`` the DC response to fault ``j`` and ``S`` the
    residual covariance (:func:`residual_covariance`). A bias of size ``b`` moves the
    residual by ``b * gap_j`` standard deviations (Mahalanobis), so ``z / gap_j`` is the
    smallest bias a ``z``-sigma test detects at steady state.
    """
    d = np.real(frequency_response(fault_tf, 0.0))
    Sinv = np.linalg.pinv(covariance)
    return np.sqrt(np.maximum(np.einsum("ij,ik,kj->j", d, Sinv, d), 0.0))


def smallest_detectable_fault(gap: np.ndarray, z: float = 5.0) -> np.ndarray:
    """The steady-state bias each component needs to move the residual ``z`` sigmas."""
    gap = np.asarray(gap, dtype=float)
    return np.where(gap > 0.0, z / np.where(gap > 0.0, gap, 1.0), np.inf)


class DiscreteFilterBank:
    """One LTI residual generator, discretized, running on a batch of engines.

    A continuous-time generator is discretized with a zero-order hold (``StateSpace.sample``,
    method ``"zoh"``): exact for inputs held between samples, as the plant's ``u_d`` is. A
    discrete-time generator must have the sample time ``dt`` and runs as it is. Each
    :meth:`step` maps the batch's inputs ``v (n, n_in)`` to outputs ``(n, n_out)`` with one
    matrix product per matrix, no Python loop over engines.

    Parameters
    ----------
    system : control.StateSpace
        Continuous-time generator, or discrete-time with sample time ``dt``.
    dt : float
        Sample time in seconds.
    n_engines : int
        Rows of the batch.
    """

    def __init__(self, system: control.StateSpace, dt: float, n_engines: int):
        if system.dt in (0, None):
            sysd = system.sample(dt, method="zoh")
        elif system.dt is True or not np.isclose(system.dt, dt):
            raise ValueError(f"discrete generator has dt={system.dt!r}, expected {dt!r}")
        else:
            sysd = system
        self.Ad_T = np.ascontiguousarray(np.asarray(sysd.A).T)
        self.Bd_T = np.ascontiguousarray(np.asarray(sysd.B).T)
        self.Cd_T = np.ascontiguousarray(np.asarray(sysd.C).T)
        self.Dd_T = np.ascontiguousarray(np.asarray(sysd.D).T)
        nz = self.Ad_T.shape[0]
        # State of the filter at rest for constant inputs v: z = (I - Ad)^-1 Bd v.
        self._rest = np.linalg.solve(np.eye(nz) - np.asarray(sysd.A), np.asarray(sysd.B)).T
        self.z = np.zeros((int(n_engines), nz))

    def reset(self, v0: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Start ``rows`` (all by default) at rest for the constant inputs ``v0``."""
        if rows is None:
            self.z = np.asarray(v0, dtype=float) @ self._rest
        else:
            self.z[rows] = np.asarray(v0, dtype=float) @ self._rest

    def output(self, v: np.ndarray, rows: np.ndarray | slice = slice(None)) -> np.ndarray:
        """Outputs of ``rows`` for inputs ``v`` at the current state, without advancing."""
        return self.z[rows] @ self.Cd_T + v @ self.Dd_T

    def step(self, v: np.ndarray) -> np.ndarray:
        """Outputs for this sample's inputs ``v``, then advance the state one sample."""
        out = self.z @ self.Cd_T + v @ self.Dd_T
        self.z = self.z @ self.Ad_T + v @ self.Bd_T
        return out


class ScheduledFilterBank:
    """Residual generators of one shape, one per node of a schedule, on a batch of engines:
    each row runs the generator of the node it is set to (:meth:`set_nodes`, at the start of
    its episode), with :class:`DiscreteFilterBank`'s discretization, rest state and timing.

    Parameters
    ----------
    systems : sequence of control.StateSpace
        One generator per node (equal numbers of states, inputs and outputs).
    dt : float
        Sample time in seconds.
    n_engines : int
        Rows of the batch (all at node 0 until set).
    """

    def __init__(self, systems: Sequence[control.StateSpace], dt: float, n_engines: int):
        banks = [DiscreteFilterBank(s, dt, 0) for s in systems]
        shapes = {(b.Ad_T.shape, b.Bd_T.shape, b.Cd_T.shape) for b in banks}
        if len(shapes) != 1:
            raise ValueError(f"scheduled generators differ in shape: {sorted(shapes)}")
        self._nodes = {
            name: np.stack([getattr(b, name) for b in banks])
            for name in ("Ad_T", "Bd_T", "Cd_T", "Dd_T", "_rest")
        }
        n = int(n_engines)
        self.node = np.zeros(n, dtype=np.int64)
        self._rows = {name: np.repeat(m[:1], n, axis=0) for name, m in self._nodes.items()}
        self.z = np.zeros((n, banks[0].Ad_T.shape[0]))

    def set_nodes(self, rows: np.ndarray, nodes: np.ndarray) -> None:
        """Run ``rows`` on the generators of ``nodes`` from now on."""
        self.node[rows] = nodes
        for name, m in self._nodes.items():
            self._rows[name][rows] = m[nodes]

    @staticmethod
    def _apply(x: np.ndarray, matrices: np.ndarray) -> np.ndarray:
        return np.matmul(x[:, None, :], matrices)[:, 0]

    def reset(self, v0: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Start ``rows`` (all by default) at rest for the constant inputs ``v0``."""
        rows = slice(None) if rows is None else rows
        self.z[rows] = self._apply(np.asarray(v0, dtype=float), self._rows["_rest"][rows])

    def output(self, v: np.ndarray, rows: np.ndarray | slice = slice(None)) -> np.ndarray:
        """Outputs of ``rows`` for inputs ``v`` at the current state, without advancing."""
        r = self._rows
        return self._apply(self.z[rows], r["Cd_T"][rows]) + self._apply(v, r["Dd_T"][rows])

    def step(self, v: np.ndarray) -> np.ndarray:
        """Outputs for this sample's inputs ``v``, then advance the state one sample."""
        r = self._rows
        out = self._apply(self.z, r["Cd_T"]) + self._apply(v, r["Dd_T"])
        self.z = self._apply(self.z, r["Ad_T"]) + self._apply(v, r["Bd_T"])
        return out
