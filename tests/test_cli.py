"""The fdigym command line and the package's import hygiene."""

import json
import os
import subprocess
import sys

import pytest

from fdigym import __version__
from fdigym.benchmarks.cli import main


def test_version(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out.strip() == f"fdigym {__version__}"


def test_help_lists_the_subcommands(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    assert "simulate" in out and "calibration" in out


def test_simulate_isolates_the_default_fault(capsys):
    assert main(["simulate", "--duration", "5"]) == 0
    out = capsys.readouterr().out
    assert "fault-free episode" in out and "nearest reference direction: WF36" in out
    assert "|p| = 0.000e+00" in out


def test_simulate_takes_a_fault_and_refuses_a_bad_one(capsys):
    fault = '[{"component": "PS3", "shape": "bias", "magnitude": -0.05, "onset": 1.0}]'
    assert main(["simulate", "--duration", "3", "--fault", fault]) == 0
    assert "nearest reference direction: PS3" in capsys.readouterr().out
    bad = '[{"component": "EGT", "shape": "bias", "magnitude": -0.05, "onset": 1.0}]'
    assert main(["simulate", "--fault", bad]) == 2
    assert "'EGT' is not one of" in capsys.readouterr().err


def test_calibration_command_reports_every_target_met(capsys):
    assert main(["calibration"]) == 0
    out = capsys.readouterr().out
    assert out.count(" yes") == len(out.splitlines()) - 1 and "C4" in out


def test_console_script_and_lazy_import():
    code = "import sys, fdigym; print(sorted(m for m in sys.modules if m.startswith('fdigym.')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() in ("['fdigym._version']", "[]")


def test_perf_quick_run_reports_every_target(tmp_path, monkeypatch):
    from fdigym.benchmarks import perf

    monkeypatch.setattr(
        perf,
        "p3",
        lambda subset: {
            "episodes": 1,
            "vector_s": 1.0,
            "single_s_extrapolated": 30.0,
            "single_subset_episodes": subset,
            "ratio": 30.0,
            "target": 20.0,
        },
    )
    monkeypatch.setattr(perf, "isolator_costs", lambda episodes: {"gps-direction": 1.0})
    assert main(["perf", "--quick", "--out", str(tmp_path)]) == 0
    table = (tmp_path / "perf.md").read_text()
    for target in ("P1 raw", "P1 both", "P2 raw", "P2 both", "P3", "P4 mlp-gpv"):
        assert target in table
    assert (tmp_path / "perf.json").exists()


def test_python_m_fdigym_prints_the_version():
    out = subprocess.run(
        [sys.executable, "-m", "fdigym", "--version"], capture_output=True, text=True, check=True
    )
    assert out.stdout.startswith("fdigym ")


def test_a_plugin_in_the_current_directory_runs_without_pythonpath(tmp_path):
    (tmp_path / "my_watcher.py").write_text(
        "import numpy as np\n"
        "class Watch:\n"
        "    name, obs_mode = 'watch', 'raw'\n"
        "    def reset(self, n_envs, seed=None): pass\n"
        "    def act(self, obs, done): return np.zeros(len(obs), dtype=np.int64)\n"
    )
    suite = {
        "name": "one",
        "env": {"id": "fdigym/GE21-v0", "kwargs": {"episode_seconds": 0.2}},
        "episodes": [{"seed": 1, "options": {"faults": []}}],
    }
    (tmp_path / "one.json").write_text(json.dumps(suite))
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "fdigym",
            "bench",
            "--suite",
            "one.json",
            "--isolator",
            "my_watcher:Watch",
            "--out",
            "report",
            "--no-progress",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env=env,
    )
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "report" / "results.json").stat().st_mode & 0o777 == 0o644


def test_an_unwritable_out_is_refused_before_any_work(tmp_path, capsys):
    blocked = tmp_path / "file"
    blocked.write_text("")
    assert (
        main(
            [
                "bench",
                "--suite",
                "paper",
                "--isolator",
                "fica",
                "--out",
                str(blocked / "report"),
                "--no-progress",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "not a writable folder" in err and len(err.strip().splitlines()) == 1


def test_bench_model_scores_a_freshly_trained_checkpoint(tmp_path, capsys):
    from fdigym.agents.train import train_classifier

    path = tmp_path / "mine.pt"
    train_classifier("mlp-gpv", path, episodes=28, validation_episodes=14, epochs=1, progress=False)
    out = tmp_path / "report"
    assert (
        main(
            ["bench", "--suite", "paper", "--model", str(path), "--out", str(out), "--no-progress"]
        )
        == 0
    )
    results = json.loads((out / "results.json").read_text())
    (spec,) = results["isolators"]
    assert spec.endswith("mine.pt") and results["isolators"][spec]["status"] == "ok"
    assert results["isolators"][spec]["metrics"]["episodes"] == 38
    assert "mine" in capsys.readouterr().out
    assert (
        main(
            [
                "bench",
                "--suite",
                "paper",
                "--model",
                str(tmp_path / "none.pt"),
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 2
    )


def test_train_pretrained_passes_the_shipped_budgets(tmp_path, monkeypatch):
    import fdigym.agents.rl as rl
    import fdigym.agents.train as train
    from fdigym.agents.pretrained import AGENTS, CLASSIFIERS, PRETRAINED_TIMESTEPS

    calls = []
    card = {
        "validation": {
            "balanced_accuracy": 0.5,
            "false_alarm_rate": 0.0,
            "recall": {"A8": 0.5},
            "median_delay_s": 1.0,
        }
    }

    def record(kind, out, **kwargs):
        calls.append((kind, out, kwargs))
        return {**card, "kind": kind, "training_seconds": 1.0}

    monkeypatch.setattr(train, "train_classifier", record)
    monkeypatch.setattr(rl, "train_rl", record)
    assert main(["train", "pretrained", "--out", str(tmp_path), "--no-progress"]) == 0
    assert [c[0] for c in calls] == [*CLASSIFIERS, *AGENTS]
    for kind, out, kwargs in calls:
        assert out == tmp_path / f"{kind}.pt"
        if kind in AGENTS:
            assert kwargs["timesteps"] == PRETRAINED_TIMESTEPS[kind]
