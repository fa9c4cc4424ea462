"""The Gymnasium environments fdigym/GE21-v0, fdigym/GE21Paper-v0 and the native vector env."""

import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import fdigym  # noqa: F401
from fdigym.envs.ge21_env import GE21Env, GE21VectorEnv, simulate_observations

NO_NOISE = {"noise": None}
WF36_BIAS = {"component": "WF36", "shape": "bias", "magnitude": -0.05, "onset": 1.0}


@pytest.mark.parametrize("obs_mode", ["raw", "gpv", "both", "innovations"])
def test_gymnasium_check_env_passes_without_warnings(obs_mode):
    env = gym.make("fdigym/GE21-v0", obs_mode=obs_mode)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=True)
    shapes = {"raw": (6,), "gpv": (12,), "both": (18,), "innovations": (85,)}
    assert env.observation_space.shape == shapes[obs_mode]


@pytest.mark.parametrize("obs_mode", ["raw", "gpv", "both", "innovations"])
def test_stable_baselines3_check_env_passes_without_warnings(obs_mode):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(GE21Env(obs_mode=obs_mode), warn=True)


def rollout(env, seed, options=None, actions=None, steps=None):
    obs, info = env.reset(seed=seed, options=options)
    out = [obs]
    for k in range(steps or 10**9):
        action = 0 if actions is None else actions(k, obs)
        obs, reward, terminated, truncated, info = env.step(action)
        out.append(obs)
        if terminated or truncated:
            break
    return np.array(out), info


def test_same_seed_gives_bit_identical_episodes():
    env = gym.make("fdigym/GE21-v0", obs_mode="both")
    a, info_a = rollout(env, 11, steps=300)
    b, info_b = rollout(env, 11, steps=300)
    c, _ = rollout(env, 12, steps=300)
    np.testing.assert_array_equal(a, b)
    assert info_a == info_b and not np.array_equal(a, c)


def test_forced_options_produce_exactly_the_requested_fault():
    env = gym.make("fdigym/GE21-v0", **NO_NOISE, loop="open")
    fault = {"component": "PS3", "shape": "bias", "magnitude": -0.05, "onset": 1.0}
    obs, info = env.reset(seed=0, options={"operating_point": 8.5, "faults": [fault]})
    assert info["faults"] == [fault] and info["operating_point"] == 8.5
    assert not info["fault_active"]
    for _ in range(50):
        obs, *_, info = env.step(0)
    assert info["t"] == pytest.approx(1.0) and info["fault_active"]
    np.testing.assert_allclose(obs, [0, 0, -0.05, 0, 0, 0], atol=1e-7)
    _, info = env.reset(seed=0, options={"faults": []})
    assert info["faults"] == []


def test_paper_preset():
    env = gym.make("fdigym/GE21Paper-v0")
    seen = set()
    for seed in range(40):
        _, info = env.reset(seed=seed)
        (fault,) = info["faults"]
        assert info["operating_point"] == 9.0
        assert fault["shape"] == "ramp" and fault["onset"] == 1.0 and fault["ramp_time"] == 1.0
        assert fault["magnitude"] in (-0.05, -0.10)
        seen.add(fault["component"])
    assert len(seen) == 6
    traj, info = rollout(env, 0)
    assert len(traj) == 501 and info["outcome"] == "missed"
    np.testing.assert_array_equal(traj[:50], 0.0)  # noise free, at trim before the onset


def test_rewards_and_outcomes():
    env = gym.make("fdigym/GE21-v0", **NO_NOISE, episode_seconds=3.0)
    forced = {"operating_point": 9.0, "faults": [WF36_BIAS]}
    _, info = rollout(env, 0, forced, lambda k, o: 1 if k == 74 else 0)
    assert info["outcome"] == "correct" and info["declared"] == "WF36"
    assert info["delay"] == pytest.approx(0.48)  # declared on the observation at t = 1.48 s
    _, info = rollout(env, 0, forced, lambda k, o: 3 if k == 74 else 0)
    assert info["outcome"] == "wrong" and info["declared"] == "A8"
    _, info = rollout(env, 0, forced, lambda k, o: 1 if k == 10 else 0)
    assert info["outcome"] == "false_alarm" and info["delay"] is None
    env.reset(seed=0, options=forced)
    rewards = [env.step(0)[1] for _ in range(150)]
    assert rewards[:49] == [0.0] * 49
    assert rewards[60] == pytest.approx(-0.0005) and rewards[-1] == pytest.approx(-1.0005)
    _, info = rollout(env, 0, {"faults": []})
    assert info["outcome"] == "correct_rejection"
    custom = gym.make("fdigym/GE21-v0", **NO_NOISE, reward_correct=5.0)
    custom.reset(seed=0, options=forced)
    for _ in range(60):
        custom.step(0)
    assert custom.step(1)[1] == 5.0


def test_bayes_risk_return_is_minus_the_risk_of_the_outcomes():
    costs = {"delay_cost": 0.3, "false_alarm_cost": 7.0, "wrong_cost": 2.0}
    env = gym.make("fdigym/GE21-v0", episode_seconds=6.0, bayes_risk=costs)
    risk = env.unwrapped.config.bayes_risk
    dt = env.unwrapped.config.dt
    for k, (onset, action, at) in enumerate(
        [(2.0, 1, 150), (2.0, 4, 200), (3.0, 2, 40), (1.5, 0, None), (None, 0, None)]
    ):
        faults = [] if onset is None else [{**WF36_BIAS, "onset": onset}]
        env.reset(seed=k, options={"operating_point": 5.0, "faults": faults})
        total, step = 0.0, 0
        while True:
            obs, reward, terminated, truncated, info = env.step(action if step == at else 0)
            total, step = total + reward, step + 1
            if terminated or truncated:
                break
        delay = np.nan if info["delay"] is None else info["delay"]
        expected = risk.episode_risks(
            [info["outcome"]], [delay], [np.inf if onset is None else onset], [info["t"]]
        )[0]
        # The loss is charged per sample: within one sample's delay cost of the exposure.
        assert -total == pytest.approx(expected, abs=costs["delay_cost"] * dt + 1e-9)
    assert [risk.risk(o, 0.0) for o in ("correct", "wrong", "false_alarm")] == [0.0, 2.0, 7.0]


def test_innovations_mode_is_the_innovation_stream_of_raw_readings():
    from fdigym.envs.innovation_features import InnovationStream
    from fdigym.envs.task import Task

    kwargs = {"deterioration": (0, 1), "episode_seconds": 4.0}
    venv = GE21VectorEnv(num_envs=6, obs_mode="innovations", **kwargs)
    raw = GE21VectorEnv(num_envs=6, observe_operating_point=True, **kwargs)
    stream = InnovationStream(Task(kwargs).config)
    stream.reset(6)
    obs, _ = venv.reset(seed=40)
    readings, _ = raw.reset(seed=40)
    restart = np.ones(6, dtype=bool)
    watch = np.zeros(6, dtype=np.int64)
    for _ in range(150):
        features, ready = stream.update(readings, restart)
        np.testing.assert_array_equal(obs, features[:, 0])
        restart[:] = False
        obs = venv.step(watch)[0]
        readings = raw.step(watch)[0]
    assert ready.all() and np.abs(obs[:, :-1]).max() > 0
    np.testing.assert_array_equal(obs[:, -1], venv._batch.operating_point.astype(np.float32))


@pytest.mark.parametrize(
    "kwargs,needle",
    [
        ({"obs_mode": "pixels"}, "obs_mode='pixels'"),
        ({"loop": "half"}, "loop='half'"),
        ({"dt": 0.0}, "dt=0.0"),
        ({"dt": 0.2}, "dt=0.2"),
        ({"operating_point": 12}, "operating_point=12"),
        ({"operating_point": (5, 2)}, "operating_point"),
        ({"deterioration": 2.0}, "deterioration=2.0"),
        ({"noise": {"sensors": 0.1}}, "sensors"),
        ({"noise": {"sensor": -1}}, "sensor"),
        ({"fault_distribution": {"probability": 2}}, "probability=2"),
        ({"fault_distribution": {"components": ["EGT"]}}, "EGT"),
        ({"fault_distribution": {"shapes": ["spike"]}}, "spike"),
        ({"fault_distribution": {"colour": 1}}, "colour"),
        ({"reward_correct": "a lot"}, "reward_correct"),
        ({"bayes_risk": {"delay_cost": -1}}, "delay_cost=-1"),
        ({"bayes_risk": {"miss_cost": 1}}, "miss_cost"),
        ({"bayes_risk": True, "step_penalty": 0.1}, "step_penalty"),
        ({"bayes_risk": "yes"}, "bayes_risk='yes'"),
        ({"speed": 3}, "speed"),
    ],
)
def test_bad_kwargs_name_the_bad_value(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        gym.make("fdigym/GE21-v0", **kwargs)


def test_bad_options_and_actions_are_refused():
    env = gym.make("fdigym/GE21-v0")
    with pytest.raises(ValueError, match="colour"):
        env.reset(options={"colour": 1})
    with pytest.raises(ValueError, match="'EGT'"):
        env.reset(options={"faults": [{"component": "EGT", "shape": "dead", "onset": 1}]})
    with pytest.raises(ValueError, match="operating_point"):
        env.reset(options={"operating_point": 0.0})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action=9"):
        env.unwrapped.step(9)


def test_closed_loop_sensor_fault_moves_the_actuators_and_open_loop_does_not():
    fault = {"component": "N2", "shape": "bias", "magnitude": 0.05, "onset": 0.5}
    for loop, moves in (("closed", True), ("open", False)):
        env = gym.make("fdigym/GE21-v0", **NO_NOISE, loop=loop)
        traj, _ = rollout(env, 0, {"operating_point": 9.0, "faults": [fault]}, steps=200)
        assert (np.abs(traj[-1, 3:]).max() > 1e-3) == moves


@pytest.mark.parametrize("op", [1.0, 4.0, 8.5, 9.0])
def test_closed_loop_is_stable_and_rejects_an_actuator_bias(op):
    env = gym.make("fdigym/GE21-v0", **NO_NOISE, episode_seconds=60.0)
    fault = {"component": "STP48", "shape": "bias", "magnitude": -0.05, "onset": 0.5}
    traj, _ = rollout(env, 0, {"operating_point": op, "faults": [fault]})
    assert np.abs(traj[-1, :3]).max() < 2e-3  # integral action restores the trim readings
    assert np.abs(traj[-1, 4]) > 0.02  # STP48 command compensates the bias


def test_render_gives_an_rgb_frame():
    env = gym.make("fdigym/GE21Paper-v0", render_mode="rgb_array")
    rollout(env, 0, steps=100)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 10  # something is drawn


def outcome_statistics(env_or_venv, n_episodes, vector):
    comps, onsets, outcomes = [], [], []
    if vector:
        venv = env_or_venv
        obs, info = venv.reset(seed=5)
        comps += [f[0]["component"] if f else "none" for f in info["faults"]]
        onsets += [f[0]["onset"] for f in info["faults"] if f]
        while len(outcomes) < n_episodes:
            obs, r, te, tr, info = venv.step(np.zeros(venv.num_envs, dtype=int))
            if "outcome" in info:
                outcomes += list(info["outcome"][info["_outcome"]])
    else:
        for seed in range(n_episodes):
            _, info = env_or_venv.reset(seed=seed)
            comps.append(info["faults"][0]["component"] if info["faults"] else "none")
            if info["faults"]:
                onsets.append(info["faults"][0]["onset"])
            _, info = rollout(env_or_venv, seed)
            outcomes.append(info["outcome"])
    return comps[:n_episodes], onsets, outcomes[:n_episodes]


def test_vector_env_matches_single_env_statistics():
    kwargs = {"episode_seconds": 2.0, "fault_distribution": {"onset": (0.5, 3.0)}}
    venv = GE21VectorEnv(num_envs=400, **kwargs)
    v_comps, v_onsets, v_out = outcome_statistics(venv, 400, vector=True)
    s_comps, s_onsets, s_out = outcome_statistics(
        gym.make("fdigym/GE21-v0", **kwargs), 200, vector=False
    )
    for comps, n in ((v_comps, 400), (s_comps, 200)):
        assert abs(comps.count("none") / n - 0.2) < 0.08
    assert abs(np.mean(v_onsets) - np.mean(s_onsets)) < 0.25  # uniform(0.5, 3): sd 0.72
    # Watched to the end: missed when the onset fell inside the 2 s episode.
    for out in (v_out, s_out):
        assert set(out) <= {"missed", "correct_rejection"}
    assert abs(v_out.count("missed") / len(v_out) - s_out.count("missed") / len(s_out)) < 0.12


def test_vector_autoreset_is_next_step():
    venv = GE21VectorEnv(num_envs=2, **NO_NOISE, episode_seconds=0.1)
    venv.reset(seed=0)
    for _ in range(5):
        obs, reward, terminated, truncated, info = venv.step(np.zeros(2, dtype=int))
    assert truncated.all() and "outcome" in info
    obs, reward, terminated, truncated, info = venv.step(np.array([1, 1]))  # ignored
    assert not (terminated | truncated).any() and (reward == 0).all()
    np.testing.assert_array_equal(info["t"], 0.0)


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec_sync_and_async(mode):
    venv = gym.make_vec("fdigym/GE21-v0", num_envs=2, vectorization_mode=mode)
    obs, info = venv.reset(seed=0)
    assert obs.shape == (2, 6)
    obs, *_ = venv.step(np.zeros(2, dtype=int))
    assert obs.shape == (2, 6) and np.all(np.isfinite(obs))
    venv.close()


def test_module_colon_id_works_in_a_fresh_process():
    code = (
        "import gymnasium as gym; e = gym.make('fdigym:fdigym/GE21-v0'); "
        "print(e.reset(seed=0)[0].shape)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "(6,)"


def test_operating_point_is_observed_as_a_last_entry_when_asked():
    options = [{"operating_point": op, "faults": []} for op in (2.5, 7.25)]
    venv = GE21VectorEnv(num_envs=2, observe_operating_point=True, episode_seconds=0.1)
    plain = GE21VectorEnv(num_envs=2, episode_seconds=0.1)
    assert venv.single_observation_space.shape == (7,)
    obs, _ = venv.reset(seed=[3, 4], options={"per_env": options})
    reference, _ = plain.reset(seed=[3, 4], options={"per_env": options})
    np.testing.assert_array_equal(obs[:, :6], reference)
    np.testing.assert_array_equal(obs[:, 6], [2.5, 7.25])
    for _ in range(6):  # through the autoreset: the new episodes' operating points
        obs, *_ = venv.step(np.zeros(2, dtype=np.int64))
        assert venv.single_observation_space.contains(obs[0])
    assert set(obs[:, 6]) <= set(np.float32(venv._batch.operating_point))
    single = gym.make("fdigym/GE21-v0", observe_operating_point=True)
    first, _ = single.reset(seed=3, options=options[0])
    np.testing.assert_array_equal(first, np.r_[reference[0], np.float32(2.5)])
    with pytest.raises(ValueError, match="observe_operating_point=1 must be True or False"):
        GE21VectorEnv(num_envs=1, observe_operating_point=1)


def test_aged_engines_start_at_the_trim_of_their_loop():
    quiet = {"noise": None, "episode_seconds": 2.0}
    options = [{"operating_point": op, "deterioration": 1.0, "faults": []} for op in (1.5, 9.0)]
    closed = simulate_observations(2, seed=1, options=options, **quiet)
    # Closed loop: the regulator's equilibrium from the first sample (no start-up transient):
    # sensed outputs at zero deviation, the actuators where the aged engine needs them.
    np.testing.assert_allclose(closed[:, :, :3], 0.0, atol=1e-12)
    np.testing.assert_allclose(closed[:, :, 3:] - closed[:, :1, 3:], 0.0, atol=1e-7)
    assert np.abs(closed[:, 0, 3]).min() > 0.03  # the aged engine burns more fuel
    opened = simulate_observations(2, seed=1, options=options, loop="open", **quiet)
    np.testing.assert_allclose(opened[:, :, 3:], 0.0, atol=0)
    np.testing.assert_allclose(opened - opened[:, :1], 0.0, atol=1e-7)
    assert np.abs(opened[:, 0, :3]).min() > 0.005  # outputs off their nominal values
    new = simulate_observations(
        1, seed=1, options=[{"operating_point": 5.0, "faults": []}], **quiet
    )
    np.testing.assert_array_equal(new, 0.0)
