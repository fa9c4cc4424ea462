"""The GE-21 surrogate: Table 3.2 at OP9 (C1), stable trims, calibration targets C3-C6 of the
static steady-state GPV, integration, batching, noise, deterioration and the safe envelope."""

import numpy as np
import pytest

from fdigym.envs import ge21
from fdigym.envs.calibration import calibration_report, static_gpv
from fdigym.envs.ge21 import GE21Engine, SurrogateParameters
from fdigym.envs.gps_design import REFERENCE_DIRECTIONS, steady_state_gpv
from fdigym.envs.noise import NoiseConfig
from fdigym.envs.paper_tables import ACTUATORS_6_2, ACTUATORS_6_3, TABLE_6_4, TABLE_6_5_DIAGONAL
from fdigym.faults import parse_faults
from fdigym.parity import line_angles


def degrees_to_references(gpv):
    return np.degrees(line_angles(gpv, REFERENCE_DIRECTIONS))


def jacobian(op=9.0, h=1e-5):
    p = SurrogateParameters.at(op)
    x0, u0 = ge21.steady_state(p, np.zeros((1, 3))), np.zeros((1, 3))

    def f(x, u):
        return np.concatenate([ge21.state_derivative(p, x, u), ge21.outputs(p, x, u)], axis=1)[0]

    cols = []
    for k in range(5):
        dx, du = np.zeros((1, 2)), np.zeros((1, 3))
        (dx if k < 2 else du)[0, k if k < 2 else k - 2] = h
        cols.append((f(x0 + dx, u0 + du) - f(x0 - dx, u0 - du)) / (2 * h))
    J = np.column_stack(cols)
    return J[:2, :2], J[:2, 2:], J[2:, :2], J[2:, 2:]


def test_c1_jacobian_at_op9_trim_is_table_3_2():
    A, B, C, E = jacobian()
    for got, table in ((A, ge21.A_OP9), (B, ge21.B_OP9), (C, ge21.C_OP9), (E, ge21.E_OP9)):
        np.testing.assert_allclose(got, table, atol=1e-6, rtol=0)


def test_calibration_report_meets_every_target():
    rows = calibration_report()
    assert {r["target"] for r in rows} == {"C1", "C3", "C4", "C5", "C6"}
    assert all(r["met"] for r in rows), [r for r in rows if not r["met"]]


def test_linear_model_is_table_3_2():
    sys = ge21.linear_model_op9()
    np.testing.assert_array_equal(sys.A, ge21.A_OP9)
    np.testing.assert_allclose(np.linalg.eigvals(sys.A), [-2.74, -2.53], atol=0.01)


@pytest.mark.parametrize("deterioration", [0.0, 1.0])
def test_every_trim_in_the_envelope_is_a_stable_equilibrium(deterioration):
    ops = np.linspace(ge21.OP_MIN, ge21.OP_MAX, 33)
    p = SurrogateParameters.at(ops, deterioration)
    x = ge21.steady_state(p, np.zeros((len(ops), 3)))
    np.testing.assert_allclose(ge21.state_derivative(p, x, np.zeros((len(ops), 3))), 0, atol=1e-12)
    jac = p.A - 2 * p.kappa[:, :, None] * np.eye(2) * x[:, :, None]
    assert np.all(np.linalg.eigvals(jac).real < -0.5)


def test_states_anywhere_in_the_range_have_a_stable_jacobian():
    ops = np.repeat(np.linspace(1, 9, 9), 4)
    corners = np.tile([[-1, -1], [-1, 1], [1, -1], [1, 1]], (9, 1)).astype(float)
    p = SurrogateParameters.at(ops, 1.0)
    jac = p.A - 2 * p.kappa[:, :, None] * np.eye(2) * corners[:, :, None]
    assert np.all(np.linalg.eigvals(jac).real < 0)


def test_dc_gain_for_small_inputs_matches_table_3_2():
    p = SurrogateParameters.at(9.0)
    h = 1e-4
    gain = np.empty((3, 3))
    for i in range(3):
        u = np.zeros((2, 3))
        u[0, i], u[1, i] = h, -h
        pp = SurrogateParameters.at([9.0, 9.0])
        y = ge21.outputs(pp, ge21.steady_state(pp, u), u)
        gain[:, i] = (y[0] - y[1]) / (2 * h)
    expected = ge21.C_OP9 @ np.linalg.solve(-ge21.A_OP9, ge21.B_OP9) + ge21.E_OP9
    np.testing.assert_allclose(gain, expected, atol=1e-7)
    assert p.A.shape == (1, 2, 2)


@pytest.mark.parametrize("table,magnitude", [(ACTUATORS_6_2, -0.05), (ACTUATORS_6_3, -0.10)])
@pytest.mark.parametrize("component", ["WF36", "STP48"])
def test_c3_actuator_steady_state_angles_within_2_deg(table, magnitude, component):
    angles = degrees_to_references(static_gpv(9.0, component, magnitude))
    np.testing.assert_allclose(angles, table[component][0], atol=2.0)


@pytest.mark.parametrize("magnitude,expected", sorted(TABLE_6_4.items()))
def test_c4_a8_angle_grows_with_the_bias_as_table_6_4(magnitude, expected):
    angle = degrees_to_references(static_gpv(9.0, "A8", magnitude))[2]
    assert angle == pytest.approx(expected, abs=8.0)


def test_c4_a8_angle_is_monotone_in_the_bias():
    angles = [degrees_to_references(static_gpv(9.0, "A8", -m))[2] for m in (0.01, 0.02, 0.05, 0.1)]
    assert np.all(np.diff(angles) > 0)


@pytest.mark.parametrize("component,expected", sorted(TABLE_6_5_DIAGONAL.items()))
def test_c5_diagonal_angles_halfway_between_op8_and_op9(component, expected):
    angles = degrees_to_references(static_gpv(8.5, component, -0.05))
    assert angles[ge21.COMPONENTS.index(component)] == pytest.approx(expected, abs=3.0)


@pytest.mark.parametrize("table,magnitude", [(ACTUATORS_6_2, -0.05), (ACTUATORS_6_3, -0.10)])
@pytest.mark.parametrize("component", ["WF36", "STP48", "A8"])
def test_c6_gpv_magnitudes_within_factor_2_of_tables(table, magnitude, component):
    size = np.linalg.norm(static_gpv(9.0, component, magnitude))
    assert 0.5 < size / table[component][1] < 2.0


def run(engine, steps, u_d=None):
    u_d = np.zeros((engine.n_engines, 3)) if u_d is None else u_d
    ys = [engine.readings(u_d)[0]]
    for _ in range(steps):
        ys.append(engine.step(u_d)[0])
    return np.array(ys)


def test_no_fault_stays_at_trim_with_gpv_below_1e_4():
    engine = GE21Engine(3)
    engine.reset(operating_point=[9.0, 8.5, 3.0])
    y = run(engine, 500)
    assert np.abs(steady_state_gpv(y, np.zeros(3))).max() < 1e-4


def test_simulated_a8_ramp_settles_on_the_static_steady_state():
    engine = GE21Engine(1, dt=0.02)
    faults = parse_faults(
        [{"component": "A8", "shape": "ramp", "magnitude": -0.1, "onset": 1.0, "ramp_time": 1.0}],
        ge21.COMPONENTS,
    )
    engine.reset(operating_point=9.0, faults=[faults])
    y = run(engine, 500)[-1]
    gpv = steady_state_gpv(y, np.zeros((1, 3)))[0]
    np.testing.assert_allclose(gpv, static_gpv(9.0, "A8", -0.1), atol=1e-7)


def test_rk4_matches_a_fine_reference_integration():
    faults = parse_faults(
        [{"component": "WF36", "shape": "sine", "magnitude": 0.1, "onset": 0.0, "period": 2.0}],
        ge21.COMPONENTS,
    )
    coarse, fine = GE21Engine(1, dt=0.02), GE21Engine(1, dt=0.02, substeps=20)
    for engine in (coarse, fine):
        engine.reset(faults=[faults])
    np.testing.assert_allclose(run(coarse, 200), run(fine, 200), atol=1e-7)


def test_a_batch_equals_single_engines():
    ops = [9.0, 8.5, 5.0, 1.0]
    specs = [
        [{"component": "A8", "shape": "bias", "magnitude": -0.05, "onset": 0.5}],
        [{"component": "N2", "shape": "sine", "magnitude": 0.1, "onset": 0.2, "period": 2.0}],
        [],
        [
            {"component": "WF36", "shape": "stuck", "onset": 0.1},
            {"component": "PS3", "shape": "drift", "rate": 0.05, "onset": 0.3},
        ],
    ]
    faults = [parse_faults(s, ge21.COMPONENTS) for s in specs]
    u_d = np.tile([0.01, -0.02, 0.005], (4, 1))
    batch = GE21Engine(4)
    batch.reset(operating_point=ops, deterioration=[0, 0.5, 1, 0], faults=faults)
    together = run(batch, 100, u_d)
    for i in range(4):
        single = GE21Engine(1)
        single.reset(operating_point=ops[i], deterioration=[0, 0.5, 1, 0][i], faults=[faults[i]])
        # Equal to rounding: vectorized reductions may sum in another order (1 ulp).
        np.testing.assert_allclose(
            run(single, 100, u_d[i : i + 1])[:, 0], together[:, i], rtol=1e-12, atol=1e-15
        )


def test_resetting_some_engines_leaves_the_others_alone():
    engine = GE21Engine(2)
    engine.reset()
    engine.reset(
        [1],
        operating_point=5.0,
        faults=[
            parse_faults(
                [{"component": "N25", "shape": "bias", "magnitude": 0.1, "onset": 0.0}],
                ge21.COMPONENTS,
            )
        ],
    )
    y = run(engine, 10)
    np.testing.assert_array_equal(y[:, 0], 0.0)
    np.testing.assert_allclose(y[:, 1, 1], 0.1)
    assert engine.operating_point.tolist() == [9.0, 5.0]


def test_same_seed_same_noise_and_noise_has_the_configured_size():
    noise = NoiseConfig(sensor=[0.001, 0.002, 0.003], servo=0.002, process=0.0)
    runs = []
    for _ in range(2):
        engine = GE21Engine(2000, noise=noise, seed=7)
        engine.reset()
        runs.append(engine.step(np.zeros((2000, 3))))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_allclose(runs[0][0].std(axis=0), noise.sensor, rtol=0.06)
    np.testing.assert_allclose(runs[0][1].std(axis=0), noise.servo, rtol=0.06)
    assert NoiseConfig().is_zero and not noise.is_zero


def test_process_disturbance_moves_the_rotors():
    engine = GE21Engine(500, noise=NoiseConfig(process=0.01), seed=1)
    engine.reset()
    y = run(engine, 100)
    assert 1e-4 < y[-1, :, :2].std() < 1e-2


def test_deterioration_moves_trims_and_dynamics():
    new, aged = SurrogateParameters.at(9.0, 0.0), SurrogateParameters.at(9.0, 1.0)
    assert not np.allclose(np.linalg.eigvals(new.A[0]), np.linalg.eigvals(aged.A[0]))
    engine = GE21Engine(1)
    engine.reset(deterioration=1.0)
    y, _ = engine.readings(np.zeros((1, 3)))
    assert np.abs(y).max() > 5e-3
    assert np.abs(steady_state_gpv(y, np.zeros(3))).max() > 1e-4


@pytest.mark.parametrize("bad", [0.5, 9.5, float("nan"), [9.0, 12.0]])
def test_bad_operating_points_are_refused(bad):
    with pytest.raises(ValueError, match="operating_point"):
        SurrogateParameters.at(bad)


@pytest.mark.parametrize(
    "kwargs,needle",
    [({"sensor": -1.0}, "sensor"), ({"servo": [0.1, float("inf"), 0]}, "servo")],
)
def test_bad_noise_is_refused(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        NoiseConfig(**kwargs)


def test_bad_engine_arguments_are_refused():
    with pytest.raises(ValueError, match="dt"):
        GE21Engine(1, dt=0.0)
    with pytest.raises(ValueError, match="n_engines"):
        GE21Engine(0)
    with pytest.raises(ValueError, match="deterioration"):
        GE21Engine(1).reset(deterioration=2.0)


@pytest.mark.parametrize("loop_input", [0.0, 1.0, -1.0])
def test_extreme_faults_stay_finite_and_in_range(loop_input):
    specs = []
    for c in ge21.COMPONENTS:
        specs += [
            [{"component": c, "shape": "dead", "onset": 0.1}],
            [{"component": c, "shape": "bias", "magnitude": 2.0, "onset": 0.1}],
            [{"component": c, "shape": "bias", "magnitude": -2.0, "onset": 0.1}],
            [{"component": c, "shape": "drift", "rate": 5.0, "onset": 0.1}],
        ]
    specs.append([{"component": c, "shape": "dead", "onset": 0.0} for c in ge21.COMPONENTS])
    ops = np.resize(np.linspace(1, 9, 9), len(specs))
    engine = GE21Engine(len(specs), noise=NoiseConfig(0.01, 0.01, 0.01), seed=0)
    engine.reset(
        operating_point=ops,
        deterioration=1.0,
        faults=[parse_faults(s, ge21.COMPONENTS) for s in specs],
    )
    y = run(engine, 300, np.full((len(specs), 3), loop_input))
    assert np.all(np.isfinite(y)) and np.all(np.abs(y) <= 1.0)
    assert np.all(np.isfinite(engine.x)) and np.all(np.abs(engine.x) <= 1.0)
