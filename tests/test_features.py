"""The learned isolators' streams: warm-up, and innovation features whose fault-free law does
not depend on the configuration."""

import numpy as np
import pytest

from fdigym.agents.features import WindowStream, noise_gain, referenced_readings
from fdigym.envs.episodes import SHIFT_ENV_KWARGS
from fdigym.envs.ge21_env import simulate_observations
from fdigym.envs.innovation_features import (
    INNOVATION_FEATURES,
    SINE_PERIODS,
    TIME_CONSTANTS,
    InnovationStream,
)
from fdigym.envs.reference import REFERENCE_TIME
from fdigym.envs.task import Task

SCALES = len(TIME_CONSTANTS)
STALE = slice(3 + 9 * SCALES + 6 * len(SINE_PERIODS), INNOVATION_FEATURES - 1)


def features(options, env_kwargs=None, seed=1_000_003):
    kwargs = {**dict(env_kwargs or {}), "obs_mode": "raw", "observe_operating_point": True}
    obs = simulate_observations(len(options), seed=seed, options=options, **kwargs)
    stream = InnovationStream(Task.of(env_kwargs).config)
    stream.reset(len(options))
    out, ready = [], []
    for k in range(obs.shape[1]):
        x, r = stream.update(obs[:, k], np.full(len(options), k == 0))
        out.append(x[:, 0])
        ready.append(r)
    return np.stack(out, axis=1), np.stack(ready, axis=1)


def test_window_stream_is_ready_once_its_window_is_full():
    stream = WindowStream(4, 2)
    stream.reset(2)
    ready = [stream.update(np.ones((2, 2)), np.array([k == 0, k in (0, 5)]))[1] for k in range(8)]
    assert [r.tolist() for r in ready] == [[False, False]] * 3 + [[True, True]] * 2 + [
        [True, False]
    ] * 3


def test_referenced_windows_read_an_aged_open_loop_engine_as_a_new_one():
    # Before the reference, cnn-raw declared at its first full window in every fault-free
    # open-loop episode of an aged engine: the sensed outputs read off their trim from the start.
    bias = {"component": "N2", "shape": "bias", "magnitude": 0.02, "onset": 3.0}
    options = [
        {"operating_point": 6.0, "deterioration": age, "faults": faults}
        for age, faults in ((0.0, []), (0.9, []), (0.9, [bias]))
    ]
    obs = simulate_observations(3, seed=1_000_011, options=options, loop="open", obs_mode="raw")
    reference = int(round(REFERENCE_TIME / 0.02))
    referenced = referenced_readings("raw", Task({"loop": "open"}).config)
    assert referenced.tolist() == [True] * 3 + [False] * 3  # open loop: the outputs' trims
    assert referenced_readings("both").tolist() == [False] * 3 + [True] * 3 + [False] * 12
    stream = WindowStream(25, 6, referenced=referenced, reference_steps=reference)
    stream.reset(3)
    windows, ready = [], []
    for k in range(obs.shape[1]):
        x, r = stream.update(obs[:, k], np.full(3, k == 0))
        windows.append(x[:, -1].copy())
        ready.append(r.copy())
    x, ready = np.stack(windows, 1), np.stack(ready, 1)
    assert not ready[:, : reference - 1].any() and ready[:, reference - 1 :].all()
    # The aged engine's N2 sits far off its trim (in noise deviations) and its referenced
    # reading does not; the reference stays frozen, so the bias after onset stays in view.
    raw_offset = np.abs(obs[1, 40:140, 0].mean() - obs[0, 40:140, 0].mean())
    assert raw_offset > 3 * obs[0, 40:140, 0].std()
    sigma = x[0, 40:140, 0].std()
    assert np.abs(x[:2, 40:140, 0].mean(axis=1)).max() < 0.5 * sigma
    assert x[2, 200:, 0].mean() - x[1, 200:, 0].mean() > 10 * sigma
    np.testing.assert_array_equal(x[:, :, 3:], obs[:, :, 3:])  # actuators at their trim


def test_fault_free_innovation_features_have_one_law_in_either_configuration():
    options = [{"operating_point": op, "deterioration": 0.6, "faults": []} for op in (1.5, 5, 8)]
    reference = int(round(REFERENCE_TIME / 0.02))
    deviations = []
    for env_kwargs in (None, SHIFT_ENV_KWARGS):  # closed loop; open loop with twice the noise
        x, ready = features(options, env_kwargs)
        assert not ready[:, :reference].any() and ready[:, reference:].all()
        assert x.shape[-1] == INNOVATION_FEATURES and not x[:, :reference, :-1].any()
        late = x[:, reference + 500 :]  # 10 s after the reference: the weighted means settled
        means = late[..., : 3 + 3 * 3].reshape(-1, 12)  # eps and its 0.1, 0.3 and 1 s means
        deviations.append(means.std(axis=0))
        # The whitened innovation has unit deviation (3000 samples: within 0.07).
        np.testing.assert_allclose(deviations[-1][:3], 1.0, atol=0.07)
        assert not late[..., STALE].any()  # noisy readings never repeat
    # Its weighted means are z-scores up to the model's colour (N25's, from the new-engine
    # linearization, reaches 1.9 at 1 s), the same in both configurations (within 0.15).
    assert 0.8 < deviations[0].min() and deviations[0].max() < 2.0
    np.testing.assert_allclose(deviations[0], deviations[1], atol=0.15)


def test_a_stuck_sensor_fills_its_stale_feature_and_noise_free_readings_do_not():
    stuck = {"component": "N25", "shape": "stuck", "onset": 3.0}
    x, _ = features([{"operating_point": 6.0, "faults": [stuck]}])
    stale = x[0, :, STALE]
    # Readings are [N2, N25, PS3, WF36, STP48, A8]: N25 is the second.
    assert stale[:150].max() == 0 and np.all(stale[170:, 1] == 1.0)
    assert not stale[:, [0, 2, 3, 4, 5]].any()
    quiet, _ = features([{"operating_point": 9.0, "faults": []}], {"noise": None, "loop": "open"})
    assert not quiet[0, :, STALE].any()


def test_innovation_features_need_the_operating_point():
    stream = InnovationStream()
    stream.reset(1)
    with pytest.raises(ValueError, match="observe_operating_point=True"):
        stream.update(np.zeros((1, 6)), np.ones(1, bool))


def test_a_sine_fault_shows_at_its_period_in_the_demodulated_innovations():
    sine = {"component": "PS3", "shape": "sine", "magnitude": 0.004, "period": 2.0, "onset": 4.0}
    x, _ = features([{"operating_point": 6.0, "faults": [sine]}])
    start = 3 + 9 * SCALES
    demodulated = x[0, :, start : start + 6 * len(SINE_PERIODS)].reshape(-1, len(SINE_PERIODS), 6)
    energy = (demodulated**2).sum(axis=-1)  # (steps, periods): chi-square with 6 dof at rest
    before, after = energy[100:200].mean(axis=0), energy[500:].mean(axis=0)
    at = SINE_PERIODS.index(2.0)
    assert before.max() < 15 and after[at] > 10 * before[at] and after.argmax() == at


def test_noise_gain_brings_a_noisier_env_to_the_training_noise_only():
    quiet = Task({"noise": None}).config
    assert np.all(noise_gain("both") == 1.0) and np.all(noise_gain("raw", quiet) == 1.0)
    gain = noise_gain("both", Task(SHIFT_ENV_KWARGS).config)  # twice the default noise
    np.testing.assert_allclose(gain[:10], 0.5)  # readings, p1 p2 p3 and |p|
    np.testing.assert_allclose(gain[10:], 1.0)  # the GPV's angles
    noisy = Task({"noise": {"sensor": 0.008, "servo": 0.001}}).config
    stream = WindowStream(2, 6, noise_gain("raw", noisy))
    stream.reset(1)
    x, _ = stream.update(np.ones((1, 6)), np.ones(1, bool))
    np.testing.assert_allclose(x[0, -1], [0.25, 0.25, 0.25, 1, 1, 1])


def test_a_restarting_row_does_not_hold_back_the_others():

    rng = np.random.default_rng(0)
    obs = np.c_[rng.normal(scale=0.002, size=(3, 6)), np.full(3, 6.0)]
    together, alone = InnovationStream(), InnovationStream()
    together.reset(3)
    alone.reset(1)
    for k in range(60):
        x = obs + rng.normal(scale=0.002, size=obs.shape) * np.r_[np.ones(6), 0.0]
        restart = np.array([k == 0, k == 0, k in (0, 45)])  # row 2 restarts at sample 45
        mixed, _ = together.update(x, restart)
        single, _ = alone.update(x[:1], restart[:1])
        np.testing.assert_array_equal(mixed[0], single[0])
