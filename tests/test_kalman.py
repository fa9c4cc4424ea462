"""Kalman-filter baselines (fica, kalman-bank) and cusum-gpv."""

import numpy as np
import pytest
import scipy.linalg
from filterpy.kalman import KalmanFilter

from fdigym.baselines.kalman import (
    FICA,
    CusumGPV,
    KalmanBank,
    ScheduledKalmanBank,
    hypothesis_filters,
    noise_covariances,
    nominal_filter,
    scheduled_banks,
    steady_state_kalman,
)
from fdigym.envs.config import EnvConfig
from fdigym.envs.ge21_env import simulate_observations
from fdigym.envs.innovations import grid_nodes
from fdigym.envs.rollout import run_episodes
from fdigym.envs.task import Task
from fdigym.isolation import FalseAlarmSpec
from fdigym.residuals import DiscreteFilterBank, ScheduledFilterBank

SENSORS, ACTUATORS = ["N2", "N25", "PS3"], ["WF36", "STP48"]
# Open loop with the default noise: in closed loop a -10 % N2 bias makes the regulator drive
# the true N2 to +10 %, where the surrogate's nonlinearity turns the GPV towards PS3.
OPEN = {"loop": "open"}


def biases(components, seeds=4, magnitude=-0.10):
    fault = {"shape": "bias", "magnitude": magnitude, "onset": 2.0}
    return [
        {"operating_point": 9.0, "faults": [{"component": c, **fault}]}
        for c in components
        for _ in range(seeds)
    ]


def test_steady_state_gain_solves_the_riccati_equation():
    f = nominal_filter(EnvConfig())
    P = scipy.linalg.solve_discrete_are(f.F.T, f.H.T, f.Q, f.R)
    np.testing.assert_allclose(f.P, P, rtol=1e-6)
    np.testing.assert_allclose(f.K, P @ f.H.T @ np.linalg.inv(f.H @ P @ f.H.T + f.R), rtol=1e-6)


@pytest.mark.parametrize("which", [0, 1, 4])  # nominal, WF36-bias augmented, N25 dropped
def test_vectorized_and_filterpy_paths_agree(which):
    filters = [nominal_filter(EnvConfig()), *hypothesis_filters(EnvConfig())]
    f = filters[which]
    obs = simulate_observations(
        3, seed=3, steps=200, options=biases(["N25"], seeds=3, magnitude=0.02)
    )
    bank = DiscreteFilterBank(f.system, 0.02, 3)
    bank.reset(obs[:, 0].astype(float))
    vectorized = np.stack([bank.step(obs[:, k].astype(float)) for k in range(obs.shape[1])], 1)
    rest = np.asarray(bank._rest)  # the vectorized filter starts at rest for the first sample
    for i in range(3):
        kf = KalmanFilter(dim_x=f.F.shape[0], dim_z=f.H.shape[0], dim_u=3)
        kf.F, kf.B, kf.H, kf.Q, kf.R, kf.P = f.F, f.G, f.H, f.Q, f.R, f.P.copy()
        kf.x = obs[i, 0].astype(float) @ rest
        innovations = []
        for k in range(obs.shape[1]):
            y, u = obs[i, k, :3].astype(float), obs[i, k, 3:].astype(float)
            z = f.select @ y - f.D @ u
            innovations.append(z - f.H @ kf.x)
            kf.update(z)
            kf.predict(u=u)
        np.testing.assert_allclose(np.array(innovations), vectorized[i], atol=1e-10)


def test_kalman_bank_isolates_sensor_and_actuator_biases():
    result = run_episodes(
        KalmanBank(task=OPEN), biases(SENSORS + ACTUATORS), seed=5, env_kwargs=OPEN
    )
    assert list(result.outcome) == ["correct"] * 20


def test_cusum_gpv_isolates_sensor_biases():
    result = run_episodes(CusumGPV(task=OPEN), biases(SENSORS), seed=6, env_kwargs=OPEN)
    assert list(result.outcome) == ["correct"] * 12


def test_fica_detects_every_bias_and_isolates_the_sensors():
    result = run_episodes(
        FICA(task=OPEN), biases(SENSORS + ACTUATORS, seeds=3), seed=7, env_kwargs=OPEN
    )
    assert list(result.outcome[:9]) == ["correct"] * 9
    # FICA has no actuator hypothesis: it declares a sensor after the onset, never nothing.
    assert set(result.outcome[9:]) == {"wrong"}
    assert set(result.declared[9:]) <= set(SENSORS)
    assert np.all(result.delay[9:] >= 0)


def test_fica_misses_a_small_sensor_bias_the_state_absorbs():
    """A Kalman filter's state absorbs a constant sensor bias: FICA sees only the onset
    transient, so a bias of two noise sigmas mostly passes unseen."""
    small = biases(["PS3"], seeds=20, magnitude=-0.004)
    result = run_episodes(FICA(), small, seed=8)
    assert np.mean(result.outcome == "missed") > 0.5


@pytest.mark.parametrize("cls", [FICA, KalmanBank, ScheduledKalmanBank, CusumGPV])
def test_no_declarations_on_fault_free_defaults_at_the_target(cls):
    isolator = cls(task=Task(false_alarms=FalseAlarmSpec(rate=0.01)))
    result = run_episodes(isolator, [{"faults": []}] * 300, seed=321)
    # 300 fresh episodes at a 1 % target: more than 9 alarms has p < 0.002.
    assert np.mean(result.outcome != "correct_rejection") <= 0.03


def test_noise_covariances_follow_the_env_configuration():
    Q1, R1, dt = noise_covariances(EnvConfig())
    Q2, R2, _ = noise_covariances(
        Task({"noise": {"sensor": 0.004, "servo": 0.001, "process": 0.002}}).config
    )
    assert dt == 0.02
    np.testing.assert_allclose(np.diag(R2) - np.diag(R1), 0.004**2 - 0.002**2, rtol=1e-9)
    np.testing.assert_allclose(Q1, Q2)
    K, P, S = steady_state_kalman(
        np.array([[0.9]]), np.array([[1.0]]), np.array([[0.01]]), np.array([[0.04]])
    )
    assert 0 < K[0, 0] < 1 and S[0, 0] > 0.04


def test_scheduled_bank_at_op9_is_the_op9_bank():
    nodes = grid_nodes()
    op9 = [nominal_filter(EnvConfig()), *hypothesis_filters(EnvConfig())]
    for f, g in zip(
        scheduled_banks(EnvConfig.from_kwargs())[int(np.flatnonzero(nodes == 9.0)[0])],
        op9,
        strict=True,
    ):
        for name in ("K", "S", "F", "G", "H", "D"):
            np.testing.assert_allclose(getattr(f, name), getattr(g, name), rtol=1e-12, atol=1e-15)
    # Same thresholds, same episodes at OP9: the same declarations at the same samples.
    options = biases(SENSORS + ACTUATORS, seeds=2, magnitude=-0.03) + [{"faults": []}] * 4
    op9_bank = KalmanBank(task=OPEN)
    scheduled = ScheduledKalmanBank(task=OPEN, threshold=op9_bank.calibrate())
    a, b = (run_episodes(iso, options, seed=11, env_kwargs=OPEN) for iso in (op9_bank, scheduled))
    assert list(a.declared) == list(b.declared)
    np.testing.assert_array_equal(a.delay, b.delay)


def test_scheduled_filter_bank_runs_each_row_on_its_node():
    banks = scheduled_banks(EnvConfig.from_kwargs())
    systems = [bank[1].system for bank in banks]  # the WF36 hypothesis filter at each node
    nodes = np.array([0, 12, 32, 12])
    obs = simulate_observations(4, seed=4, steps=50).astype(float)
    scheduled = ScheduledFilterBank(systems, 0.02, 4)
    scheduled.set_nodes(np.arange(4), nodes)
    scheduled.reset(obs[:, 0])
    out = np.stack([scheduled.step(obs[:, k]) for k in range(obs.shape[1])], 1)
    for i, node in enumerate(nodes):
        alone = DiscreteFilterBank(systems[node], 0.02, 1)
        alone.reset(obs[i : i + 1, 0])
        expected = np.stack([alone.step(obs[i : i + 1, k])[0] for k in range(obs.shape[1])])
        np.testing.assert_allclose(out[i], expected, rtol=1e-12, atol=1e-15)


def test_scheduled_bank_needs_the_operating_point_and_names_the_kwarg():
    iso = ScheduledKalmanBank(threshold=np.ones(7))
    iso.reset(2)
    with pytest.raises(ValueError, match="observe_operating_point=True"):
        iso.act(np.zeros((2, 6)), np.ones(2, dtype=bool))
