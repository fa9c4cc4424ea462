"""Models saved by stable-baselines3 and sb3-contrib on the board: tiny models trained here,
loaded from their zips as isolators, refused when trained on another env."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

import fdigym  # noqa: F401  (registers the envs)
from fdigym.agents import SB3Isolator
from fdigym.agents.rl import write_sidecar
from fdigym.benchmarks.cli import main
from fdigym.benchmarks.registry import make_isolator
from fdigym.envs.rollout import run_episodes
from fdigym.metrics import Outcome


def _train(algorithm, tmp_path, name, **env_kwargs):
    from sb3_contrib import RecurrentPPO
    from stable_baselines3 import DQN, PPO

    torch.set_num_threads(1)
    env = gym.make("fdigym/GE21-v0", episode_seconds=0.5, **env_kwargs)
    settings = {
        PPO: {"policy": "MlpPolicy", "n_steps": 32, "batch_size": 32, "n_epochs": 1},
        DQN: {"policy": "MlpPolicy", "learning_starts": 10, "buffer_size": 200},
        RecurrentPPO: {"policy": "MlpLstmPolicy", "n_steps": 32, "batch_size": 32, "n_epochs": 1},
    }[algorithm]
    model = algorithm(env=env, seed=0, device="cpu", **settings)
    model.learn(64)
    path = tmp_path / f"{name}.zip"
    model.save(path)
    return model, path


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    from sb3_contrib import RecurrentPPO
    from stable_baselines3 import DQN, PPO

    folder = tmp_path_factory.mktemp("sb3")
    found = {}
    found["ppo"] = _train(PPO, folder, "ppo", obs_mode="gpv")
    write_sidecar(found["ppo"][1], obs_mode="gpv", episode_seconds=0.5)
    found["dqn"] = _train(DQN, folder, "dqn")  # no sidecar: its space says raw
    found["lstm"] = _train(RecurrentPPO, folder, "lstm", obs_mode="both")
    write_sidecar(found["lstm"][1], obs_mode="both")
    return found


def test_each_zip_runs_as_an_isolator_deciding_as_its_model(models):
    for name, (model, path) in models.items():
        isolator = make_isolator(f"checkpoint:{path}")
        assert isinstance(isolator, SB3Isolator) and isolator.name == name
        venv = gym.make_vec(
            "fdigym/GE21-v0",
            num_envs=5,
            vectorization_mode="vector_entry_point",
            obs_mode=isolator.obs_mode,
        )
        obs, _ = venv.reset(seed=3)
        isolator.reset(5)
        if isolator.recurrent:
            state, starts = None, np.ones(5, dtype=bool)
            for _ in range(3):  # the state carries over between samples
                expected, state = model.predict(
                    obs, state=state, episode_start=starts, deterministic=True
                )
                assert (isolator.act(obs, np.zeros(5, dtype=bool)) == expected).all()
                starts[:] = False
        else:
            expected, _ = model.predict(obs, deterministic=True)
            assert (isolator.act(obs, np.zeros(5, dtype=bool)) == expected).all()
        records = run_episodes(isolator, [{}] * 6, seed=11, env_kwargs={"episode_seconds": 0.5})
        assert set(records.outcome) <= {o.label for o in Outcome}
    assert make_isolator(f"checkpoint:{models['dqn'][1]}").obs_mode == "raw"


def test_a_restarted_rows_recurrent_state_starts_over(models):
    model, path = models["lstm"]
    isolator = make_isolator(f"checkpoint:{path}")
    obs = np.random.default_rng(0).uniform(-0.01, 0.01, (4, 18)).astype(np.float32)
    isolator.reset(4)
    for _ in range(4):
        isolator.act(obs, np.zeros(4, dtype=bool))
    restarted = isolator.act(obs, np.array([True, False, False, False]))
    fresh, _ = model.predict(
        obs[:1], state=None, episode_start=np.ones(1, bool), deterministic=True
    )
    assert restarted[0] == fresh[0]


def test_a_model_of_another_env_is_refused_naming_what_it_was_trained_on(tmp_path, models):
    from stable_baselines3 import PPO

    other = PPO("MlpPolicy", gym.make("CartPole-v1"), n_steps=32, batch_size=32, device="cpu")
    other.save(tmp_path / "cartpole.zip")
    with pytest.raises(ValueError, match="fits no fdigym observation mode"):
        make_isolator(f"checkpoint:{tmp_path / 'cartpole.zip'}")
    _, path = models["ppo"]
    wrong = tmp_path / "ppo.zip"
    wrong.write_bytes(path.read_bytes())
    write_sidecar(wrong, obs_mode="raw")  # the model read gpv observations
    with pytest.raises(ValueError, match=r"trained on observations .* \[12\].*not on"):
        make_isolator(f"checkpoint:{wrong}")
    (tmp_path / "junk.zip").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a model saved by stable-baselines3"):
        make_isolator(f"checkpoint:{tmp_path / 'junk.zip'}")


def test_bench_runs_an_sb3_zip_on_a_suite(tmp_path, models, capsys):
    suite = {
        "name": "sb3-tiny",
        "env": {"id": "fdigym/GE21-v0", "kwargs": {"episode_seconds": 1.0}},
        "episodes": [
            {"seed": 5, "options": {"operating_point": 9.0, "faults": []}},
            {
                "seed": 6,
                "options": {
                    "operating_point": 9.0,
                    "faults": [
                        {"component": "A8", "shape": "bias", "magnitude": -0.1, "onset": 0.5}
                    ],
                },
            },
        ],
    }
    (tmp_path / "suite.json").write_text(json.dumps(suite))
    suite_file, model = str(tmp_path / "suite.json"), str(models["ppo"][1])
    code = main(
        [
            "bench",
            "--suite",
            suite_file,
            "--model",
            model,
            "--out",
            str(tmp_path / "out"),
            "--no-progress",
        ]
    )
    assert code == 0
    results = json.loads((tmp_path / "out" / "results.json").read_text())
    (entry,) = results["isolators"].values()
    assert entry["status"] == "ok" and entry["name"] == "ppo"
    assert entry["about"]["family"] == "rl" and len(entry["about"]["weights"]) == 64


class _RunsCode:
    """A pickle that runs a shell command when unpickled (what a hostile zip holds)."""

    def __init__(self, command: str):
        self.command = command

    def __reduce__(self):
        import os

        return os.system, (self.command,)


def _with_data(source, target, **fields):
    """A copy of the zip ``source`` at ``target`` with ``fields`` of its ``data`` replaced."""
    import zipfile

    with zipfile.ZipFile(source) as old, zipfile.ZipFile(target, "w") as new:
        for item in old.namelist():
            body = old.read(item)
            if item == "data":
                data = json.loads(body)
                data.update(fields)
                body = json.dumps(data).encode()
            new.writestr(item, body)
    return target


def _pickled(command: str) -> dict:
    import base64
    import pickle

    payload = base64.b64encode(pickle.dumps(_RunsCode(command))).decode()
    return {":type:": "<class 'function'>", ":serialized:": payload}


def test_a_zip_whose_fields_run_code_loads_without_running_it(tmp_path, models):
    model, path = models["ppo"]
    marker = tmp_path / "ran"
    hostile = _with_data(path, tmp_path / "hostile.zip", lr_schedule=_pickled(f"touch {marker}"))
    write_sidecar(hostile, obs_mode="gpv", episode_seconds=0.5)
    isolator = make_isolator(f"checkpoint:{hostile}")
    assert not marker.exists()
    obs = np.random.default_rng(1).normal(size=(4, 12)).astype(np.float32)
    isolator.reset(4)
    expected, _ = model.predict(obs, deterministic=True)
    assert (isolator.act(obs, np.zeros(4, dtype=bool)) == expected).all()
    unknown = _with_data(path, tmp_path / "unknown.zip", my_field=_pickled(f"touch {marker}"))
    write_sidecar(unknown, obs_mode="gpv", episode_seconds=0.5)
    with pytest.raises(ValueError, match="field 'my_field' of its data is a pickled"):
        make_isolator(f"checkpoint:{unknown}")
    assert not marker.exists()


def test_a_zip_naming_a_class_outside_the_known_ones_is_refused(tmp_path, models):
    _, path = models["ppo"]
    stored = {":type:": "<class 'dict'>", "activation_fn": "<class 'os.system'>"}
    odd = _with_data(path, tmp_path / "odd.zip", policy_kwargs={**stored, ":serialized:": "x"})
    write_sidecar(odd, obs_mode="gpv", episode_seconds=0.5)
    with pytest.raises(ValueError, match=r"policy_kwargs.activation_fn' names class 'os.system'"):
        make_isolator(f"checkpoint:{odd}")
    policy = {
        ":type:": "<class 'abc.ABCMeta'>",
        ":serialized:": "x",
        "__module__": "stable_baselines3.common.policies",
        "__init__": "<function MyPolicy.__init__ at 0x1>",
    }
    custom = _with_data(path, tmp_path / "custom.zip", policy_class=policy)
    write_sidecar(custom, obs_mode="gpv", episode_seconds=0.5)
    with pytest.raises(ValueError, match="field 'policy_class'.*not one of PPO's policies"):
        make_isolator(f"checkpoint:{custom}")


def test_weights_that_do_not_fit_the_policy_are_a_clear_error(tmp_path, models):
    import zipfile

    _, path = models["ppo"]
    bigger = tmp_path / "bigger.zip"
    with zipfile.ZipFile(path) as old, zipfile.ZipFile(bigger, "w") as new:
        for item in old.namelist():
            body = old.read(item)
            if item == "data":
                data = json.loads(body)
                data["policy_kwargs"] = {"net_arch": [7]}
                body = json.dumps(data).encode()
            new.writestr(item, body)
    write_sidecar(bigger, obs_mode="gpv", episode_seconds=0.5)
    with pytest.raises(ValueError, match="its weights do not fit the PPO policy"):
        make_isolator(f"checkpoint:{bigger}")


@pytest.mark.parametrize(
    "text, needle",
    [
        ("{not json", "not a JSON sidecar"),
        ("[1, 2]", "a sidecar is a JSON object"),
        ('{"env_id": "CartPole-v1"}', "env_id 'CartPole-v1' is not one of"),
        ('{"env_kwargs": [1]}', "env_kwargs must be a JSON object"),
    ],
)
def test_a_sidecar_that_is_not_a_config_object_is_refused(tmp_path, models, text, needle):
    _, path = models["ppo"]
    copy = tmp_path / "ppo.zip"
    copy.write_bytes(path.read_bytes())
    from fdigym.agents.rl.sb3_zip import sidecar_path

    sidecar_path(copy).write_text(text)
    with pytest.raises(ValueError, match=needle):
        make_isolator(f"checkpoint:{copy}")
