"""Metrics, suites, the harness (resume, failures) and the reports."""

import json
from html.parser import HTMLParser

import numpy as np
import pytest

from fdigym.benchmarks.cli import main
from fdigym.benchmarks.harness import run_suite
from fdigym.benchmarks.registry import make_isolator
from fdigym.benchmarks.report import leaderboard_rows, leaderboard_text, write_report
from fdigym.benchmarks.storage import load_results, write_json_atomic
from fdigym.benchmarks.suites import (
    Suite,
    builtin_suite,
    load_suite,
    save_suite,
    suite_from_dict,
)
from fdigym.isolation import observation_kwargs
from fdigym.splits import SEED_RANGES, check_seed_allowed


def test_builtin_suites_are_reproducible_and_disjoint():
    a, b = builtin_suite("standard/test", size=50), builtin_suite("standard/test", size=50)
    assert a.episodes == b.episodes and a.digest == b.digest
    train = builtin_suite("standard/train", size=50)
    assert {e.seed for e in train.episodes}.isdisjoint({e.seed for e in a.episodes})
    comps = [
        e.faults[0].component if e.faults else "none"
        for e in builtin_suite("standard/test").episodes
    ]
    assert all(abs(comps.count(c) - 2400 / 7) < 2 for c in set(comps))
    paper = builtin_suite("paper")
    assert paper.env_kwargs["loop"] == "open" and len(paper.episodes) == 38
    shift = builtin_suite("shift", size=30)
    assert all(1 <= e.operating_point < 3 for e in shift.episodes)


def test_suite_round_trips_through_json(tmp_path):
    suite = builtin_suite("shift", size=10)
    save_suite(suite, tmp_path / "s.json")
    again = load_suite(tmp_path / "s.json")
    assert again.to_dict() == suite.to_dict() and again.digest == suite.digest


@pytest.mark.parametrize(
    "mutate,needle",
    [
        (lambda d: d["episodes"][3].pop("seed"), "episode 3: field 'seed'"),
        (
            lambda d: d["episodes"][2]["options"]["faults"][0].update(component="EGT"),
            "episode 2: field 'options.faults'.*'EGT'",
        ),
        (
            lambda d: d["episodes"][1]["options"].update(operating_point=12),
            "episode 1: field 'options.operating_point'=12",
        ),
        (
            lambda d: d["episodes"][0].update(colour=1),
            r"episode 0: unknown field\(s\) \['colour'\]",
        ),
        (lambda d: d["env"].update(id="CartPole-v1"), "field 'env.id'"),
        (lambda d: d["env"]["kwargs"].update(loop="sideways"), "env.kwargs.*loop='sideways'"),
        (lambda d: d.pop("episodes"), "field 'episodes': missing"),
    ],
)
def test_a_malformed_suite_is_rejected_naming_episode_and_field(mutate, needle, tmp_path):
    d = json.loads(json.dumps(builtin_suite("standard/test", size=5).to_dict()))
    mutate(d)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(d))
    with pytest.raises(ValueError, match=needle):
        load_suite(path)


def test_unparsable_suite_file_and_unknown_suite():
    with pytest.raises(ValueError, match="neither a built-in"):
        load_suite("no-such-suite")
    with pytest.raises(ValueError, match="must be a JSON object"):
        suite_from_dict([1, 2])


def test_held_out_seeds_are_refused():
    check_seed_allowed(SEED_RANGES["standard/train"][0])
    for name in ("standard/test", "shift"):
        with pytest.raises(ValueError, match=name):
            check_seed_allowed(SEED_RANGES[name][0] + 5)
    with pytest.raises(ValueError, match="outside standard/train"):
        check_seed_allowed(7)


def tiny_suite():
    return Suite(
        "tiny",
        {"episode_seconds": 3.0},
        [
            {
                "seed": 1,
                "options": {
                    "operating_point": 9.0,
                    "faults": [
                        {"component": "PS3", "shape": "bias", "magnitude": -0.1, "onset": 1.0}
                    ],
                },
            },
            {"seed": 2, "options": {"operating_point": 9.0, "faults": []}},
        ],
    )


def test_harness_records_failures_and_resumes(tmp_path):
    specs = [
        "_plugin_isolators:AlwaysWatch",
        "_plugin_isolators:Raises",
        "_plugin_isolators:WrongShape",
    ]
    logs = []
    results = run_suite(tiny_suite(), specs, tmp_path, progress_bar=False, log=logs.append)
    entries = results["isolators"]
    assert entries[specs[0]]["status"] == "ok"
    assert entries[specs[0]]["metrics"]["outcomes"]["missed"] == 1
    assert entries[specs[1]]["status"] == "failed"
    assert "isolator exploded" in entries[specs[1]]["error"]
    assert entries[specs[2]]["status"] == "failed" and "expected 2" in entries[specs[2]]["error"]
    rows = leaderboard_rows(load_results(tmp_path / "results.json"))
    assert rows[0]["isolator"] == specs[0] and rows[-1]["status"] == "failed"
    logs.clear()
    run_suite(tiny_suite(), specs[:1], tmp_path, progress_bar=False, log=logs.append)
    assert "skipped" in logs[0] and len(logs) == 1  # the limits are kept too
    logs.clear()
    run_suite(tiny_suite(), specs[:1], tmp_path, force=True, progress_bar=False, log=logs.append)
    # the entry and the limits run at once: in either order
    assert f"{specs[0]}: ok" in logs and any(line.startswith("limit: score") for line in logs)
    assert not any("skipped" in line for line in logs)


def test_results_file_is_validated(tmp_path):
    (tmp_path / "results.json").write_text("{truncated")
    with pytest.raises(ValueError, match="not a results file"):
        load_results(tmp_path / "results.json")
    write_json_atomic(tmp_path / "results.json", {"schema": "someone-else"})
    with pytest.raises(ValueError, match="schema"):
        load_results(tmp_path / "results.json")
    assert [p.name for p in tmp_path.iterdir()] == ["results.json"]  # no temporary left


class _Resources(HTMLParser):
    def __init__(self):
        super().__init__()
        self.urls = []

    def handle_starttag(self, tag, attrs):
        self.urls += [v for k, v in attrs if k in ("src", "href") and v]


def test_bench_command_writes_a_self_contained_report(tmp_path, capsys):
    suite_path = tmp_path / "tiny.json"
    save_suite(tiny_suite(), suite_path)
    out = tmp_path / "report"
    assert (
        main(
            [
                "bench",
                "--suite",
                str(suite_path),
                "--isolator",
                "gps-direction",
                "--isolator",
                "_plugin_isolators:AlwaysWatch",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "gps-direction" in printed and "Ranked by score" in printed
    names = {p.name for p in out.iterdir()}
    assert {
        "leaderboard.md",
        "leaderboard.html",
        "results.json",
        "confusion.png",
        "recall.png",
        "delays.png",
        "false_alarms_vs_delay.png",
    } <= names
    parser = _Resources()
    parser.feed((out / "leaderboard.html").read_text())
    assert parser.urls and all(u.startswith("data:image/svg+xml;base64,") for u in parser.urls)
    results = json.loads((out / "results.json").read_text())
    direction = results["isolators"]["gps-direction"]["metrics"]
    for key in (
        "balanced_accuracy",
        "kappa",
        "isolation_accuracy",
        "false_alarm_rate",
        "missed_detection_rate",
        "median_delay_s",
        "p95_delay_s",
        "us_per_engine_step",
        "recall",
        "confusion",
    ):
        assert key in direction
    assert direction["outcomes"]["correct"] == 1 and direction["outcomes"]["correct_rejection"] == 1


def test_bench_refuses_an_unknown_isolator(capsys):
    assert main(["bench", "--isolator", "gps-telepathy", "--no-progress"]) == 2
    assert "unknown isolator 'gps-telepathy'" in capsys.readouterr().err


def test_registry_passes_env_kwargs_to_factories_that_take_them():
    isolator = make_isolator("gps-direction", {"dt": 0.01})
    assert isolator.dt == 0.01
    assert make_isolator("_plugin_isolators:AlwaysWatch").name == "always-watch"
    with pytest.raises(ValueError, match="cannot import"):
        make_isolator("no_such_module:Thing")


def test_leaderboard_text_and_report_on_failed_only(tmp_path):
    results = {
        "suite": {"name": "x", "episodes": 1, "env": {"id": "fdigym/GE21-v0", "kwargs": {}}},
        "fdigym_version": "0",
        "machine": {"cpu": "c", "cores": 2},
        "isolators": {"bad": {"status": "failed", "error": "boom"}},
    }
    assert "FAILED bad: boom" in leaderboard_text(results)
    written = write_report(results, tmp_path)
    assert "boom" in (tmp_path / "leaderboard.html").read_text() and written


def test_harness_survives_bad_actions_and_hangs(tmp_path):
    specs = [
        "_plugin_isolators:NaNActions",
        "_plugin_isolators:OutOfRange",
        "_plugin_isolators:Hangs",
        "_plugin_isolators:AlwaysWatch",
    ]
    results = run_suite(
        tiny_suite(), specs, tmp_path, progress_bar=False, time_limit_s=2.0, log=lambda _: None
    )
    entries = results["isolators"]
    assert "integer actions" in entries[specs[0]]["error"]
    assert "outside 0..6" in entries[specs[1]]["error"]
    assert "time limit" in entries[specs[2]]["error"]
    assert entries[specs[3]]["status"] == "ok"
    write_report(results, tmp_path)
    assert "time limit" in (tmp_path / "leaderboard.md").read_text()


@pytest.mark.parametrize("spec", ["gps-direction", "kalman-bank"])
def test_outcomes_do_not_depend_on_the_chunk_size(spec):
    from fdigym.benchmarks.evaluation import evaluate

    suite = builtin_suite("standard/test", size=40)
    runs = [evaluate(spec, suite, chunk=chunk)["episodes"] for chunk in (1, 7, 4096)]
    assert runs[0] == runs[1] == runs[2]
    assert any(runs[0]["declared"])


def test_a_suite_episode_replays_alone_with_gym_make():
    """The harness's episode equals gym.make(...).reset(seed, options) stepped alone."""
    import gymnasium as gym

    from fdigym.benchmarks.evaluation import evaluate

    suite = builtin_suite("standard/test", size=42)
    result = evaluate("gps-direction", suite, chunk=42)["episodes"]
    isolator = make_isolator("gps-direction", suite.env_kwargs)
    k = next(i for i, d in enumerate(result["declared"]) if d)
    episode = suite.episodes[k]
    env = gym.make("fdigym/GE21-v0", **{**suite.env_kwargs, **observation_kwargs(isolator)})
    obs, _ = env.reset(seed=episode.seed, options=episode.options)
    isolator.reset(1)
    done = np.ones(1, dtype=bool)
    while True:
        action = int(isolator.act(obs[None], done)[0])
        done[:] = False
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    assert info["outcome"] == result["outcome"][k]
    assert info["declared"] == result["declared"][k]
    assert info["t"] == pytest.approx(result["t_end"][k])


def test_the_board_ranks_by_the_worst_per_suite_score(tmp_path):
    from fdigym.benchmarks.board import board_rows, write_board

    def results(scores):
        return {
            "suite": {"name": "s", "deadline_s": 5.0},
            "isolators": {
                n: {"status": "ok", "metrics": {"score": v}}
                if v is not None
                else {"status": "failed", "error": "x"}
                for n, v in scores.items()
            },
        }

    per_suite = {
        "standard/test": results({"steady": 0.80, "brittle": 0.99, "broken": 0.95}),
        "shift": results({"steady": 0.70, "brittle": 0.01, "broken": None}),
    }
    rows = board_rows(per_suite)
    assert [r["isolator"] for r in rows] == ["steady", "brittle", "broken"]
    assert rows[0]["worst"] == 0.70 and rows[2]["failed"] == ["shift"]
    written = write_board(per_suite, tmp_path, {"standard/test": "standard-test", "shift": "shift"})
    assert {p.name for p in written} == {"leaderboard.md", "leaderboard.html", "board.json"}
    assert "standard-test/leaderboard.md" in (tmp_path / "leaderboard.md").read_text()


def test_bench_without_suite_runs_the_board(tmp_path, monkeypatch, capsys):
    import fdigym.benchmarks.suites as suites

    small = {name: builtin_suite(name).episodes[:3] for name in ("standard/test", "nominal")}
    monkeypatch.setattr(suites, "BOARD_SUITES", tuple(small))
    real = suites.load_suite
    monkeypatch.setattr(
        suites,
        "load_suite",
        lambda name: suites.Suite(real(name).name, real(name).env_kwargs, small[name]),
    )
    out = tmp_path / "board"
    args = [
        "bench",
        "--isolator",
        "gps-direction",
        "--out",
        str(out),
        "--no-progress",
        "--no-bounds",
    ]
    assert main(args) == 0
    assert "board of 2 suites" in capsys.readouterr().out
    assert (out / "standard-test" / "results.json").is_file()
    assert (out / "nominal" / "leaderboard.html").is_file()
    board = json.loads((out / "board.json").read_text())
    assert set(board["rows"][0]["scores"]) == {"standard/test", "nominal"}


def test_nominal_suite_is_large_and_fault_free():
    suite = builtin_suite("nominal")
    assert len(suite.episodes) >= 3000
    assert all(e.faults == () for e in suite.episodes)
    ops = [e.operating_point for e in suite.episodes]
    ages = [e.deterioration for e in suite.episodes]
    assert min(ops) < 1.1 and max(ops) > 8.9 and min(ages) < 0.01 and max(ages) > 0.99
    with pytest.raises(ValueError, match="nominal"):
        check_seed_allowed(suite.episodes[0].seed)


def watch(out, suite=None):
    """The never-declaring plugin on ``suite`` (the tiny one by default), quietly."""
    return run_suite(
        suite or tiny_suite(),
        ["_plugin_isolators:AlwaysWatch"],
        out,
        progress_bar=False,
        log=lambda _: None,
    )


def test_a_second_run_on_the_same_out_is_refused(tmp_path):
    from fdigym.benchmarks.storage import locked

    with locked(tmp_path):
        with pytest.raises(ValueError, match="in use by another"):
            watch(tmp_path)
    assert not (tmp_path / "results.json").exists()


def test_another_suite_never_replaces_results(tmp_path):
    watch(tmp_path)
    before = (tmp_path / "results.json").read_text()
    other = builtin_suite("paper")
    with pytest.raises(ValueError, match="holds results of suite 'tiny'"):
        run_suite(other, ["fica"], tmp_path, progress_bar=False, log=lambda _: None)
    assert (tmp_path / "results.json").read_text() == before


def test_quickest_detection_bounds_are_floored_at_one_sample_and_isolation_is_slower():
    from fdigym.benchmarks.plots import lorden_bound
    from fdigym.envs.config import EnvConfig
    from fdigym.envs.task import Task

    hours = np.logspace(-3, 3, 20)
    big = {c: 0.5 for c in ("WF36", "N2")}
    detect = lorden_bound(EnvConfig(), big, hours)
    assert all(np.all(d >= 0.02) for d in detect.values())
    small = {c: 0.002 for c in ("WF36", "STP48", "A8", "N2", "N25", "PS3")}
    detect = lorden_bound(EnvConfig(), small, hours)
    isolate = lorden_bound(EnvConfig(), small, hours, True)
    for c in small:
        assert np.all(isolate[c] >= detect[c])
    assert lorden_bound(Task({"noise": None}).config, small, hours) == {}


def test_edited_metrics_are_detected_and_the_entry_rerun(tmp_path):
    spec = "_plugin_isolators:AlwaysWatch"
    run_suite(tiny_suite(), [spec], tmp_path, progress_bar=False, log=lambda _: None)
    path = tmp_path / "results.json"
    data = json.loads(path.read_text())
    honest = data["isolators"][spec]["metrics"]["balanced_accuracy"]
    data["isolators"][spec]["metrics"]["balanced_accuracy"] = 0.99  # same digest, faked score
    path.write_text(json.dumps(data))
    logs = []
    results = run_suite(tiny_suite(), [spec], tmp_path, progress_bar=False, log=logs.append)
    assert "do not match its stored episodes" in logs[0]
    assert results["isolators"][spec]["metrics"]["balanced_accuracy"] == honest


def test_hostile_isolators_fail_alone_and_the_report_stays_where_asked(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    specs = [
        "_plugin_isolators:ExitsCleanly",
        "_plugin_isolators:HardExit",
        "_plugin_isolators:IgnoresAlarmAndHangs",
        "_plugin_isolators:ChangesDirectory",
        "_plugin_isolators:RaisesUnprintable",
        "_plugin_isolators:AlwaysWatch",
    ]
    results = run_suite(
        tiny_suite(), specs, "out", progress_bar=False, time_limit_s=3.0, log=lambda _: None
    )
    entries = results["isolators"]
    assert entries[specs[0]]["error"].startswith("SystemExit")
    assert "exited with status 0" in entries[specs[1]]["error"]
    assert "time limit of 3 s" in entries[specs[2]]["error"]
    assert entries[specs[3]]["status"] == "ok"  # its chdir stayed in its own process
    assert "unprintable _Unprintable" in entries[specs[4]]["error"]
    assert entries[specs[5]]["status"] == "ok"
    assert (tmp_path / "out" / "results.json").is_file()


def test_bench_exits_non_zero_when_an_entry_failed(tmp_path, capsys):
    suite_path = tmp_path / "tiny.json"
    save_suite(tiny_suite(), suite_path)
    status = main(
        [
            "bench",
            "--suite",
            str(suite_path),
            "--isolator",
            "_plugin_isolators:Raises",
            "--isolator",
            "_plugin_isolators:AlwaysWatch",
            "--out",
            str(tmp_path / "r"),
            "--no-progress",
        ]
    )
    printed = capsys.readouterr()
    assert status == 1
    assert "1 of 5 entries failed" in printed.err  # two isolators and the three references
    assert (tmp_path / "r" / "leaderboard.md").is_file()


def test_a_damaged_results_file_is_refused_naming_entry_and_field(tmp_path):
    results = run_suite(
        tiny_suite(), ["_plugin_isolators:AlwaysWatch"], tmp_path, progress_bar=False, log=print
    )
    path = tmp_path / "results.json"
    spec = "_plugin_isolators:AlwaysWatch"
    cases = [
        (lambda d: d["isolators"][spec].pop("metrics"), f"entry '{spec}'.*needs 'metrics'"),
        (
            lambda d: d["isolators"][spec]["episodes"]["outcome"].__setitem__(0, "great"),
            r"field 'episodes.outcome.0'='great'",
        ),
        (lambda d: d["isolators"][spec]["episodes"]["delay"].append(1.0), "unequal lengths"),
        (lambda d: d["suite"].pop("digest"), "field 'suite.digest': missing"),
        (lambda d: d["isolators"][spec]["metrics"].pop("score"), "field 'metrics.score': missing"),
    ]
    for mutate, needle in cases:
        d = json.loads(json.dumps(results))
        mutate(d)
        path.write_text(json.dumps(d))
        with pytest.raises(ValueError, match=needle):
            load_results(path)


def test_the_published_json_schemas_are_current():
    from pathlib import Path

    from fdigym.benchmarks.formats import json_schemas

    folder = Path(__file__).resolve().parent.parent / "docs" / "schemas"
    for name, schema in json_schemas().items():
        assert json.loads((folder / name).read_text()) == schema, (
            f"docs/schemas/{name} is stale: run python -m fdigym.benchmarks.formats docs/schemas"
        )


def test_isolators_run_at_once_record_what_one_at_a_time_records(tmp_path):
    suite = builtin_suite("standard/test", size=24)
    specs = ["gps-direction", "_plugin_isolators:Raises", "fica", "cusum-gpv"]
    runs = {}
    for workers in (1, 2):
        runs[workers] = run_suite(
            suite,
            specs,
            tmp_path / str(workers),
            progress_bar=False,
            bounds=False,
            workers=workers,
            cost_hints={"fica": 2.0, "cusum-gpv": 1.0},
            log=lambda _: None,
        )["isolators"]
    assert list(runs[1]) == list(runs[2]) == specs  # in the order asked for, not of ending
    for spec in specs:
        assert runs[1][spec]["status"] == runs[2][spec]["status"]
        assert runs[1][spec].get("episodes") == runs[2][spec].get("episodes")
    assert "isolator exploded" in runs[2][specs[1]]["error"]
    assert runs[2]["fica"]["timings"]["calibrations"]  # its threshold, found or computed


def test_shipped_entries_are_read_after_a_sample_reproduces_them_and_recomputed_otherwise(
    tmp_path,
):
    import gzip

    from fdigym.benchmarks import shipped as shipped_module

    suite = builtin_suite("standard/test", size=40)
    quiet = {"progress_bar": False, "log": lambda _: None}
    board = run_suite(suite, ["gps-direction", "fica"], tmp_path / "board", **quiet)
    logs = []
    found = run_suite(
        suite,
        ["cusum-gpv", "gps-direction", "fica"],
        tmp_path / "new",
        shipped=board,
        progress_bar=False,
        log=logs.append,
    )
    entries = found["isolators"]
    assert entries["cusum-gpv"]["origin"] == "computed"
    for spec in ("gps-direction", "fica"):
        assert entries[spec]["origin"] == "shipped"
        assert entries[spec]["episodes"] == board["isolators"][spec]["episodes"]
        assert len(entries[spec]["verified_episodes"]) == shipped_module.MIN_SAMPLE
    assert {b["origin"] for b in found["bounds"].values()} == {"shipped"}
    # a shipped record that this code does not reproduce: the entry is recomputed
    tampered = json.loads(json.dumps(board))
    columns = tampered["isolators"]["fica"]["episodes"]
    columns["declared"] = [None] * len(columns["declared"])
    columns["outcome"] = ["missed"] * len(columns["outcome"])
    logs.clear()
    found = run_suite(
        suite, ["fica"], tmp_path / "again", shipped=tampered, progress_bar=False, log=logs.append
    )
    assert found["isolators"]["fica"]["origin"] == "computed"
    assert found["isolators"]["fica"]["episodes"] == board["isolators"]["fica"]["episodes"]
    assert any("differ" in line for line in logs)
    # shipped results are read only for their own suite digest and fdigym version
    folder = tmp_path / "shipped"
    folder.mkdir()
    for version, expected in (("0.0.0", None), (board["fdigym_version"], "standard/test")):
        record = {**board, "fdigym_version": version}
        (folder / "standard-test.json.gz").write_bytes(gzip.compress(json.dumps(record).encode()))
        original = shipped_module.FOLDER
        shipped_module.FOLDER = folder
        try:
            shipped_module.write_manifest()
            got = shipped_module.shipped_results(suite)
            other = shipped_module.shipped_results(builtin_suite("standard/test", size=41))
        finally:
            shipped_module.FOLDER = original
        assert (got and got["suite"]["name"]) == expected and other is None


def test_results_record_each_episodes_faults(tmp_path):
    suite = tiny_suite()
    results = run_suite(
        suite, ["gps-direction"], tmp_path, progress_bar=False, bounds=False, log=lambda _: None
    )
    assert [e["seed"] for e in results["episodes"]] == [e.seed for e in suite.episodes]
    assert [e["options"]["faults"] for e in results["episodes"]] == [
        e.fault_dicts() for e in suite.episodes
    ]
    assert results["episodes"][0]["options"]["faults"][0]["component"] == "PS3"
    load_results(tmp_path / "results.json")  # and the file passes its schema


def _same_records(a, b) -> bool:
    return all(
        np.array_equal(getattr(a, f), getattr(b, f), equal_nan=f in ("delay", "t_end"))
        for f in ("outcome", "declared", "delay", "t_end")
    )


def test_readers_of_one_shared_stream_compute_it_once_and_record_what_each_records_alone():
    from _plugin_isolators import MeanShift, WideMeanShift

    from fdigym.envs.rollout import run_episodes, run_together

    suite = builtin_suite("standard/test", size=40)
    options = [e.options for e in suite.episodes]
    seeds = [e.seed for e in suite.episodes]
    alone = [run_episodes(cls(), options, seed=seeds) for cls in (MeanShift, WideMeanShift)]
    readers = [MeanShift(), WideMeanShift()]
    own = [reader.shared_stream for reader in readers]
    together = run_together(readers, options, seed=seeds)
    for a, b in zip(alone, together, strict=True):
        assert _same_records(a, b)
    # the readers declare at different times, so their episodes end apart
    assert (alone[0].t_end != alone[1].t_end).any() and (alone[1].declared != None).any()  # noqa: E711
    assert [reader.shared_stream for reader in readers] == own  # restored after the run
    longest = max(r.engine_steps for r in together) // len(options)
    assert own[0].updates == longest and own[1].updates == 0


def test_the_harness_runs_readers_of_one_stream_together_and_alone_when_that_fails(tmp_path):
    from fdigym.benchmarks.evaluation import evaluate

    suite = builtin_suite("standard/test", size=24)
    specs = ["_plugin_isolators:MeanShift", "_plugin_isolators:WideMeanShift", "fica"]
    quiet = {"progress_bar": False, "bounds": False, "log": lambda _: None}
    entries = run_suite(suite, specs, tmp_path / "together", **quiet)["isolators"]
    assert entries[specs[0]]["timings"]["run_with"] == [specs[1]]
    assert "run_with" not in entries["fica"]["timings"]
    for spec in specs[:2]:
        assert entries[spec]["episodes"] == evaluate(spec, suite)["episodes"]
    logs = []
    failing = [specs[0], "_plugin_isolators:MeanShiftRaises"]
    quiet["log"] = logs.append
    entries = run_suite(suite, failing, tmp_path / "failing", **quiet)["isolators"]
    assert any("run together failed" in line for line in logs)
    assert entries[specs[0]]["status"] == "ok" and "run_with" not in entries[specs[0]]["timings"]
    assert entries[failing[1]]["status"] == "failed"
    assert "reader exploded" in entries[failing[1]]["error"]


def test_the_board_shows_each_entrys_name_family_cost_and_card(tmp_path):
    from fdigym.benchmarks.board import board_rows, write_board
    from fdigym.benchmarks.registry import make_isolator
    from fdigym.isolation import Family, describe

    card = tmp_path / "mine.md"
    card.write_text("# mine\n\ntrained on 12 episodes\n")
    about = {
        "mlp-glr": describe(make_isolator("mlp-glr")),
        "glr-bank": describe(make_isolator("glr-bank")),
        "pkg:Mine": {"family": "rl", "code": "pkg:Mine", "parameters": 12, "card": str(card)},
        "_plugin_isolators:AlwaysWatch": describe(make_isolator("_plugin_isolators:AlwaysWatch")),
    }
    assert about["mlp-glr"]["family"] == Family.LEARNED.value
    assert about["mlp-glr"]["parameters"] > 0 and about["mlp-glr"]["card"].endswith("mlp-glr.md")
    assert about["glr-bank"] == {
        "family": "model-based",
        "code": "fdigym.baselines.glr:GLRBank",
        "description": make_isolator("glr-bank").description,
    }
    assert about["_plugin_isolators:AlwaysWatch"]["family"] == "unstated"
    names = {"pkg:Mine": "my isolator"}
    per_suite = {
        "standard/test": {
            "suite": {"name": "standard/test", "deadline_s": 5.0},
            "fdigym_version": "9.9",
            "commit": "abc123",
            "machine": {"cpu": "Some CPU", "cores": 2},
            "isolators": {
                spec: {
                    "status": "ok",
                    "name": names.get(spec, spec),
                    "about": found,
                    "metrics": {"score": 0.9, "us_per_engine_step": 2.5},
                }
                for spec, found in about.items()
            },
        }
    }
    rows = {r["isolator"]: r for r in board_rows(per_suite)}
    assert rows["pkg:Mine"]["name"] == "my isolator"
    assert rows["pkg:Mine"]["us_per_engine_step"] == 2.5
    write_board(per_suite, tmp_path / "board", {"standard/test": "standard-test"})
    md = (tmp_path / "board" / "leaderboard.md").read_text()
    assert "my isolator (pkg:Mine)" in md and "| rl |" in md and "| learned |" in md
    assert "[card](cards/pkg_Mine.md)" in md and "`fdigym.baselines.glr:GLRBank`" in md
    assert (tmp_path / "board" / "cards" / "pkg_Mine.md").read_text() == card.read_text()
    assert (tmp_path / "board" / "cards" / "mlp-glr.md").is_file()
    assert "fdigym 9.9, commit abc123, machine Some CPU (2 cores)" in md
    assert f"- **glr-bank**: {about['glr-bank']['description']}" in md
    assert "![score against cost](cost.png)" in md and (tmp_path / "board" / "cost.png").is_file()
    page = (tmp_path / "board" / "leaderboard.html").read_text()
    assert "href='cards/mlp-glr.html'" in page and "my isolator (pkg:Mine)" in page
    assert "fdigym 9.9, commit abc123" in page and "What each entry is" in page
    card_page = (tmp_path / "board" / "cards" / "pkg_Mine.html").read_text()
    assert "<pre># mine" in card_page and "trained on 12 episodes" in card_page


def test_replicas_are_read_from_their_records_only_with_the_weights_they_were_made_with(tmp_path):
    from fdigym.benchmarks.evaluation import evaluate
    from fdigym.benchmarks.shipped import recorded_replicas

    suite = builtin_suite("standard/test", size=8)
    entry = evaluate("mlp-glr@seed1", suite)
    assert len(entry["about"]["weights"]) == 64
    shipped = {"isolators": {"mlp-glr@seed1": entry, "mlp-glr@seed2": entry}}
    # seed 2's record was made with other weights than the installed ones: not read
    assert list(recorded_replicas(shipped, ["mlp-glr"])) == ["mlp-glr@seed1"]
    assert recorded_replicas(shipped, ["glr-bank"]) == {}  # its entry is not on this board
    assert recorded_replicas(shipped, ["mlp-glr", "mlp-glr@seed1"]) == {}  # computed instead
    logs = []
    found = run_suite(
        suite,
        ["gps-direction"],
        tmp_path,
        recorded={"mlp-glr@seed1": recorded_replicas(shipped, ["mlp-glr"])["mlp-glr@seed1"]},
        bounds=False,
        progress_bar=False,
        log=logs.append,
    )["isolators"]
    assert list(found) == ["gps-direction", "mlp-glr@seed1"]  # read beside what was asked
    assert found["mlp-glr@seed1"]["origin"] == "recorded"
    assert found["mlp-glr@seed1"]["episodes"] == entry["episodes"]
    assert found["gps-direction"]["origin"] == "computed"


def test_every_built_in_entry_reproduces_its_shipped_records_on_a_sample():
    from fdigym.benchmarks.evaluation import run_parts
    from fdigym.benchmarks.registry import BUILTIN_ISOLATORS
    from fdigym.benchmarks.scoring import EPISODE_COLUMNS
    from fdigym.benchmarks.shipped import MIN_SAMPLE, shipped_results
    from fdigym.benchmarks.suites import Suite

    suite = builtin_suite("standard/test")
    shipped = shipped_results(suite)
    rows = sorted(np.random.default_rng(7).choice(len(suite.episodes), MIN_SAMPLE, replace=False))
    sample = Suite(suite.name, suite.env_kwargs, [suite.episodes[k] for k in rows])
    parts = run_parts(list(BUILTIN_ISOLATORS), sample)
    for spec, part in zip(BUILTIN_ISOLATORS, parts, strict=True):
        stored = shipped["isolators"][spec]["episodes"]
        for column in EPISODE_COLUMNS:
            assert part["episodes"][column] == [stored[column][k] for k in rows], (spec, column)


def test_the_board_says_where_each_cost_was_timed():
    from fdigym.benchmarks.board import SHIPPED_MARK, _about_cells, cost_note

    shipped = {"cost_timed": "shipped", "us_per_engine_step": 5.0, "about": {}}
    here = {"cost_timed": "this run", "us_per_engine_step": 7.0, "about": {}}
    assert cost_note([shipped, shipped]) == (
        "Every cost was timed in the shipped run (its machine in the line above).",
        False,
    )
    assert cost_note([here])[1] is False and "this run" in cost_note([here])[0]
    note, marked = cost_note([shipped, here])
    assert marked and note.startswith(f"Costs marked {SHIPPED_MARK} were timed in the shipped")
    assert _about_cells({**shipped, "cost_mark": SHIPPED_MARK})[0] == "5.0*"
    assert _about_cells(here)[0] == "7.0"
