"""The generalized parity space: coprime factors, the GPV filter, the GE-21 design (C2, C3,
C6, C7), parity relations, voting and the residual analysis."""

import control
import numpy as np
import pytest

from fdigym.benchmarks.reproduce import TABLE_6_1, paper_ramp
from fdigym.envs import gps_design as g
from fdigym.envs.ge21 import COMPONENTS, GE21Engine, linear_model_op9
from fdigym.envs.paper_tables import ACTUATORS_6_2, ACTUATORS_6_3, TABLE_6_2, TABLE_6_3
from fdigym.factorization import bezout_residual, doubly_coprime_factors, frequency_response
from fdigym.faults import parse_faults
from fdigym.parity import line_angles, plane_angles
from fdigym.residuals import (
    DiscreteFilterBank,
    detection_filter,
    fault_sensitivity_condition,
    fault_to_noise_gap,
    fault_transfer,
    parity_vector_filter,
    residual_covariance,
    signature_matrix,
    smallest_detectable_fault,
)
from fdigym.voting import decode, nameable_faults

# Sensor rows of Tables 6.2/6.3 (identical in both tables to 0.1 deg).
OMEGAS = np.logspace(-3, 3, 31)


def random_plant(rng, n=3, m=2, p=2, feedthrough=True):
    A = rng.normal(size=(n, n)) + 0.5 * np.eye(n)  # often unstable: factors must stabilize
    B, C = rng.normal(size=(n, m)), rng.normal(size=(p, n))
    E = rng.normal(size=(p, m)) if feedthrough else np.zeros((p, m))
    return control.ss(A, B, C, E)


@pytest.mark.parametrize("seed", range(5))
def test_bezout_identity_on_random_plants(seed):
    plant = random_plant(np.random.default_rng(seed))
    factors = doubly_coprime_factors(
        plant, state_feedback_poles=[-1, -2, -3], observer_poles=[-4, -5, -6]
    )
    assert bezout_residual(factors, OMEGAS) < 1e-9
    for w in (0.1, 1.0, 10.0):
        s = 1j * w
        P = frequency_response(plant, s)
        left = np.linalg.solve(
            frequency_response(factors.Dbar, s), frequency_response(factors.Nbar, s)
        )
        right = frequency_response(factors.N, s) @ np.linalg.inv(frequency_response(factors.D, s))
        np.testing.assert_allclose(left, P, atol=1e-9)
        np.testing.assert_allclose(right, P, atol=1e-9)


def test_bezout_identity_on_the_ge21():
    assert bezout_residual(g.ge21_factors(), OMEGAS) < 1e-9


def test_factorization_refuses_unstabilizing_gains():
    plant = control.ss([[1.0]], [[1.0]], [[1.0]], [[0.0]])
    with pytest.raises(ValueError, match="A - F C is not stable"):
        doubly_coprime_factors(plant, K=[[2.0]], F=[[0.5]])
    with pytest.raises(ValueError, match="K has shape"):
        doubly_coprime_factors(plant, K=np.zeros((2, 2)), F=[[2.0]])


@pytest.mark.parametrize("seed", range(3))
def test_detection_filter_equals_the_gpv_when_e_is_zero(seed):
    plant = random_plant(np.random.default_rng(seed), feedthrough=False)
    F = control.place(plant.A.T, plant.C.T, [-2, -3, -4]).T
    factors = doubly_coprime_factors(plant, K=control.place(plant.A, plant.B, [-1, -2, -3]), F=F)
    gpv, det = parity_vector_filter(factors), detection_filter(plant.A, plant.B, plant.C, F)
    for w in OMEGAS:
        np.testing.assert_allclose(
            frequency_response(det, 1j * w), frequency_response(gpv, 1j * w), atol=1e-10
        )


def test_ge21_gpv_filter_has_the_forms_6_3_and_6_4():
    gpv = g.gpv_filter()
    assert gpv.nstates == 3
    for w in (0.0, 0.5, 5.0, 50.0):
        s = 1j * w
        H = frequency_response(gpv, s)
        np.testing.assert_allclose(H[:, 3:], -g.B_N / (s + g.SIGMA), atol=1e-12)  # -J Nbar
        np.testing.assert_allclose(H[:, :3], g.E_D + g.B_D / (s + g.SIGMA), atol=1e-12)


def test_c2_reference_directions_reproduce_table_6_1():
    R = g.REFERENCE_DIRECTIONS
    angles = np.degrees(line_angles(R.T, R))
    np.testing.assert_allclose(angles, TABLE_6_1, atol=1.5)


def simulate(fault_dicts, op=9.0, duration=10.0, dt=0.02):
    """Open-loop, noise-free engine at constant inputs, with the GE-21 GPV filter: p (T, 3)."""
    engine = GE21Engine(1, dt=dt)
    engine.reset(operating_point=op, faults=[parse_faults(fault_dicts, COMPONENTS)])
    bank = DiscreteFilterBank(g.gpv_filter(), dt, 1)
    u_d = np.zeros((1, 3))
    y, u = engine.readings(u_d)
    bank.reset(np.hstack([y, u]))
    out = []
    for _ in range(int(round(duration / dt))):
        out.append(bank.step(np.hstack([y, u]))[0])
        y, u = engine.step(u_d)
    return np.array(out)


def test_c6_no_fault_gpv_magnitude_below_1e_4():
    assert np.linalg.norm(simulate([]), axis=1).max() < 1e-4


@pytest.mark.parametrize("magnitude,column", [(-0.05, 0), (-0.10, 1)])
@pytest.mark.parametrize("component", ["WF36", "STP48", "N2", "N25", "PS3"])
def test_c3_c6_steady_state_angles_and_magnitudes(component, magnitude, column):
    p = simulate(paper_ramp(component, magnitude))[-1]
    angles = np.degrees(line_angles(p, g.REFERENCE_DIRECTIONS))
    expected, size = (TABLE_6_2 if column == 0 else TABLE_6_3)[component]
    np.testing.assert_allclose(angles, expected, atol=2.0)
    assert 0.5 < np.linalg.norm(p) / size < 2.0


@pytest.mark.parametrize("magnitude,table", [(-0.05, ACTUATORS_6_2), (-0.10, ACTUATORS_6_3)])
def test_c6_a8_magnitude_within_factor_2(magnitude, table):
    p = simulate(paper_ramp("A8", magnitude))[-1]
    assert 0.5 < np.linalg.norm(p) / table["A8"][1] < 2.0


def nearest_fraction(component, use_planes):
    """Fraction of the active samples whose nearest reference is the true component."""
    p = simulate(
        [{"component": component, "shape": "sine", "magnitude": 0.10, "onset": 1.0, "period": 2.0}]
    )[100:]
    angles = line_angles(p, g.REFERENCE_DIRECTIONS)
    if use_planes:
        angles[:, 3:5] = plane_angles(p, g.SENSOR_PLANES)
    size = np.linalg.norm(p, axis=1)
    busy = size > 0.3 * size.max()  # away from the zero crossings of the GPV
    return np.mean(np.argmin(angles[busy], axis=1) == COMPONENTS.index(component))


@pytest.mark.parametrize("component", ["WF36", "STP48", "PS3"])
def test_c7_steady_state_direction_isolates_sine_faults(component):
    assert nearest_fraction(component, use_planes=False) > 0.95


@pytest.mark.parametrize("component", ["N2", "N25"])
def test_c7_direction_fails_and_planes_isolate_sine_sensor_faults(component):
    assert nearest_fraction(component, use_planes=False) < 0.6
    assert nearest_fraction(component, use_planes=True) > 0.95


def test_voting_relations_have_the_structure_of_sec_5_4_1():
    faults = fault_transfer(g.voting_relations(), linear_model_op9())
    np.testing.assert_array_equal(signature_matrix(faults), g.VOTING_STRUCTURE)
    np.testing.assert_array_equal(signature_matrix(faults, OMEGAS), g.VOTING_STRUCTURE)


def test_voting_logic_names_single_and_the_double_failures():
    named = nameable_faults(g.VOTING_STRUCTURE)
    for c in range(6):
        assert (c,) in named
        assert decode(g.VOTING_STRUCTURE, np.array(named[(c,)])).nonzero()[0].tolist() == [c]
    # Sec. 5.4.1: pbar_2 = 0 and the other five violated -> sensors 1 and 3 both failed.
    pattern = np.array([1, 0, 1, 1, 1, 1], dtype=bool)
    assert decode(g.VOTING_STRUCTURE, pattern).nonzero()[0].tolist() == [3, 5]
    assert {(0, 1), (0, 2), (1, 2), (3, 4), (3, 5), (4, 5)} <= set(named)
    # An actuator with a sensor violates all six: not nameable.
    assert (0, 3) not in named
    assert not decode(g.VOTING_STRUCTURE, np.array([1, 0, 1, 0, 0, 1], dtype=bool)).any()


def test_hermite_sensor_form_is_lower_triangular():
    faults = fault_transfer(g.hermite_sensor_filter(), linear_model_op9())
    sensors = signature_matrix(faults, OMEGAS)[:, 3:]
    np.testing.assert_array_equal(sensors, np.tril(np.ones((3, 3), dtype=bool)))


def test_diagonal_actuator_form():
    faults = fault_transfer(g.diagonal_actuator_filter(), linear_model_op9())
    for w in (0.0, 1.0, 10.0):
        np.testing.assert_allclose(
            frequency_response(faults, 1j * w)[:, :3], np.eye(3) / (1j * w + g.SIGMA), atol=1e-12
        )


def test_sensor_planes_contain_the_steady_state_sensor_directions():
    angles = plane_angles(g.B_S[:, :2].T, g.SENSOR_PLANES)
    assert angles[0, 0] < 1e-9 and angles[1, 1] < 1e-9


def test_residual_covariance_matches_a_simulation():
    dt, std = 0.02, np.array([0.002, 0.002, 0.003, 0.001, 0.001, 0.001])
    S = residual_covariance(g.gpv_filter(), dt, std)
    rng = np.random.default_rng(0)
    bank = DiscreteFilterBank(g.gpv_filter(), dt, 4000)
    bank.reset(np.zeros((4000, 6)))
    for _ in range(100):
        p = bank.step(std * rng.standard_normal((4000, 6)))
    np.testing.assert_allclose(np.cov(p.T), S, rtol=0.1, atol=0.05 * np.abs(S).max())


def test_fault_to_noise_gap_and_smallest_detectable_fault():
    faults = fault_transfer(g.gpv_filter(), linear_model_op9())
    quiet = residual_covariance(g.gpv_filter(), 0.02, np.full(6, 0.001))
    loud = residual_covariance(g.gpv_filter(), 0.02, np.full(6, 0.004))
    gap_quiet, gap_loud = fault_to_noise_gap(faults, quiet), fault_to_noise_gap(faults, loud)
    np.testing.assert_allclose(gap_quiet, 4 * gap_loud, rtol=1e-9)
    sdf = smallest_detectable_fault(gap_quiet, z=5.0)
    assert np.all(sdf > 0) and np.all(sdf < 0.1)
    assert 0 < fault_sensitivity_condition(faults, OMEGAS) <= 1
    with_process = residual_covariance(
        g.gpv_filter(), 0.02, np.full(6, 0.001), linear_model_op9(), np.full(2, 0.01)
    )
    assert np.trace(with_process) > np.trace(quiet)
