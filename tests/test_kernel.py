"""The compiled engine kernel: counter-based noise, and one engine the same alone and in any
row of any batch (bit for bit, noise on, whatever the other rows do)."""

import os
import subprocess
import sys
import time
import tracemalloc

import gymnasium as gym
import numpy as np
import pytest
from scipy import stats

import fdigym  # noqa: F401
from fdigym.envs import deviates
from fdigym.envs.angles import acos_unit
from fdigym.envs.core import episode_seed
from fdigym.envs.deviates import normals
from fdigym.envs.ge21_env import GE21Env, GE21VectorEnv
from fdigym.envs.noise import noise_key

#: Every fault shape, actuators and sensors, single and double faults.
FAULT_SETS = [
    [{"component": "WF36", "shape": "stuck", "onset": 0.0}],
    [
        {"component": "WF36", "shape": "stuck", "onset": 0.5},
        {"component": "PS3", "shape": "drift", "rate": 0.02, "onset": 1.0},
    ],
    [
        {"component": "A8", "shape": "ramp", "magnitude": -0.08, "onset": 0.3, "ramp_time": 1.0},
        {"component": "N2", "shape": "dead", "onset": 2.0},
    ],
    [
        {"component": "STP48", "shape": "sine", "magnitude": 0.05, "onset": 0.2, "period": 0.7},
        {"component": "N25", "shape": "stuck", "value": 0.03, "onset": 1.5},
    ],
    [{"component": "A8", "shape": "dead", "onset": 0.4}],
    [{"component": "N25", "shape": "bias", "magnitude": 0.02, "onset": 0.6}],
    [],
]


def test_normal_deviates_are_standard_normal():
    x = normals(noise_key(123), 0, 1_000_000)
    assert stats.kstest(x, "norm").pvalue > 1e-3
    assert abs(x.mean()) < 5 * 1 / np.sqrt(len(x))
    assert abs(x.std() - 1) < 5 * np.sqrt(0.5 / len(x))
    # The tail beyond the ziggurat's base (r = 3.44) takes its own branch: its mass is right.
    tail = np.mean(np.abs(x) > deviates._R)
    expected = 2 * stats.norm.sf(deviates._R)
    assert abs(tail - expected) < 5 * np.sqrt(expected / len(x))


def test_noise_is_a_pure_function_of_key_and_counter():
    key = noise_key(7)
    whole = normals(key, 0, 500)
    np.testing.assert_array_equal(normals(key, 200, 5), whole[400:410])
    assert not np.array_equal(normals(noise_key(8), 0, 500), whole)
    # Neighbouring streams are uncorrelated.
    assert abs(np.corrcoef(whole, normals(noise_key(8), 0, 500))[0, 1]) < 0.15


def single_episode(kwargs, seed, options, declare_at=None):
    env = gym.make("fdigym/GE21-v0", **kwargs)
    obs, _ = env.reset(seed=seed, options=options)
    out, k = [obs], 0
    while True:
        action = 2 if k == declare_at else 0
        obs, reward, terminated, truncated, info = env.step(action)
        out.append(obs)
        k += 1
        if terminated or truncated:
            return np.array(out), info["outcome"]


def vector_episodes(kwargs, seeds, options, declare_at, rng):
    """Every row's first episode; rows not under test declare at random times."""
    n = len(seeds)
    venv = gym.make_vec(
        "fdigym/GE21-v0", num_envs=n, vectorization_mode="vector_entry_point", **kwargs
    )
    obs, _ = venv.reset(seed=seeds, options={"per_env": options})
    traces = [[o] for o in obs]
    outcome = [None] * n
    k = 0
    while any(o is None for o in outcome):
        actions = np.where(rng.random(n) < 0.02, rng.integers(1, 7, n), 0)
        for i, at in declare_at.items():
            actions[i] = 2 if k == at else 0
        obs, _, terminated, truncated, info = venv.step(actions)
        for i in range(n):
            if outcome[i] is None:
                traces[i].append(obs[i])
                if terminated[i] or truncated[i]:
                    outcome[i] = info["outcome"][i]
        k += 1
    return [np.array(t) for t in traces], outcome


@pytest.mark.parametrize("loop", ["closed", "open"])
@pytest.mark.parametrize("obs_mode", ["raw", "both", "innovations"])
@pytest.mark.parametrize("n_rows", [1, 7])
def test_single_env_equals_a_vector_row_bit_for_bit(loop, obs_mode, n_rows):
    kwargs = {"loop": loop, "obs_mode": obs_mode, "episode_seconds": 3.0, "deterioration": (0, 1)}
    rng = np.random.default_rng(0)
    for start in range(0, len(FAULT_SETS), n_rows):
        seeds = [1000 + start + i for i in range(n_rows)]
        options = [
            {
                "operating_point": 2.0 + (start + i) % 7,
                "deterioration": 1.0 - 0.1 * i,
                "faults": FAULT_SETS[(start + i) % len(FAULT_SETS)],
            }
            for i in range(n_rows)
        ]
        tested = {0: 100} if n_rows == 1 else {0: 100, 3: None, n_rows - 1: None}
        traces, outcomes = vector_episodes(kwargs, seeds, options, tested, rng)
        for i, at in tested.items():
            single, outcome = single_episode(kwargs, seeds[i], options[i], at)
            assert outcome == outcomes[i]
            np.testing.assert_array_equal(single, traces[i])


def test_rows_of_4096_equal_single_envs():
    kwargs = {"obs_mode": "both", "episode_seconds": 1.0}
    seeds = list(range(50_000, 50_000 + 4096))
    traces, outcomes = vector_episodes(
        kwargs, seeds, [None] * 4096, {0: None, 2047: 20, 4095: None}, np.random.default_rng(1)
    )
    for i, at in {0: None, 2047: 20, 4095: None}.items():
        single, outcome = single_episode(kwargs, seeds[i], None, at)
        assert outcome == outcomes[i]
        np.testing.assert_array_equal(single, traces[i])


def test_autoreset_episodes_equal_single_env_resets_without_seed():
    kwargs = {"episode_seconds": 0.5, "fault_distribution": {"onset": (0.1, 0.4)}}
    venv = GE21VectorEnv(num_envs=3, **kwargs)
    obs, _ = venv.reset(seed=[5, 6, 7])
    firsts = {i: [] for i in range(3)}
    for _ in range(3 * 26):  # three episodes of 25 steps plus the autoreset steps
        obs, _, terminated, truncated, info = venv.step(np.zeros(3, dtype=int))
        if info["t"][1] == 0.0:
            firsts[1].append(obs[1])
    env = GE21Env(**kwargs)
    env.reset(seed=6)
    for k, first in enumerate(firsts[1], start=1):
        np.testing.assert_array_equal(env.reset()[0], first)
        assert episode_seed(6, k) != 6
    assert len(firsts[1]) >= 2


def test_stepping_an_ended_episode_raises():
    env = GE21Env(episode_seconds=0.04)
    env.reset(seed=0)
    env.step(0)
    _, _, terminated, truncated, _ = env.step(0)
    assert truncated
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.reset()
    env.step(3)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)


@pytest.mark.parametrize(
    "bad",
    [
        np.array([3.5, 0.0]),
        np.array([True, False]),
        np.array([7, 0]),
        np.array([-1, 0]),
        np.array(["1", "0"]),
    ],
)
def test_vector_env_refuses_what_the_single_env_refuses(bad):
    venv = GE21VectorEnv(num_envs=2)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="actions"):
        venv.step(bad)
    env = GE21Env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(bad[0])


def test_vector_env_refuses_actions_of_the_wrong_shape():
    venv = GE21VectorEnv(num_envs=2)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.array([0]))


def test_integral_float_actions_are_taken():
    venv = GE21VectorEnv(num_envs=2)
    venv.reset(seed=0)
    _, _, terminated, _, _ = venv.step(np.array([3.0, 0.0]))
    assert terminated.tolist() == [True, False]


def test_a_day_long_episode_resets_fast_and_small():
    env = GE21Env(episode_seconds=86_400.0)
    env.reset(seed=0)  # compile and warm up
    tracemalloc.start()
    start = time.perf_counter()
    env.reset(seed=1)
    elapsed = time.perf_counter() - start
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert elapsed < 0.5
    assert peak < 50e6
    for _ in range(10):
        env.step(0)


def test_the_kernel_runs_where_no_cache_can_be_written(tmp_path):
    """A read-only install and home: numba finds no cache location, the kernel compiles in
    memory and the env still steps."""
    blocked = tmp_path / "file"
    blocked.write_text("")
    code = (
        "from numba.core import caching\n"
        "caching.CacheImpl._locator_classes = [caching.UserProvidedCacheLocator]\n"
        "import gymnasium as gym, fdigym\n"
        "env = gym.make('fdigym/GE21-v0', obs_mode='both')\n"
        "env.reset(seed=0)\n"
        "print(env.step(0)[0].shape)\n"
    )
    env = {**os.environ, "NUMBA_CACHE_DIR": str(blocked / "cache")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "(18,)"


def test_infos_handed_out_never_change_afterwards():
    venv = GE21VectorEnv(num_envs=3, episode_seconds=0.1)
    _, first = venv.reset(seed=[1, 2, 3])
    kept = {k: np.array(first[k], copy=True) for k in ("t", "operating_point", "deterioration")}
    faults = list(first["faults"])
    for _ in range(12):  # through several autoresets
        venv.step(np.zeros(3, dtype=np.int64))
    for k, v in kept.items():
        np.testing.assert_array_equal(first[k], v)
    assert list(first["faults"]) == faults
    with pytest.raises(ValueError):
        first["operating_point"][0] = 5.0


def test_the_inlined_acos_is_within_one_ulp_of_libm():
    from fdigym._jit import compiled

    @compiled(allocates=True)
    def many(x):
        out = np.empty_like(x)
        for i in range(x.size):
            out[i] = acos_unit(x[i])
        return out

    x = np.r_[np.linspace(0, 1, 200_001), 1 - np.logspace(-16, -1, 2000), 0.5, np.nextafter(0.5, 1)]
    ref = np.arccos(x)
    err = np.abs(many(x) - ref)
    assert np.all(err <= np.spacing(np.maximum(ref, np.finfo(float).tiny)) + 1e-300)
