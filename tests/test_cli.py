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


def test_bench_help_says_a_model_may_be_an_sb3_zip(capsys):
    with pytest.raises(SystemExit):
        main(["bench", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert "stable-baselines3 / sb3-contrib zip" in help_text
    assert "without unpickling" in help_text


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
    assert out.stdout.strip() == "['fdigym._blas', 'fdigym._version']"  # no subpackage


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
    from fdigym.agents.train import ClassifierSettings, train_classifier

    path = tmp_path / "mine.pt"
    train_classifier(
        "mlp-gpv",
        path,
        ClassifierSettings(episodes=28, validation_episodes=14, calibration_episodes=30, epochs=1),
        progress=False,
    )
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
    import fdigym.agents.multi_label as multi_label
    import fdigym.agents.rl.set_training as set_training
    import fdigym.agents.sweep as sweep
    from fdigym.agents.pretrained import AGENTS, CLASSIFIERS
    from fdigym.agents.rl import RLSettings
    from fdigym.agents.rl.set_agent import SetAgentSettings
    from fdigym.agents.train import ClassifierSettings

    calls = record_training(monkeypatch, sweep)
    sets = []

    def record_sets(out, settings, progress, command):
        sets.append((out, settings))
        return {"rows": 1, "train_episodes": 1, "training_seconds": 1.0, "validation_loss": 0.5}

    def record_agent(out, settings, teachers, progress, command):
        sets.append((out, settings, teachers))
        validation = {"score": 0.5}
        return {
            "training_seconds": 1,
            "recorded_episodes": 1,
            "validation": validation,
            "selected_timesteps": 1,
        }

    monkeypatch.setattr(multi_label, "train_set_classifier", record_sets)
    monkeypatch.setattr(set_training, "train_set_agent", record_agent)
    (tmp_path / "mlp-glr-sets.pt").write_bytes(b"")  # what the recorder would have written
    assert main(["train", "pretrained", "--out", str(tmp_path), "--no-progress"]) == 0
    assert sets == [
        (tmp_path / "mlp-glr-sets.pt", multi_label.MultiLabelSettings()),
        (tmp_path / "ppo-sets.pt", SetAgentSettings(), tmp_path),  # on the mlp-glr-sets there
    ]
    names = [*CLASSIFIERS, *AGENTS]
    assert [c[1] for c in calls] == [tmp_path / f"{name}.pt" for name in names]
    for name, (kind, _, settings, kwargs) in zip(names, calls, strict=True):
        if name in AGENTS:
            assert (kind, settings) == (settings.algo, RLSettings.of_entry(name))
            assert kwargs["teachers"] == tmp_path  # the mlp-glr just trained there
        else:
            assert (kind, settings) == (name, ClassifierSettings.for_kind(name))
    assert ClassifierSettings.for_kind("mlp-innov").window == 1


def record_training(monkeypatch, sweep):
    """Replace the trainers by recorders of what reaches them."""
    calls = []

    def record(kind, out, settings, **kwargs):
        calls.append((kind, out, settings, kwargs))
        validation = {
            "balanced_accuracy": 0.5,
            "false_alarm_rate": 0.0,
            "recall": {"A8": 0.5},
            "median_delay_s": 1.0,
        }
        return {
            "validation": validation,
            "kind": kind,
            "seed": settings.seed,
            "training_seconds": 1.0,
        }

    def data(kind, settings, **kwargs):
        calls.append(("data", kind, settings.seed))
        return f"samples of {kind}"

    monkeypatch.setattr(sweep, "train_classifier", record)
    monkeypatch.setattr(sweep, "train_rl", record)
    monkeypatch.setattr(sweep, "training_data", data)
    return calls


def test_train_options_reach_the_trainers(tmp_path, monkeypatch, capsys):
    import fdigym.agents.sweep as sweep
    from fdigym.agents.rl import RLSettings
    from fdigym.agents.train import ClassifierSettings

    calls = record_training(monkeypatch, sweep)
    out = tmp_path / "m.pt"
    args = "train classifier --kind cnn-raw --episodes 50 --epochs 2 --time-limit 9 --seed 3"
    args += f" --validation-episodes 21 --calibration-episodes 300 --out {out}"
    assert main(args.split()) == 0
    assert calls[-1][:3] == (
        "cnn-raw",
        str(out),
        ClassifierSettings.for_kind(
            "cnn-raw",
            episodes=50,
            epochs=2,
            time_limit_s=9.0,
            validation_episodes=21,
            calibration_episodes=300,
            seed=3,
        ),
    )
    assert main(["train", "rl", "--algo", "dqn", "--timesteps", "1234", "--no-progress"]) == 0
    assert calls[-1][:3] == (
        "dqn",
        "runs/models/dqn.pt",
        RLSettings.of_entry("dqn", timesteps=1234),
    )
    # The agent reads its teacher from the shipped folder (None) unless trained by `pretrained`.
    assert calls[-1][3] == {"progress": False, "command": calls[-1][3]["command"], "teachers": None}
    hyperparams = tmp_path / "hp.yml"
    hyperparams.write_text("mine:\n  algo: dqn\n  n_timesteps: 5000\n  learning_rate: 0.001\n")
    assert main(["train", "rl", "--config", str(hyperparams), "--seed", "4", "--no-progress"]) == 0
    assert calls[-1][:3] == (
        "dqn",
        "runs/models/mine.pt",
        RLSettings.of_entry("mine", config=hyperparams, seed=4),
    )
    assert calls[-1][2].timesteps == 5000 and calls[-1][2].learning_rate == 0.001
    assert main(["train", "rl", "--config", str(hyperparams), "--entry", "yours"]) == 2
    assert "no entry 'yours'" in capsys.readouterr().err
    calls.clear()
    assert main(["train", "classifier", "--seeds", "0-2", "--out", str(out)]) == 0
    # The seeds share one training set, generated once before the first seed trains.
    assert calls[0] == ("data", "mlp-gpv", 0)
    trained = calls[1:]
    assert [(c[1], c[2].seed) for c in trained] == [
        (tmp_path / f"m-seed{k}.pt", k) for k in range(3)
    ]
    assert all(c[3]["data"] == "samples of mlp-gpv" for c in trained)
    printed = capsys.readouterr().out
    assert "(seed 2)" in printed and "A8 recall 0.50" in printed
    assert "median delay 1.00 s" in printed
    assert main(["train", "rl", "--executor", "ray"]) == 2  # a sweep needs --seeds
    assert "give --seeds" in capsys.readouterr().err


def test_every_command_reads_its_defaults_from_its_settings():
    from fdigym.benchmarks.cli import COMMANDS, build_parser
    from fdigym.benchmarks.commands import from_namespace

    parser = build_parser()
    positional = {"reproduce": ["all"], "train": ["classifier"]}
    for name, (_, config, _) in COMMANDS.items():
        args = from_namespace(parser.parse_args([name, *positional.get(name, [])]))
        assert args == config(*positional.get(name, []))


def test_bench_options_reach_the_harness(tmp_path, monkeypatch):
    import fdigym.benchmarks.harness as harness
    import fdigym.benchmarks.report as report

    seen = []

    def fake_run_board(suites, specs, out_dirs, **kwargs):
        seen.append(([s.name for s in suites], list(specs), kwargs))
        return [
            {"suite": {"name": s.name, "episodes": len(s.episodes)}, "isolators": {}}
            for s in suites
        ]

    monkeypatch.setattr(harness, "run_board", fake_run_board)
    monkeypatch.setattr(report, "write_report", lambda *a, **k: [])
    monkeypatch.setattr(report, "leaderboard_text", lambda results, episodes=None: "")
    args = f"bench --suite paper --isolator fica --out {tmp_path} --time-limit 7 --chunk 9 --force"
    assert main([*args.split(), "--workers", "3", "--no-progress"]) == 0
    ((suites, specs, kwargs),) = seen
    assert suites == ["paper"] and specs == ["fica"] and kwargs["workers"] == 3
    assert kwargs["time_limit_s"] == 7.0 and kwargs["chunk"] == 9 and kwargs["force"] is True
    assert kwargs["progress_bar"] is False and kwargs["executor"] is harness.evaluate_isolated
    assert main(["bench", "--executor", "local", "--address", "x:1", "--out", str(tmp_path)]) == 2


def test_reproduce_and_perf_options_reach_their_functions(tmp_path, monkeypatch):
    import fdigym.benchmarks.perf as perf
    import fdigym.benchmarks.reproduce as reproduce

    seen = {}
    monkeypatch.setattr(
        reproduce,
        "write_reproduction",
        lambda out, what: seen.setdefault("rep", (out, what)) and [],
    )
    monkeypatch.setattr(perf, "run_perf", lambda out, quick: seen.setdefault("perf", (out, quick)))
    monkeypatch.setattr(perf, "perf_markdown", lambda results: "")
    assert main(["reproduce", "tables", "--out", str(tmp_path)]) == 0
    assert seen["rep"] == (tmp_path.resolve(), "tables")
    assert main(["perf", "--quick", "--out", str(tmp_path)]) == 0
    assert seen["perf"] == (tmp_path.resolve(), True)


def test_training_seeds_add_the_shipped_replicas_beside_their_entry(tmp_path, monkeypatch):
    import shutil

    import torch

    import fdigym.benchmarks.harness as harness
    import fdigym.benchmarks.report as report
    from fdigym.agents import pretrained
    from fdigym.agents.common import shipped_checkpoint
    from fdigym.benchmarks.registry import make_isolator

    folder = tmp_path / "seeds"
    folder.mkdir()
    shutil.copy(shipped_checkpoint("mlp-innov"), folder / "mlp-innov-seed1.pt")
    monkeypatch.setattr(pretrained, "REPLICA_FOLDER", folder)
    assert pretrained.replicas() == {"mlp-innov@seed1": ("mlp-innov", 1)}
    replica, source = make_isolator("mlp-innov@seed1"), make_isolator("mlp-innov")
    assert replica.name == "mlp-innov@seed1"
    weights = zip(
        replica.model.state_dict().values(), source.model.state_dict().values(), strict=True
    )
    assert all(torch.equal(a, b) for a, b in weights)
    seen = []

    def fake_run_board(suites, specs, out_dirs, **kwargs):
        seen.append(list(specs))
        return [
            {"suite": {"name": s.name, "episodes": len(s.episodes)}, "isolators": {}}
            for s in suites
        ]

    monkeypatch.setattr(harness, "run_board", fake_run_board)
    monkeypatch.setattr(report, "write_report", lambda *a, **k: [])
    monkeypatch.setattr(report, "leaderboard_text", lambda results, episodes=None: "")
    args = ["bench", "--suite", "paper", "--isolator", "mlp-innov", "--isolator", "fica"]
    assert main([*args, "--training-seeds", "--out", str(tmp_path / "r"), "--no-progress"]) == 0
    assert seen == [["mlp-innov", "fica", "mlp-innov@seed1"]]
