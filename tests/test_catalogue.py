"""The catalogue of hostile and careless inputs: each is refused with a clear error (the bad
value and what is allowed, a non-zero exit, no traceback) or handled correctly."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import fdigym  # noqa: F401
from fdigym.benchmarks.cli import main
from fdigym.benchmarks.harness import run_suite
from fdigym.benchmarks.references import REFERENCES
from fdigym.benchmarks.report import leaderboard_text
from fdigym.benchmarks.suites import Suite, load_suite, suite_from_dict
from fdigym.envs.ge21_env import GE21Env, GE21VectorEnv

HERE = Path(__file__).parent
BIAS = {"component": "PS3", "shape": "bias", "magnitude": -0.1, "onset": 1.0}


def suite_file(tmp_path, episodes, kwargs=None, name="careless", **extra):
    data = {
        "name": name,
        "env": {"id": "fdigym/GE21-v0", "kwargs": {"episode_seconds": 3.0, **(kwargs or {})}},
        "episodes": episodes,
        **extra,
    }
    path = tmp_path / "suite.json"
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


def bench(*args):
    return main(["bench", "--no-progress", *map(str, args)])


# 1. A suite episode that leaves its faults, operating point or age open.


def test_an_omitted_fault_is_scored_as_the_fault_that_ran(tmp_path, capsys):
    episodes = [{"seed": s} for s in range(6)]
    path = suite_file(tmp_path, episodes, {"episode_seconds": 12.0})
    suite = load_suite(path)
    env = gym.make("fdigym/GE21-v0", episode_seconds=12.0)
    for episode in suite.episodes:
        _, info = env.reset(seed=episode.seed)
        assert episode.fault_dicts() == info["faults"]
        assert episode.operating_point == info["operating_point"]
        assert episode.deterioration == info["deterioration"]
    faulty = sum(bool(e.faults) for e in suite.episodes)
    assert 0 < faulty < 6  # both kinds, so a miscount would show
    status = bench(
        "--suite", path, "--isolator", "_plugin_isolators:AlwaysWatch", "--out", tmp_path / "r"
    )
    assert status == 0, capsys.readouterr().err
    results = json.loads((tmp_path / "r" / "results.json").read_text())
    confusion = np.array(
        results["isolators"]["_plugin_isolators:AlwaysWatch"]["metrics"]["confusion"]
    )
    assert confusion[0].sum() == 6 - faulty and confusion[1:].sum() == faulty
    for name in REFERENCES:
        bound = results["bounds"][name]["episodes"]["outcome"]
        assert sum(o in ("correct_rejection", "false_alarm") for o in bound) == 6 - faulty


def test_a_suite_file_and_its_resolved_form_are_one_suite(tmp_path):
    open_suite = load_suite(suite_file(tmp_path, [{"seed": 3}, {"seed": 4, "options": {}}]))
    explicit = Suite("careless", {"episode_seconds": 3.0}, open_suite.episodes)
    assert explicit.digest == open_suite.digest


# 2. Onsets outside the episode.


@pytest.mark.parametrize("onset", [3.0, 50.0])
def test_an_onset_at_or_after_the_episode_end_is_refused(tmp_path, onset):
    episodes = [{"seed": 1, "options": {"faults": [{**BIAS, "onset": onset}]}}]
    with pytest.raises(ValueError, match=r"episode 0: fault onset=.* not inside the episode"):
        load_suite(suite_file(tmp_path, episodes))


# 3. Entries and bounds kept from an earlier run.


def tiny(tmp_path):
    episodes = [
        {"seed": 1, "options": {"operating_point": 9.0, "faults": [BIAS]}},
        {"seed": 2, "options": {"operating_point": 9.0, "faults": []}},
    ]
    return load_suite(suite_file(tmp_path, episodes))


def run_tiny(tmp_path, *specs):
    """``specs`` on :func:`tiny` into ``tmp_path / "r"``, without the bound."""
    return run_suite(tiny(tmp_path), list(specs), tmp_path / "r", progress_bar=False, bounds=False)


def test_a_kept_entry_with_an_edited_score_is_shown_recomputed(tmp_path):
    suite, out = tiny(tmp_path), tmp_path / "r"
    run_suite(suite, ["_plugin_isolators:AlwaysWatch"], out, progress_bar=False, log=lambda m: None)
    path = out / "results.json"
    data = json.loads(path.read_text())
    true_score = data["isolators"]["_plugin_isolators:AlwaysWatch"]["metrics"]["score"]
    data["isolators"]["_plugin_isolators:AlwaysWatch"]["metrics"]["score"] = 0.999
    data["bounds"]["limit"]["metrics"]["score"] = 0.123
    path.write_text(json.dumps(data))
    logs = []
    again = run_suite(suite, [], out, progress_bar=False, log=logs.append)  # not rerun
    entry = again["isolators"]["_plugin_isolators:AlwaysWatch"]
    assert entry["metrics"]["score"] == true_score != 0.999
    assert entry["origin"] == "corrected"
    assert again["bounds"]["limit"]["metrics"]["score"] != 0.123
    assert any("limit bound: stored records do not match their checksum" in m for m in logs)
    text = leaderboard_text(again)
    assert "0.999" not in text and "did not match its stored episodes" in text
    third = run_suite(suite, [], out, progress_bar=False, log=lambda m: None)
    assert third["isolators"]["_plugin_isolators:AlwaysWatch"]["origin"] == "kept"


def test_results_of_another_fdigym_version_are_refused_without_force(tmp_path):
    suite, out = tiny(tmp_path), tmp_path / "r"
    run_suite(suite, ["_plugin_isolators:AlwaysWatch"], out, progress_bar=False, bounds=False)
    path = out / "results.json"
    data = json.loads(path.read_text())
    path.write_text(json.dumps({**data, "fdigym_version": "0.0.1"}))
    with pytest.raises(ValueError, match="results of fdigym 0.0.1.*use --force"):
        run_suite(suite, [], out, progress_bar=False, bounds=False)
    forced = run_suite(suite, [], out, force=True, progress_bar=False, bounds=False)
    assert forced["isolators"] == {}  # nothing kept silently from the other version


# 5. Nonsense numbers.


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["bench", "--time-limit", "nan"], "--time-limit: nan must be a positive, finite"),
        (["bench", "--time-limit", "0"], "--time-limit: 0.0 must be a positive"),
        (["bench", "--time-limit", "-1"], "--time-limit: -1.0 must be a positive"),
        (["train", "classifier", "--time-limit", "-1"], "--time-limit: -1.0 must be"),
        (["simulate", "--duration", "-5"], "--duration: -5.0 must be a positive"),
        (["simulate", "--dt", "0"], "--dt: 0.0 must be a positive"),
        (["simulate", "--seed", "1.5"], "--seed: 1.5 must be an integer >= 0"),
        (["bench", "--chunk", "2.5"], "--chunk: 2.5 must be an integer >= 1"),
        (["bench", "--workers", "0"], "--workers: 0 must be an integer >= 1"),
    ],
)
def test_nonsense_numbers_on_the_command_line_are_refused(argv, needle, capsys):
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2
    assert needle in capsys.readouterr().err


@pytest.mark.parametrize(
    "options, needle",
    [
        ({"operating_point": True}, "operating_point=True must be a finite number in"),
        ({"deterioration": True}, "deterioration=True must be a finite number in"),
        ({"operating_point": [[5]]}, r"operating_point=\[\[5\]\] must be a finite number"),
        ({"operating_point": [3, 4]}, r"operating_point=\[3, 4\] must be a finite number"),
        (
            {"faults": [{**BIAS, "shape": "sine", "period": 1e-308}]},
            "fault period=1e-308 must be a finite number in",
        ),
        ({"faults": [{**BIAS, "magnitude": 1e300}]}, "fault magnitude=1e\\+300 must be"),
        ({"faults": [{"component": "A8", "shape": "drift", "rate": 1e9, "onset": 1.0}]}, "rate"),
        ({"faults": [{**BIAS, "shape": ["bias"]}]}, r"fault shape \['bias'\] is not one of"),
        ({"faults": [{**BIAS, "onset": True}]}, "fault onset=True must be a finite number"),
    ],
)
def test_nonsense_reset_options_are_refused(options, needle):
    env = gym.make("fdigym/GE21-v0")
    with pytest.raises(ValueError, match=needle):
        env.reset(seed=0, options=options)


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        ({"noise": {"sensor": True}}, "noise sensor=True must be a finite number >= 0"),
        ({"operating_point": True}, "operating_point=True must be a finite number"),
        ({"fault_distribution": {"magnitude": [0.0]}}, "a zero-size fault is no fault"),
        ({"episode_seconds": float("inf")}, "episode_seconds=inf must be a positive, finite"),
        ({"dt": True}, "dt=True must be a positive, finite number of seconds"),
    ],
)
def test_nonsense_env_kwargs_are_refused(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        gym.make("fdigym/GE21-v0", **kwargs)


def test_the_fastest_allowed_sine_keeps_observations_inside_the_box():
    env = gym.make("fdigym/GE21-v0", obs_mode="both")
    fault = {"component": "A8", "shape": "sine", "magnitude": 10.0, "period": 1e-3, "onset": 0.1}
    drift = {"component": "N2", "shape": "drift", "rate": 100.0, "onset": 0.1}
    obs, _ = env.reset(seed=0, options={"faults": [fault, drift]})
    for _ in range(200):
        obs, *_ = env.step(0)
        assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs)


def test_duplicate_keys_and_deep_nesting_in_a_suite_file_are_refused(tmp_path):
    path = tmp_path / "dup.json"
    path.write_text('{"name": "a", "name": "b", "env": {"id": "fdigym/GE21-v0"}, "episodes": []}')
    with pytest.raises(ValueError, match=r"duplicate key\(s\) \['name'\]"):
        load_suite(path)
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ValueError, match="nested deeper than 64"):
        load_suite(path)
    path.write_text(
        '{"name": "a", "env": {"id": "fdigym/GE21-v0"}, "deadline_s": Infinity, '
        '"episodes": [{"seed": 1}]}'
    )
    with pytest.raises(ValueError, match="Infinity is not a JSON number"):
        load_suite(path)


def test_an_infinite_deadline_is_refused_in_a_suite_dict():
    data = {"name": "a", "env": {"id": "fdigym/GE21-v0"}, "deadline_s": float("inf")}
    with pytest.raises(ValueError, match="field 'deadline_s'=inf"):
        suite_from_dict({**data, "episodes": [{"seed": 1}]})


# 6. Vector env options.


def test_a_generator_of_shared_faults_reaches_every_row():
    venv = GE21VectorEnv(num_envs=3)
    faults = (f for f in [BIAS])
    _, info = venv.reset(seed=0, options={"faults": faults})
    assert [len(f) for f in info["faults"]] == [1, 1, 1]


def test_per_env_options_beside_shared_ones_are_refused():
    venv = GE21VectorEnv(num_envs=2)
    with pytest.raises(ValueError, match=r"take nothing beside it, got \['faults'\]"):
        venv.reset(seed=0, options={"per_env": [{}, {}], "faults": []})
    with pytest.raises(ValueError, match=r"options\['per_env'\]=None must be a list"):
        venv.reset(seed=0, options={"per_env": None})


# 7. The limit runs like an entry.


def test_a_limit_too_large_for_memory_is_recorded_as_failed(tmp_path, capsys):
    episodes = [{"seed": 1, "options": {"operating_point": 9.0, "faults": [BIAS]}}]
    path = suite_file(tmp_path, episodes, {"episode_seconds": 1e7, "dt": 0.05})
    results = run_suite(load_suite(path), [], tmp_path / "a", progress_bar=False, log=print)
    for name in REFERENCES:
        bound = results["bounds"][name]
        assert bound["status"] == "failed" and "GiB for one episode" in bound["error"]
    # Through the command line: the failed bound is reported and counted in the exit status
    # (the entry, 2e8 samples long, runs out of its time too).
    args = ["--isolator", "_plugin_isolators:AlwaysWatch", "--out", tmp_path / "b"]
    status = bench("--suite", path, *args, "--time-limit", 10)
    assert status == 1 and "the limit bound on careless" in capsys.readouterr().err
    assert "Limit (not ranked) failed" in (tmp_path / "b" / "leaderboard.md").read_text()


def test_the_limit_obeys_the_time_limit_and_can_be_skipped(tmp_path):
    suite = Suite("long", {"episode_seconds": 60.0}, [{"seed": k} for k in range(400)])
    results = run_suite(suite, [], tmp_path / "a", progress_bar=False, time_limit_s=0.5)
    assert results["bounds"]["limit"]["status"] == "failed"
    assert "time limit of 0.5 s" in results["bounds"]["causal-limit"]["error"]
    assert (
        bench(
            "--suite",
            "paper",
            "--isolator",
            "_plugin_isolators:AlwaysWatch",
            "--out",
            tmp_path / "b",
            "--no-bounds",
        )
        == 0
    )
    assert json.loads((tmp_path / "b" / "results.json").read_text())["bounds"] == {}


# 8. Errors, never tracebacks.


def run_cli(*args, cwd=HERE, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "fdigym.benchmarks.cli", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.mark.parametrize(
    "build, needle",
    [
        (lambda d: d.mkdir(), "is a folder, not a results file"),
        (lambda d: (d.parent / ".lock").mkdir(), "cannot be opened as the folder's lock file"),
    ],
)
def test_results_or_lock_as_a_folder_is_an_error(tmp_path, capsys, build, needle):
    out = tmp_path / "r"
    out.mkdir()
    build(out / "results.json")
    status = bench("--suite", "paper", "--isolator", "_plugin_isolators:AlwaysWatch", "--out", out)
    assert status == 2 and needle in capsys.readouterr().err


def test_a_plugin_that_raises_on_import_is_an_error(capsys):
    status = bench("--suite", "paper", "--isolator", "_plugin_raises_on_import:X")
    err = capsys.readouterr().err
    assert status == 2
    assert "importing '_plugin_raises_on_import' raised RuntimeError: this plugin is broken" in err


@pytest.mark.parametrize(
    "argv",
    [
        ["reproduce", "tables", "--out", "{file}"],
        ["perf", "--quick", "--out", "{file}"],
        ["train", "pretrained", "--out", "{file}"],
        ["train", "classifier", "--out", "{folder}"],
    ],
)
def test_an_out_that_cannot_be_written_fails_before_any_work(tmp_path, capsys, argv):
    (tmp_path / "file").write_text("")
    argv = [a.format(file=tmp_path / "file", folder=tmp_path) for a in argv]
    started = time.monotonic()
    assert main(argv) == 2
    assert time.monotonic() - started < 5
    err = capsys.readouterr().err
    assert "--out" in err and ("not a writable folder" in err or "is a folder" in err)


def test_a_results_file_without_machine_still_reports(tmp_path):
    from fdigym.benchmarks.report import write_report

    suite, out = tiny(tmp_path), tmp_path / "r"
    results = run_suite(
        suite, ["_plugin_isolators:AlwaysWatch"], out, progress_bar=False, bounds=False
    )
    results.pop("machine")
    assert (out / "leaderboard.md") in write_report(results, out)


@pytest.mark.parametrize(
    "address, needle",
    [("127.0.0.1:1", "no Ray cluster answers there"), ("auto", "cannot join a Ray cluster")],
)
def test_a_ray_address_without_a_cluster_is_an_error(capsys, address, needle):
    pytest.importorskip("ray")
    status = bench(
        "--suite",
        "paper",
        "--isolator",
        "_plugin_isolators:AlwaysWatch",
        "--executor",
        "ray",
        "--address",
        address,
    )
    assert status == 2 and needle in capsys.readouterr().err


def _bench_on_paper(out: Path, hanging: str, *extra: str, **popen: object):
    """``fdigym bench`` on ``paper`` with an entry that finishes and ``hanging``, running."""
    command = [sys.executable, "-m", "fdigym.benchmarks.cli", "bench", "--suite", "paper"]
    command += ["--isolator", "_plugin_isolators:AlwaysWatch", "--isolator", hanging]
    command += ["--out", str(out), "--no-progress", "--no-bounds", *extra]
    return subprocess.Popen(
        command, cwd=HERE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen
    )


def test_ctrl_c_stops_cleanly_and_keeps_what_finished(tmp_path):
    process = _bench_on_paper(
        tmp_path / "r",
        "_plugin_isolators:Hangs",
        # As at a terminal: a run started in the background inherits SIGINT ignored.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            path = tmp_path / "r" / "results.json"
            if path.is_file() and "AlwaysWatch" in path.read_text():
                break
            time.sleep(0.2)
        time.sleep(1.0)  # inside the hanging entry
        process.send_signal(signal.SIGINT)
        out, err = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 130
    assert "Traceback" not in err and "interrupted" in err and "resume" in err
    results = json.loads((tmp_path / "r" / "results.json").read_text())
    assert results["isolators"]["_plugin_isolators:AlwaysWatch"]["status"] == "ok"


def test_env_errors_are_value_errors_or_gymnasium_errors():
    with pytest.raises(ValueError, match="seed=1.5 must be a non-negative integer"):
        gym.make("fdigym/GE21-v0").reset(seed=1.5)
    with pytest.raises(ValueError, match="seed=1.5 must be a non-negative integer"):
        GE21VectorEnv(num_envs=2).reset(seed=1.5)
    with pytest.raises(gym.error.ResetNeeded, match="call reset"):
        GE21Env(render_mode="rgb_array").render()


def test_sb3_settings_of_the_wrong_type_are_value_errors():
    from fdigym.agents.rl import RLSettings

    with pytest.raises(ValueError, match="clip_range='big' must be a finite number"):
        RLSettings.of_entry("ppo", clip_range="big")


# 9. What plugins leave behind, and what they say.


def test_a_plugins_child_process_ends_with_its_worker(tmp_path):
    import tempfile

    from _plugin_isolators import CHILD_PID_FILE

    pid_file = Path(tempfile.gettempdir()) / CHILD_PID_FILE
    pid_file.unlink(missing_ok=True)
    results = run_tiny(tmp_path, "_plugin_isolators:SpawnsChild")
    assert results["isolators"]["_plugin_isolators:SpawnsChild"]["status"] == "failed"
    pid = int(pid_file.read_text())
    for _ in range(50):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.1)
    else:
        pytest.fail(f"the plugin's child {pid} outlived the run")


def test_a_huge_error_message_is_stored_once_and_cut(tmp_path):
    results = run_tiny(tmp_path, "_plugin_isolators:HugeError")
    entry = results["isolators"]["_plugin_isolators:HugeError"]
    assert entry["status"] == "failed" and len(entry["error"]) < 2100
    assert "more characters)" in entry["error"]
    assert "xxxxxxxxxx" not in entry.get("traceback", "")
    assert (tmp_path / "r" / "results.json").stat().st_size < 100_000
    assert len(leaderboard_text(results)) < 5_000


# Scores come from records, always; shipped files are pinned by their digests.


def test_a_shipped_entry_with_an_edited_score_is_shown_recomputed(tmp_path):
    suite = tiny(tmp_path)
    quiet = {"progress_bar": False, "log": lambda _: None, "bounds": False}
    board = run_suite(suite, ["fica"], tmp_path / "board", **quiet)
    forged = json.loads(json.dumps(board))
    true_score = board["isolators"]["fica"]["metrics"]["score"]
    forged["isolators"]["fica"]["metrics"]["score"] = 0.95  # records untouched
    forged["isolators"]["fica"]["metrics"]["balanced_accuracy"] = 0.95
    found = run_suite(suite, ["gps-direction", "fica"], tmp_path / "new", shipped=forged, **quiet)
    entry = found["isolators"]["fica"]
    assert entry["origin"] == "corrected" and entry["stored_score"] == 0.95
    assert entry["metrics"]["score"] == true_score != 0.95
    assert entry["verification"]["seed"] == 47
    assert entry["verification"]["catches_one_changed_episode"] == 1.0  # every episode


def test_an_edited_shipped_file_is_refused_by_name(tmp_path, monkeypatch):
    import gzip
    import shutil

    from fdigym.benchmarks import shipped as shipped_module
    from fdigym.benchmarks.suites import builtin_suite

    folder = tmp_path / "shipped"
    shutil.copytree(shipped_module.FOLDER, folder)
    monkeypatch.setattr(shipped_module, "FOLDER", folder)
    suite = builtin_suite("paper")
    assert shipped_module.shipped_results(suite, log=pytest.fail) is not None
    path = folder / "paper.json.gz"
    data = json.loads(gzip.decompress(path.read_bytes()))
    replica = next(k for k in data["isolators"] if "@seed" in k)
    data["isolators"][replica]["episodes"]["outcome"][0] = "correct"  # a forged replica record
    path.write_bytes(gzip.compress(json.dumps(data).encode()))
    said = []
    assert shipped_module.shipped_results(suite, log=said.append) is None
    assert str(path) in said[0] and "is not the one fdigym" in said[0]


def test_the_verification_sample_is_seeded_and_stated():
    from fdigym.benchmarks.shipped import verification_sample, verification_statement

    first = verification_sample(2400, "standard/test", "ppo")
    assert (
        first
        == verification_sample(2400, "standard/test", "ppo")
        != verification_sample(2400, "standard/test", "dqn")
    )
    stated = verification_statement(2400, first)
    assert stated == {
        "seed": 47,
        "sample": 32,
        "episodes": 2400,
        "catches_one_changed_episode": 32 / 2400,
    }


def test_a_shipped_track_entry_with_an_edited_score_is_shown_recomputed(tmp_path):
    import copy

    from fdigym.benchmarks.multi_report import shipped_track
    from fdigym.benchmarks.multi_track import recomputed, track_suites

    (paper,) = track_suites(["multi/paper"])
    entry = copy.deepcopy(shipped_track()["suites"]["multi/paper"]["isolators"]["glr-sets"])
    assert recomputed(paper, entry, "shipped")["origin"] == "shipped"
    true_score = entry["metrics"]["score"]
    entry["metrics"]["score"] = 0.99
    shown = recomputed(paper, entry, "shipped")
    assert shown["origin"] == "corrected" and shown["stored_score"] == 0.99
    assert shown["metrics"]["score"] == true_score


# Fault sets mean what they say.

A8_BIAS = {"component": "A8", "shape": "bias", "magnitude": -0.1, "onset": 2.0}
A8_DRIFT = {"component": "A8", "shape": "drift", "rate": 0.01, "onset": 3.0}


def _multi_suite(faults):
    return {
        "name": "pairs",
        "env": {"id": "fdigym/GE21Multi-v0", "kwargs": {"episode_seconds": 4.0}},
        "episodes": [{"seed": 1, "options": {"faults": faults}}],
    }


def test_two_faults_on_one_component_are_refused_in_suites_and_envs():
    with pytest.raises(ValueError, match=r"faults name \['A8'\] more than once"):
        suite_from_dict(_multi_suite([A8_BIAS, A8_DRIFT]))
    env = gym.make("fdigym/GE21Multi-v0")
    with pytest.raises(ValueError, match=r"faults name \['A8'\] more than once"):
        env.reset(seed=1, options={"faults": [A8_BIAS, A8_DRIFT]})
    single = gym.make("fdigym/GE21-v0")
    with pytest.raises(ValueError, match="two faults on one component are one faulty component"):
        single.reset(seed=1, options={"faults": [A8_BIAS, A8_DRIFT]})


def test_three_faults_are_refused_on_the_track_and_by_its_kinds():
    from fdigym.metrics import SetKind

    three = [{**A8_BIAS, "component": c} for c in ("WF36", "STP48", "A8")]
    with pytest.raises(ValueError, match="3 faults; a multi-fault episode holds at most two"):
        suite_from_dict(_multi_suite(three))
    with pytest.raises(ValueError, match="a set is none, one component or a pair"):
        SetKind.of(["WF36", "STP48", "A8"])
    assert SetKind.of(["WF36", "N2"]) == SetKind.MIXED_PAIR


@pytest.mark.parametrize(
    "fault",
    [
        {**A8_BIAS, "magnitude": 0.0},
        {**A8_BIAS, "magnitude": -0},
        {"component": "N2", "shape": "drift", "rate": 0.0, "onset": 2.0},
        {"component": "N2", "shape": "sine", "magnitude": 0.0, "period": 2.0, "onset": 2.0},
        {"component": "N2", "shape": "ramp", "magnitude": 0.0, "ramp_time": 1.0, "onset": 2.0},
    ],
)
def test_a_zero_size_fault_is_refused_everywhere_with_one_message(fault):
    with pytest.raises(ValueError, match="a zero-size fault is no fault"):
        suite_from_dict(_multi_suite([fault]))
    with pytest.raises(ValueError, match="a zero-size fault is no fault"):
        gym.make("fdigym/GE21Multi-v0").reset(seed=1, options={"faults": [fault]})
    with pytest.raises(ValueError, match="a zero-size fault is no fault"):
        gym.make("fdigym/GE21-v0").reset(seed=1, options={"faults": [fault]})
    with pytest.raises(ValueError, match="a zero-size fault is no fault"):
        gym.make("fdigym/GE21-v0", fault_distribution={"magnitude": [0.0, 0.1]})


# The rest of the catalogue's list.


def test_a_suite_name_too_long_for_a_file_system_is_a_clear_error(capsys):
    assert bench("--suite", "x" * 5_000_000, "--isolator", "gps-direction") == 2
    err = capsys.readouterr().err
    assert "is neither a built-in" in err and "Traceback" not in err and len(err) < 2000
    with pytest.raises(ValueError, match="a string of 1 to 200 characters"):
        suite_from_dict({**_multi_suite([]), "name": "n" * 201})


@pytest.mark.parametrize(
    "deadline, needle",
    [
        (1e308, r"deadline_s=1e\+308 must be a finite number in \(0, 1e\+06\]"),
        ("5", "'deadline_s'='5': Input should be a valid number"),
    ],
)
def test_a_huge_or_string_deadline_is_refused(deadline, needle):
    with pytest.raises(ValueError, match=needle):
        suite_from_dict({**_multi_suite([]), "deadline_s": deadline})
    with pytest.raises(ValueError, match="deadline_s="):
        Suite("d", {}, [{"seed": 1}], deadline_s=deadline)


def test_an_action_far_outside_the_space_is_named_as_given():
    venv = gym.make_vec("fdigym/GE21-v0", num_envs=2, vectorization_mode="vector_entry_point")
    venv.reset(seed=1)
    with pytest.raises(ValueError, match=r"actions \[1e\+300\] are outside 0..6"):
        venv.step(np.array([1e300, 0.0]))
    with pytest.raises(ValueError, match=r"actions \[18446744073709551615\] are outside 0..6"):
        venv.step(np.array([2**64 - 1, 0], dtype=np.uint64))


def test_the_vector_env_refuses_a_render_mode_it_would_drop():
    with pytest.raises(ValueError, match="the native vector env does not render"):
        gym.make_vec(
            "fdigym/GE21-v0",
            num_envs=2,
            vectorization_mode="vector_entry_point",
            render_mode="rgb_array",
        )


def test_the_track_refuses_a_suite_with_outcome_rewards_before_any_work(tmp_path, capsys):
    suite = _multi_suite([])
    suite["env"]["kwargs"]["reward_correct"] = 2.0
    path = tmp_path / "multi.json"
    path.write_text(json.dumps(suite))
    status = main(["bench", "--track", "multi", "--suite", str(path), "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert status == 2 and "['reward_correct'] do not apply" in err and "Traceback" not in err


def test_a_ray_node_that_cannot_start_is_a_clear_error(monkeypatch):
    ray = pytest.importorskip("ray")
    from fdigym.benchmarks.executors import RayExecutor

    def times_out(**_):
        raise Exception("The current node timed out during startup. This could happen ...")

    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", times_out)
    with pytest.raises(ValueError, match="cannot start a local Ray node .*timed out during"):
        RayExecutor(workers=1).start()


def test_out_of_range_rl_hyperparameters_are_refused_by_name(tmp_path):
    from fdigym.agents.rl.settings import load_hyperparams

    for text, needle in [
        (
            "mine:\n  algo: ppo\n  clip_range: -0.2\n",
            r"clip_range=-0.2 must be a finite number in \(0, 1\]",
        ),
        ("mine:\n  algo: ppo\n  gamma: 1.5\n", r"gamma=1.5 must be a finite number in \[0, 1\]"),
        ("mine:\n  algo: dqn\n  exploration_final_eps: 2\n", "exploration_final_eps=2"),
        ("mine:\n  algo: ppo\n  learning_rate: 0\n", "learning_rate=0 must be"),
    ]:
        path = tmp_path / "hp.yml"
        path.write_text(text)
        with pytest.raises(ValueError, match=needle):
            load_hyperparams(path)


# No file a user hands in runs code.


class _RunsCode:
    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_checkpoint_crafted_to_run_code_runs_nothing(tmp_path, capsys):
    import torch

    marker = tmp_path / "ran"
    path = tmp_path / "model.pt"
    torch.save({"format": "fdigym.classifier/1", "state_dict": _RunsCode(marker)}, path)
    assert main(["bench", "--suite", "paper", "--model", str(path), "--out", str(tmp_path)]) == 2
    assert not marker.exists()
    from fdigym.agents.classifiers import LearnedIsolator

    with pytest.raises(ValueError, match="not a loadable fdigym checkpoint"):
        LearnedIsolator.from_checkpoint(path)
    assert not marker.exists()


def test_a_yaml_file_crafted_to_run_code_runs_nothing(tmp_path):
    from fdigym.agents.rl.settings import load_hyperparams

    marker = tmp_path / "ran"
    path = tmp_path / "hp.yml"
    path.write_text(f"mine: !!python/object/apply:os.system ['touch {marker}']\n")
    with pytest.raises(ValueError, match="not a readable hyperparameter file"):
        load_hyperparams(path)
    assert not marker.exists()


def test_results_suites_and_calibrations_are_read_as_json_only(tmp_path, monkeypatch):
    import pickle

    from fdigym import cache
    from fdigym.benchmarks.storage import load_results

    marker = tmp_path / "ran"
    payload = pickle.dumps(_RunsCode(marker))
    (tmp_path / "results.json").write_bytes(payload)
    with pytest.raises(ValueError):
        load_results(tmp_path / "results.json")
    (tmp_path / "suite.json").write_bytes(payload)
    with pytest.raises(ValueError):
        load_suite(tmp_path / "suite.json")
    monkeypatch.setenv(cache.CACHE_ENV, str(tmp_path / "user"))
    assert cache.disk_cached(["k"], lambda: 2.0) == 2.0
    (path,) = (tmp_path / "user" / "calibrations").iterdir()
    path.write_bytes(payload)
    assert cache.disk_cached(["k"], lambda: 3.0) == 3.0  # unreadable: recomputed
    assert not marker.exists()


def _blas_after_import(**environ):
    """``OPENBLAS_CORETYPE`` and the kernel OpenBLAS runs in a fresh process importing
    fdigym, under ``environ`` (the error text when the import fails)."""
    code = (
        "import os, fdigym, numpy\n"
        "from fdigym._blas import blas_kernels\n"
        "print(os.environ.get('OPENBLAS_CORETYPE'), blas_kernels()[0]['architecture'])"
    )
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("OPENBLAS_CORETYPE", "FDIGYM_OPENBLAS_CORETYPE")
    }
    done = subprocess.run(
        [sys.executable, "-c", code], env={**env, **environ}, capture_output=True, text=True
    )
    return done.stdout.strip() if done.returncode == 0 else done.stderr


def test_importing_fdigym_leaves_an_inherited_openblas_kernel_alone():
    assert _blas_after_import(OPENBLAS_CORETYPE="Sandybridge") == "Sandybridge Sandybridge"
    assert _blas_after_import(FDIGYM_OPENBLAS_CORETYPE="sandybridge") == "Sandybridge Sandybridge"
    err = _blas_after_import(FDIGYM_OPENBLAS_CORETYPE="Pentium9")
    assert "FDIGYM_OPENBLAS_CORETYPE='Pentium9' is not one of OpenBLAS's kernel names" in err


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is gone but for its exit status
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


@pytest.mark.parametrize("signum, status", [(signal.SIGTERM, 143), (signal.SIGKILL, -9)])
def test_a_stopped_bench_leaves_no_worker_and_keeps_what_finished(tmp_path, signum, status):
    from _plugin_isolators import PIDS_ENV

    pids = tmp_path / "pids"
    out = tmp_path / "r"
    process = _bench_on_paper(
        out,
        "_plugin_isolators:HangsWithChild",
        "--workers",
        "1",
        env={**os.environ, PIDS_ENV: str(pids)},
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not pids.is_file():
            time.sleep(0.2)
        time.sleep(0.5)  # inside the hanging entry
        worker, child = map(int, pids.read_text().split())
        process.send_signal(signum)
        _, err = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == status
    if signum == signal.SIGTERM:
        assert "stopped by SIGTERM" in err and "Traceback" not in err
    end = time.monotonic() + 5.0
    while time.monotonic() < end and (_alive(worker) or _alive(child)):
        time.sleep(0.1)
    assert not _alive(worker) and not _alive(child)
    results = json.loads((out / "results.json").read_text())
    assert results["isolators"]["_plugin_isolators:AlwaysWatch"]["status"] == "ok"
    assert not list(out.glob("*.tmp")) and not list(out.glob(".*.tmp"))


HOSTILE_NAME = "evil|name\nsecond\x00<script>alert(1)</script>"


def test_a_hostile_name_is_shown_never_interpreted_in_every_format(tmp_path):
    from fdigym.benchmarks.cells import html_text, markdown_row, plain, terminal_table
    from fdigym.benchmarks.report import write_report

    assert plain(HOSTILE_NAME) == "evil|name\\nsecond\\x00<script>alert(1)</script>"
    row = markdown_row(["1", HOSTILE_NAME, ""])
    assert row == "| 1 | evil\\|name\\nsecond\\x00&lt;script&gt;alert(1)&lt;/script&gt; | |"
    assert "<" not in html_text(HOSTILE_NAME) and "\x00" not in html_text(HOSTILE_NAME)
    lines = terminal_table([["rank", "isolator"], ["1", HOSTILE_NAME]])
    assert len(lines) == 3 and len({len(line.rstrip()) for line in lines[1:]}) == 1
    results = run_tiny(tmp_path, "_plugin_isolators:AlwaysWatch")
    entry = results["isolators"].pop("_plugin_isolators:AlwaysWatch")
    results["isolators"][HOSTILE_NAME] = {**entry, "name": HOSTILE_NAME}
    out = tmp_path / "report"
    write_report(results, out)
    markdown = (out / "leaderboard.md").read_text()
    page = (out / "leaderboard.html").read_text()
    text = leaderboard_text(results)
    for written in (markdown, page, text):
        assert "\x00" not in written and "second\n" not in written
    assert "<script>alert" not in markdown and "<script>alert" not in page
    table = [line for line in markdown.splitlines() if line.startswith("|")]
    assert all(line.count("|") - line.count("\\|") == table[0].count("|") for line in table)
    assert "second" not in {line.split()[0] for line in text.splitlines() if line.split()}


@pytest.mark.parametrize(
    "argv",
    [
        ["bench", "--suite", "paper", "--suite", "shift"],
        ["bench", "--out", "a", "--out", "b"],
        ["bench", "--workers", "1", "--workers", "2"],
    ],
)
def test_a_single_valued_flag_given_twice_is_refused(argv, capsys):
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2 and "given twice; it takes one value" in capsys.readouterr().err


def test_results_files_are_written_compactly(tmp_path):
    run_tiny(tmp_path, "_plugin_isolators:AlwaysWatch")
    text = (tmp_path / "r" / "results.json").read_text()
    assert text.strip() == json.dumps(json.loads(text), separators=(",", ":"))


def test_a_family_given_as_its_string_is_taken_and_another_refused():
    from fdigym.isolation import describe

    class Stated:
        name, family = "stated", "model-based"

    class Odd:
        name, family = "odd", "banana"

    assert describe(Stated())["family"] == "model-based"
    with pytest.raises(ValueError, match="family='banana' is not one of"):
        describe(Odd())


def test_an_entry_is_described_in_one_line_by_its_attribute_or_its_docstring():
    from fdigym.benchmarks.registry import BUILTIN_ISOLATORS, make_isolator
    from fdigym.isolation import MAX_DESCRIPTION_CHARS, describe

    class Documented:
        """``mine``: a bank of tests on :class:`~x.Filter` innovations (see Sec. 6.2). More
        about it that the board does not show."""

        name = "mine"

    class Said(Documented):
        description = "What it says of itself"

    assert describe(Documented())["description"] == (
        "a bank of tests on x.Filter innovations (see Sec. 6.2)."
    )
    assert describe(Said())["description"] == "What it says of itself"
    long = type("Long", (), {"name": "long", "__doc__": "word " * 100})
    assert len(describe(long())["description"]) == MAX_DESCRIPTION_CHARS
    for name in BUILTIN_ISOLATORS:
        text = describe(make_isolator(name))["description"]
        assert 20 <= len(text) <= MAX_DESCRIPTION_CHARS and "``" not in text, (name, text)
        assert "docstring" not in text, name


def test_sb3s_progress_bar_has_what_it_needs():
    from stable_baselines3.common.callbacks import ProgressBarCallback

    ProgressBarCallback()  # raises ImportError without tqdm and rich
