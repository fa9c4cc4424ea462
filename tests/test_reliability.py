"""Reliability: property-based tests over the env, extreme faults, long runs and
reproducibility across processes. Larger sizes run with ``-m slow``."""

import gc
import tracemalloc

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fdigym  # noqa: F401
from fdigym.envs import kernel
from fdigym.envs.ge21 import COMPONENTS
from fdigym.envs.ge21_env import GE21Env, GE21VectorEnv
from fdigym.faults import SHAPES

SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
finite = st.floats(allow_nan=False, allow_infinity=False)


@st.composite
def fault_dicts(draw):
    shape = draw(st.sampled_from(SHAPES))
    fault = {
        "component": draw(st.sampled_from(COMPONENTS)),
        "shape": shape,
        "onset": draw(st.floats(0.0, 3.0)),
    }
    if shape in ("bias", "ramp", "sine"):
        fault["magnitude"] = draw(st.floats(-2.0, 2.0).filter(bool))  # zero: no fault
    if shape == "ramp":
        fault["ramp_time"] = draw(st.floats(0.01, 5.0))
    if shape == "sine":
        fault["period"] = draw(st.floats(0.05, 5.0))
    if shape == "drift":
        fault["rate"] = draw(st.floats(-5.0, 5.0).filter(bool))
    if shape == "stuck" and draw(st.booleans()):
        fault["value"] = draw(st.floats(-3.0, 3.0))
    return fault


env_kwargs = st.fixed_dictionaries(
    {},
    optional={
        "obs_mode": st.sampled_from(["raw", "gpv", "both"]),
        "loop": st.sampled_from(["open", "closed"]),
        "dt": st.sampled_from([0.01, 0.02, 0.05]),
        "operating_point": st.tuples(st.floats(1, 5), st.floats(5, 9)),
        "deterioration": st.floats(0, 1),
        "noise": st.one_of(
            st.none(),
            st.fixed_dictionaries(
                {
                    "sensor": st.floats(0, 0.05),
                    "servo": st.floats(0, 0.05),
                    "process": st.floats(0, 0.05),
                }
            ),
        ),
    },
)
reset_options = st.fixed_dictionaries(
    {},
    optional={
        "operating_point": st.floats(1.0, 9.0),
        "deterioration": st.floats(0.0, 1.0),
        # a component at most once (two faults on one are one faulty component)
        "faults": st.lists(fault_dicts(), max_size=3, unique_by=lambda f: f["component"]),
    },
)


@SETTINGS
@given(
    kwargs=env_kwargs,
    options=reset_options,
    seed=st.integers(0, 2**31 - 1),
    actions=st.lists(st.integers(0, 6), min_size=1, max_size=80),
)
def test_random_valid_inputs_keep_observations_in_space_and_info_truthful(
    kwargs, options, seed, actions
):
    env = GE21Env(episode_seconds=2.0, **kwargs)
    obs, info = env.reset(seed=seed, options=options)
    space = env.observation_space
    for k, action in enumerate(actions):
        assert space.contains(obs) and np.all(np.isfinite(obs))
        if "faults" in options:
            assert info["faults"] == [
                dict(
                    f,
                    **{key: float(v) for key, v in f.items() if key not in ("component", "shape")},
                )
                for f in options["faults"]
            ]
        onset = min((f["onset"] for f in info["faults"]), default=np.inf)
        assert info["fault_active"] == (info["t"] >= onset)
        # Declare only now and then, so episodes run long enough to matter.
        obs, reward, terminated, truncated, info = env.step(action if k % 10 == 9 else 0)
        assert isinstance(reward, float) and np.isfinite(reward)
        if terminated or truncated:
            assert info["outcome"] in (
                "correct",
                "wrong",
                "false_alarm",
                "missed",
                "correct_rejection",
            )
            break


bad_kwargs = st.one_of(
    st.fixed_dictionaries(
        {"obs_mode": st.text(max_size=5).filter(lambda s: s not in ("raw", "gpv", "both"))}
    ),
    st.fixed_dictionaries(
        {"loop": st.text(max_size=5).filter(lambda s: s not in ("open", "closed"))}
    ),
    st.fixed_dictionaries({"dt": st.one_of(st.floats(max_value=0.0), st.floats(0.051, 10))}),
    st.fixed_dictionaries(
        {"operating_point": st.one_of(st.floats(max_value=0.99), st.floats(min_value=9.01))}
    ),
    st.fixed_dictionaries(
        {"deterioration": st.one_of(st.floats(max_value=-1e-3), st.floats(min_value=1.001))}
    ),
    st.fixed_dictionaries({"episode_seconds": st.floats(max_value=0.0)}),
)


@SETTINGS
@given(kwargs=bad_kwargs)
def test_random_invalid_kwargs_raise_value_errors_naming_the_key(kwargs):
    (key,) = kwargs
    with pytest.raises(ValueError, match=key):
        GE21Env(**kwargs)


bad_options = st.one_of(
    st.fixed_dictionaries(
        {"operating_point": st.one_of(st.floats(max_value=0.99), st.floats(min_value=9.01))}
    ),
    st.fixed_dictionaries(
        {
            "faults": st.lists(fault_dicts(), min_size=1, max_size=1).map(
                lambda fs: [{**fs[0], "component": "EGT"}]
            )
        }
    ),
    st.fixed_dictionaries(
        {
            "faults": st.lists(fault_dicts(), min_size=1, max_size=1).map(
                lambda fs: [{**fs[0], "onset": -1.0}]
            )
        }
    ),
    st.fixed_dictionaries({"colour": st.integers()}),
)


@SETTINGS
@given(options=bad_options)
def test_random_invalid_options_raise_value_errors(options):
    with pytest.raises(ValueError, match="operating_point|EGT|onset|colour"):
        GE21Env().reset(seed=0, options=options)


EXTREME = []
for _c in COMPONENTS:
    EXTREME += [
        [{"component": _c, "shape": "dead", "onset": 0.2}],
        [{"component": _c, "shape": "bias", "magnitude": 2.0, "onset": 0.2}],
        [{"component": _c, "shape": "bias", "magnitude": -1.0, "onset": 0.2}],
        [{"component": _c, "shape": "drift", "rate": 10.0, "onset": 0.2}],
    ]
EXTREME.append([{"component": c, "shape": "dead", "onset": 0.2} for c in COMPONENTS])
EXTREME.append(
    [
        {"component": c, "shape": "sine", "magnitude": 2.0, "period": 0.1, "onset": 0.0}
        for c in COMPONENTS
    ]
)


@pytest.mark.parametrize("loop", ["open", "closed"])
def test_extreme_faults_at_every_operating_point_stay_finite_and_in_range(loop):
    options = [
        {"operating_point": op, "deterioration": 1.0, "faults": faults}
        for op in np.linspace(1, 9, 5)
        for faults in EXTREME
    ]
    venv = GE21VectorEnv(num_envs=len(options), loop=loop, obs_mode="both", episode_seconds=5.0)
    obs, _ = venv.reset(seed=0, options={"per_env": options})
    space = venv.single_observation_space
    for _ in range(250):
        obs, reward, *_ = venv.step(np.zeros(len(options), dtype=int))
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(reward))
        assert np.all(obs >= space.low) and np.all(obs <= space.high)
    assert np.all(np.abs(venv._batch.state[:, kernel.S_X : kernel.S_X + 2]) <= 1.0)


def run_vector(steps, n=1024):
    venv = GE21VectorEnv(num_envs=n, episode_seconds=1.0)
    venv.reset(seed=0)
    actions = np.zeros(n, dtype=int)
    rng = np.random.default_rng(0)
    for _ in range(steps):
        actions[:] = np.where(rng.random(n) < 0.01, rng.integers(1, 7, n), 0)
        venv.step(actions)


def memory_growth(steps):
    run_vector(50)  # warm caches and allocator
    gc.collect()
    tracemalloc.start()
    run_vector(steps // 2)
    gc.collect()
    middle = tracemalloc.get_traced_memory()[0]
    run_vector(steps)
    gc.collect()
    end = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    return middle, end


def test_long_vector_run_with_autoreset_keeps_memory_flat():
    middle, end = memory_growth(200)  # 200k engine-steps, thousands of autoresets
    assert end - middle < 2_000_000, (middle, end)


@pytest.mark.slow
def test_a_million_engine_steps_keep_memory_flat():
    middle, end = memory_growth(1000)  # 1024 engines x 1000 steps
    assert end - middle < 2_000_000, (middle, end)


def test_async_equals_sync_across_processes():
    kwargs = {"episode_seconds": 1.0}
    runs = []
    for mode in ("sync", "async"):
        venv = gym.make_vec("fdigym/GE21-v0", num_envs=3, vectorization_mode=mode, **kwargs)
        obs, _ = venv.reset(seed=42)
        out = [obs]
        for _ in range(70):
            out.append(venv.step(np.zeros(3, dtype=int))[0])
        venv.close()
        runs.append(np.array(out))
    np.testing.assert_array_equal(runs[0], runs[1])
