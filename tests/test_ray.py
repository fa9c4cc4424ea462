"""The Ray executor: per-episode outcomes equal a local run's, failures and time limits behave
as locally, and the command line reaches it. Starts one local Ray instance (about 8 s)."""

import json
import re

import pytest

ray = pytest.importorskip("ray")

from fdigym.benchmarks.cli import main  # noqa: E402
from fdigym.benchmarks.evaluation import evaluate, evaluate_isolated  # noqa: E402
from fdigym.benchmarks.executors import RayExecutor, make_executor  # noqa: E402
from fdigym.benchmarks.harness import run_suite  # noqa: E402
from fdigym.benchmarks.suites import Suite, builtin_suite  # noqa: E402


@pytest.fixture(scope="module")
def executor(tmp_path_factory):
    # a plugin found through PYTHONPATH, outside the working folder
    outside = tmp_path_factory.mktemp("outside")
    (outside / "outside_plugin.py").write_text(
        "import numpy as np\n\n\nclass Watch:\n    name = 'watch'\n    obs_mode = 'raw'\n\n"
        "    def reset(self, n_envs, seed=None):\n        self.n = n_envs\n\n"
        "    def act(self, obs, done):\n        return np.zeros(self.n, dtype=np.int64)\n"
    )
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("PYTHONPATH", str(outside))
        ex = RayExecutor(workers=2)
        ex.start()
    yield ex
    ray.shutdown()


def test_a_plugin_on_the_pythonpath_outside_the_working_folder_runs_on_ray(executor):
    entry = executor("outside_plugin:Watch", tiny(), chunk=3)
    assert entry["status"] == "ok", entry.get("error")


@pytest.mark.parametrize("spec", ["gps-direction", "kalman-bank"])
def test_outcomes_equal_a_local_run(executor, spec):
    suite = builtin_suite("standard/test", size=42)
    remote = executor(spec, suite, chunk=10)  # five tasks
    local = evaluate(spec, suite)
    assert remote["status"] == "ok"
    assert remote["episodes"] == local["episodes"]
    for key in ("balanced_accuracy", "score", "confusion", "false_alarm_rate"):
        assert remote["metrics"][key] == local["metrics"][key]


def tiny():
    faults = [{"component": "PS3", "shape": "bias", "magnitude": -0.1, "onset": 1.0}]
    return Suite(
        "tiny",
        {"episode_seconds": 2.0},
        [{"seed": k, "options": {"faults": faults if k % 2 else []}} for k in range(6)],
    )


@pytest.mark.parametrize(
    "spec,reason,limit",
    [
        ("_plugin_isolators:Raises", "isolator exploded", 120.0),
        ("_plugin_isolators:HardExit", "worker died", 120.0),
        ("_plugin_isolators:ExitsCleanly", "SystemExit|worker died", 120.0),
        ("_plugin_isolators:Hangs", "time limit of 6 s", 6.0),
    ],
)
def test_failures_and_time_limits_behave_as_locally(executor, spec, reason, limit):
    entry = executor(spec, tiny(), chunk=3, time_limit_s=limit)
    assert entry["status"] == "failed"
    assert re.search(reason, entry["error"]), entry["error"]
    assert evaluate_isolated(spec, tiny(), time_limit_s=limit)["status"] == "failed"


def test_the_other_isolators_go_on_and_results_are_written(executor, tmp_path):
    specs = ["_plugin_isolators:AlwaysWatch", "_plugin_isolators:HardExit", "gps-direction"]
    results = run_suite(tiny(), specs, tmp_path, progress_bar=False, log=print, executor=executor)
    status = {s: results["isolators"][s]["status"] for s in specs}
    assert status == {specs[0]: "ok", specs[1]: "failed", specs[2]: "ok"}
    assert json.loads((tmp_path / "results.json").read_text())["isolators"].keys() == set(specs)


def test_bench_command_runs_on_ray(executor, tmp_path, capsys):
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps(tiny().to_dict()))
    out = str(tmp_path / "out")
    code = main(
        f"bench --suite {path} --isolator gps-direction --executor ray --out {out} "
        "--no-progress --chunk 2".split()
    )
    assert code == 0
    results = json.loads((tmp_path / "out" / "results.json").read_text())
    assert results["isolators"]["gps-direction"]["status"] == "ok"
    with pytest.raises(ValueError, match="--address needs --executor ray"):
        make_executor("local", address="ray://x:10001")


def test_a_seed_sweep_runs_as_ray_tune_trials_each_writing_its_card(executor, tmp_path, capsys):
    out = tmp_path / "mlp.pt"
    args = (
        "train classifier --kind mlp-gpv --episodes 28 --epochs 1 --validation-episodes 14 "
        f"--calibration-episodes 50 --seeds 0-1 --out {out}"
    )
    assert main([*args.split(), "--executor", "ray", "--no-progress"]) == 0
    for seed in (0, 1):
        card = (tmp_path / f"mlp-seed{seed}.md").read_text()
        assert f"- seed: {seed};" in card and '"episodes": 28' in card
        assert (tmp_path / f"mlp-seed{seed}.pt").is_file()
    printed = capsys.readouterr().out
    assert "(seed 0)" in printed and "(seed 1)" in printed
