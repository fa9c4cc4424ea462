"""The multi-fault track: fdigym/GE21Multi-v0, its suites, the set metrics, the adapter, the
voting decode of sets and ``fdigym bench --track multi``."""

import json
import warnings
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import fdigym  # noqa: F401
from fdigym._blas import blas_kernels
from fdigym.benchmarks.cli import main
from fdigym.benchmarks.suites import MULTI_BOARD_SUITES, Suite, builtin_suite, save_suite
from fdigym.envs.config import FaultDistribution
from fdigym.envs.multi_env import GE21MultiEnv, GE21MultiVectorEnv
from fdigym.envs.rollout import run_set_episodes
from fdigym.faults import Fault
from fdigym.isolation import DeclareOnce, declare
from fdigym.metrics import DEFAULT_DEADLINE_S, SetKind, set_metrics
from fdigym.splits import SEED_RANGES, check_seed_allowed

A8_BIAS = {"component": "A8", "shape": "bias", "magnitude": 0.05, "onset": 2.0}
N2_BIAS = {"component": "N2", "shape": "bias", "magnitude": 0.05, "onset": 4.0}
PAIR = {"operating_point": 6.0, "faults": [A8_BIAS, N2_BIAS]}
SHORT = {"episode_seconds": 8.0}


def test_the_multi_env_passes_gymnasium_check_env_and_is_registered():
    env = gym.make("fdigym/GE21Multi-v0")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=True)
    assert env.action_space == gym.spaces.Discrete(7)
    venv = gym.make_vec("fdigym/GE21Multi-v0", 3, vectorization_mode="vector_entry_point")
    assert isinstance(venv.unwrapped, GE21MultiVectorEnv)


def test_a_multi_env_row_is_the_single_env_bit_for_bit_while_it_declares():
    multi, single = GE21MultiEnv(**SHORT), gym.make("fdigym/GE21-v0", **SHORT)
    obs, info = multi.reset(seed=5, options=PAIR)
    reference, _ = single.reset(seed=5, options=PAIR)
    assert np.array_equal(obs, reference) and info["declared"] == [False] * 6
    total, steps = 0.0, 0
    for k in range(400):
        # declare A8 at 3.02 s, N2 twice (4.8 s and again), WF36 (never faulty) at 6 s
        action = {150: declare(2), 239: declare(3), 260: declare(3), 299: declare(0)}.get(k, 0)
        obs, reward, terminated, truncated, info = multi.step(action)
        reference, *_ = single.step(0)
        assert np.array_equal(obs, reference) and not terminated
        total, steps = total + reward, steps + 1
        if truncated:
            break
    assert steps == 400 and truncated
    assert info["declared"] == [True, False, True, True, False, False]
    np.testing.assert_allclose(info["declared_at"][:4], [6.0, np.nan, 3.02, 4.8])
    # minus the Bayes risk: 10 for WF36, 0.1/s of A8 (1.02 s) and N2 (0.8 s) undeclared
    assert total == pytest.approx(-(10.0 + 0.1 * 1.02 + 0.1 * 0.8))
    with pytest.raises(RuntimeError):
        multi.step(0)


def test_vector_rows_equal_the_single_multi_env_and_the_outcome_reward_is_refused():
    venv = GE21MultiVectorEnv(num_envs=2, **SHORT)
    obs, _ = venv.reset(seed=[5, 9], options={"per_env": [PAIR, None]})
    env = GE21MultiEnv(**SHORT)
    first, _ = env.reset(seed=9)
    assert np.array_equal(obs[1], first)
    for k in range(60):
        actions = np.array([0, declare(4) if k == 30 else 0])
        obs, reward, *_ = venv.step(actions)
        single, single_reward, *_ = env.step(int(actions[1]))
        assert np.array_equal(obs[1], single) and reward[1] == single_reward
    with pytest.raises(ValueError, match="reward_correct"):
        GE21MultiVectorEnv(num_envs=1, reward_correct=2.0)


def test_the_fault_distribution_draws_pairs_only_when_asked():
    rng = np.random.default_rng(3)
    single = FaultDistribution().sample(rng)
    assert len(single) == 1
    pairs = [
        FaultDistribution(probability=1.0, second_fault_probability=1.0).sample(rng)
        for _ in range(40)
    ]
    assert all(len(p) == 2 and p[0]["component"] != p[1]["component"] for p in pairs)
    lags = [p[1]["onset"] - p[0]["onset"] for p in pairs]
    assert any(lag == 0.0 for lag in lags) and all(lag == 0.0 or 1.0 <= lag <= 10.0 for lag in lags)
    with pytest.raises(ValueError, match="second_fault_probability"):
        FaultDistribution(second_fault_probability=1.5)


def test_multi_suites_hold_every_kind_inside_the_deadline_on_held_out_seeds():
    suite = builtin_suite("multi/test")
    assert suite.env_id == "fdigym/GE21Multi-v0" and len(suite.episodes) >= 2000
    kinds = [SetKind.of([f.component for f in e.faults]) for e in suite.episodes]
    assert {k: kinds.count(k) for k in SetKind} == {
        SetKind.NONE: 210,
        SetKind.SINGLE: 420,
        SetKind.ACTUATOR_PAIR: 420,
        SetKind.SENSOR_PAIR: 420,
        SetKind.MIXED_PAIR: 630,
    }
    pairs = [e for e in suite.episodes if len(e.faults) == 2]
    together = sum(e.faults[0].onset == e.faults[1].onset for e in pairs)
    assert 0.4 < together / len(pairs) < 0.6
    last = max(max(f.onset for f in e.faults) for e in suite.episodes if e.faults)
    assert last + DEFAULT_DEADLINE_S <= suite.config.episode_seconds
    for name in ("multi/test", "multi/dev", "multi/shift"):
        with pytest.raises(ValueError, match="held-out"):
            check_seed_allowed(SEED_RANGES[name][0])
    seeds = {name: {e.seed for e in builtin_suite(name).episodes} for name in MULTI_BOARD_SUITES}
    assert not seeds["multi/test"] & seeds["multi/shift"]


def _faults(*specs):
    return [Fault.from_dict(s, ("WF36", "STP48", "A8", "N2", "N25", "PS3")) for s in specs]


def test_set_metrics_of_hand_computed_episodes():
    a8 = {"component": "A8", "shape": "bias", "magnitude": 0.1, "onset": 2.0}
    n2_late = {"component": "N2", "shape": "bias", "magnitude": 0.1, "onset": 6.0}
    n25 = {"component": "N25", "shape": "bias", "magnitude": 0.1, "onset": 2.0}
    nan = np.nan
    faults = [
        _faults(a8, n2_late),  # staggered: A8 at 3 s (1 s), N2 at 12 s (6 s: too late)
        _faults(a8, n25),  # simultaneous: both within 5 s
        _faults(a8, n2_late),  # N2 declared at 4 s, before its onset: a false alarm
        _faults(),  # fault free, nothing declared
        _faults(),  # fault free, PS3 declared: a false alarm
        _faults(a8),  # single, plus WF36 (never faulty) declared: not exact
    ]
    declared_at = np.array(
        [
            [nan, nan, 3.0, 12.0, nan, nan],
            [nan, nan, 2.5, nan, 6.5, nan],
            [nan, nan, 3.0, 4.0, nan, nan],
            [nan] * 6,
            [nan, nan, nan, nan, nan, 9.0],
            [8.0, nan, 2.1, nan, nan, nan],
        ]
    )
    m = set_metrics(faults, declared_at, deadline_s=5.0)
    # kinds: mixed pairs (episodes 0-2: A8 with a sensor), none (3, 4), single (5)
    assert m["exact_by_kind"]["mixed pair"]["value"] == pytest.approx(1 / 3)
    assert m["exact_by_kind"]["none"]["value"] == 0.5
    assert m["exact_by_kind"]["single"]["value"] == 0.0
    assert m["score"] == pytest.approx((1 / 3 + 0.5 + 0.0) / 3)
    assert m["exact_set_accuracy"] == pytest.approx(2 / 6)
    # faults: 7, isolated within 5 s: A8 x4 (episodes 0, 1, 2, 5), N25 (episode 1)
    assert m["fault_recall"]["count"] == 5 and m["fault_recall"]["of"] == 7
    assert m["false_alarms"] == 3  # N2 early, PS3 fault free, WF36 never faulty
    assert m["fault_free_false_alarm_rate"]["value"] == 0.5
    # Jaccard: 2/2 (N2 late still isolates it), 2/2, 1/3, 1, 0/1, 1/2
    assert m["jaccard"] == pytest.approx((1 + 1 + 1 / 3 + 1 + 0 + 0.5) / 6)
    assert m["delays_s"]["first"]["count"] == 3  # A8 in episodes 0, 1, 2
    assert m["delays_s"]["second"]["median"] == pytest.approx(5.25)  # 6 s and 4.5 s
    curve = dict((d, v) for d, v in m["exact_vs_deadline"])
    assert curve[5.0] == pytest.approx(m["score"])
    with pytest.raises(ValueError, match="declared_at has shape"):
        set_metrics(faults, declared_at[:, :5])


class _DeclaresEveryStep:
    name, obs_mode = "every-step", "raw"

    def reset(self, n_envs, seed=None):
        self.n = n_envs

    def act(self, obs, done):
        return np.full(self.n, declare(2))


def test_the_adapter_keeps_a_single_fault_isolators_first_declaration():
    options = [PAIR, {"operating_point": 6.0, "faults": []}]
    records = run_set_episodes(_DeclaresEveryStep(), options, seed=[5, 6], env_kwargs=SHORT)
    np.testing.assert_array_equal(records.declared_at[:, 2], [0.02, 0.02])
    assert np.isnan(np.delete(records.declared_at, 2, axis=1)).all()
    assert DeclareOnce(_DeclaresEveryStep()).name == "every-step"


def test_the_voting_decode_isolates_the_papers_double_sensor_case():
    from fdigym.baselines.gps import GPSVotingSets

    suite = builtin_suite("multi/paper")
    cases = [e for e in suite.episodes if [f.component for f in e.faults] == ["N2", "PS3"]]
    assert len(cases) == 4  # simultaneous and staggered, -5 % and -10 %
    iso = GPSVotingSets(task=suite.env_kwargs)
    records = run_set_episodes(
        iso, [e.options for e in cases], seed=[e.seed for e in cases], env_kwargs=suite.env_kwargs
    )
    declared = ~np.isnan(records.declared_at)
    np.testing.assert_array_equal(declared, [[0, 0, 0, 1, 0, 1]] * 4)
    m = set_metrics([e.faults for e in cases], records.declared_at)
    assert m["exact_set_accuracy"] == 1.0


def test_bench_track_multi_writes_the_tracks_board(tmp_path, capsys):
    test = builtin_suite("multi/test")
    small = Suite("multi-small", {}, test.episodes[:10], env_id=test.env_id)
    path = tmp_path / "small.json"
    save_suite(small, path)
    out = tmp_path / "out"
    argv = ["bench", "--track", "multi", "--suite", str(path), "--out", str(out)]
    status = main(
        [*argv, "--isolator", "gps-voting-sets", "--isolator", "cusum-gpv", "--no-progress"]
    )
    assert status == 0
    board = json.loads((out / "board.json").read_text())["tracks"]["multi"]
    assert [r["entry"] for r in board["rows"]] != []
    rows = {r["entry"]: r for r in board["rows"]}
    assert rows["cusum-gpv"]["adapter"] and not rows["gps-voting-sets"]["adapter"]
    assert (out / "multi.html").is_file() and (out / "multi_kinds.png").is_file()
    assert "multi-fault track" in capsys.readouterr().out
    assert main(["bench", "--track", "multi", "--suite", "standard/test", "--out", str(out)]) == 2
    assert main(["bench", "--suite", str(path), "--out", str(out)]) == 2


def test_the_set_banks_hypotheses_are_the_single_columns_paired():
    from fdigym.baselines.glr_sets import PAIR_HYPOTHESIS, PAIRS, GLRSetBank

    bank = GLRSetBank(task={}, threshold=50.0)
    sig = bank._sig[10]  # a grid node: (steps, 21, 7, 2, 3)
    assert sig.shape[1:] == (21, 7, 2, 3) and len(PAIRS) == 15
    a, b = 1, 4  # STP48 with N25
    h = PAIR_HYPOTHESIS[a, b]
    np.testing.assert_array_equal(sig[:, h, 0, 0], sig[:, a, 0, 0])  # together: both steps
    np.testing.assert_array_equal(sig[:, h, 0, 1], sig[:, b, 0, 0])
    settled = sig[:, a, 6, 0]  # the settled profile: a constant, the step's steady response
    np.testing.assert_allclose(settled, np.broadcast_to(settled[0], settled.shape))
    np.testing.assert_allclose(settled[0], sig[-1, a, 0, 0], rtol=0.05, atol=1e-3)
    np.testing.assert_array_equal(sig[:, h, 2, 0], settled)  # a settled, b starting
    assert PAIR_HYPOTHESIS[b, a] == h and PAIR_HYPOTHESIS[a, a] == -1


def test_the_set_bank_declares_a_second_sensor_and_nothing_in_a_fault_free_engine():
    from fdigym.baselines.glr_sets import GLRSetBank

    def bias(component, onset):
        return {"component": component, "shape": "bias", "magnitude": 0.03, "onset": onset}

    cases = [[bias("N2", 3.0), bias("PS3", 8.0)], [bias("A8", 3.0), bias("N2", 3.0)]]
    cases += [[bias("N25", 3.0)], []]
    cases[1][0]["magnitude"] = 0.05
    options = [{"operating_point": 6.0, "faults": c} for c in cases]
    bank = GLRSetBank(task={}, threshold=42.41)  # the default second threshold, 1.5
    declared = run_set_episodes(bank, options, seed=[12, 14, 15, 16]).declared_at
    np.testing.assert_allclose(declared[0, [3, 5]], [3.14, 8.3])  # staggered sensors
    np.testing.assert_allclose(declared[1, [2, 3]], [3.92, 3.12])  # together: A8 and N2
    np.testing.assert_allclose(declared[2, 4], 3.1)  # a single fault: one declaration
    assert np.isnan(declared[3]).all()  # fault free: none
    assert np.isfinite(declared).sum() == 5
    with pytest.raises(ValueError, match="second_threshold"):
        GLRSetBank(task={}, threshold=42.41, second_threshold=0.0)


def test_the_multi_label_classifier_trains_saves_and_declares(tmp_path):
    from fdigym.agents.multi_label import MultiLabelSettings, SetClassifier, train_set_classifier

    path = tmp_path / "sets.pt"
    info = train_set_classifier(path, MultiLabelSettings(episodes=30, epochs=2), progress=False)
    assert info["train_episodes"] == 27 and info["rows"] > 0
    assert "fdigym train multi-label" in path.with_suffix(".md").read_text()
    iso = SetClassifier.from_checkpoint(path)
    assert iso.settings.loops == ("closed", "open")
    iso.threshold = -1e9  # every ready component is above it, and above the least logit:
    iso.settings = replace(iso.settings, least_logit=-1e9)
    options = [PAIR]
    declared = run_set_episodes(iso, options, seed=[5], env_kwargs=SHORT).declared_at
    # after the start-up reference, one component per sample, every one within 6 samples
    times = np.sort(declared[0])
    assert np.isfinite(times).all() and np.allclose(np.diff(times), 0.02)
    with pytest.raises(ValueError, match="checkpoint"):
        SetClassifier.from_checkpoint(tmp_path / "missing.pt")


def test_the_classifiers_rows_are_those_of_the_loop_asked():
    from fdigym.agents.multi_label import set_dataset, training_episodes

    episodes = training_episodes(2)
    closed, labels, _ = set_dataset(episodes, 50)
    opened, same_labels, _ = set_dataset(episodes, 50, env_kwargs={"loop": "open"})
    assert np.array_equal(labels, same_labels) and not np.allclose(closed, opened)


def test_the_shipped_track_reproduces_and_the_docs_page_shows_it():
    from fdigym.benchmarks.multi_report import DOCS_PAGE, MARKERS, docs_section, shipped_track
    from fdigym.benchmarks.multi_track import evaluate_sets, track_board, track_suites
    from fdigym.benchmarks.set_limit import SET_LIMIT, set_limit_bound

    shipped = shipped_track()
    assert shipped is not None and shipped["fdigym"] == fdigym.__version__
    suites = track_suites(list(shipped["suites"]))
    for suite in suites:
        assert shipped["suites"][suite.name]["suite"]["digest"] == suite.digest
    page = DOCS_PAGE.read_text().split(MARKERS[0])[1].split(MARKERS[1])[0]
    assert page.strip() == docs_section(track_board(shipped["suites"], suites)).strip()
    paper = next(s for s in suites if s.name == "multi/paper")
    recorded = shipped["suites"]["multi/paper"]["isolators"]
    # Noise-free near ties follow the BLAS kernel's last bits: under the kernel the track was
    # shipped with every declaration reproduces; under another, at most 2 of 21 episodes differ
    # per entry (and the verification sample recomputes such an entry).
    same_kernel = shipped["machine"]["blas"] == blas_kernels()
    for spec in ("gps-voting-sets", "glr-sets", "mlp-glr-sets", "glr-bank"):
        again = evaluate_sets(spec, paper)["declared_at"]
        differ = sum(a != b for a, b in zip(again, recorded[spec]["declared_at"], strict=True))
        assert differ == 0 if same_kernel else differ <= 2, (spec, differ)
    bound = shipped["suites"]["multi/paper"]["bounds"][SET_LIMIT]
    assert set_limit_bound(paper)["declared_at"] == bound["declared_at"]


def test_a_new_entry_reads_the_shipped_entries_checked_and_recomputes_one_that_differs(tmp_path):
    import copy

    from fdigym.benchmarks.multi_report import shipped_track
    from fdigym.benchmarks.multi_track import run_track, shipped_entries, track_suites

    (paper,) = track_suites(["multi/paper"])
    document = copy.deepcopy(shipped_track())
    document["suites"] = {"multi/paper": document["suites"]["multi/paper"]}
    recorded = document["suites"]["multi/paper"]["isolators"]
    kept = {n: recorded[n] for n in ("gps-voting-sets", "glr-bank")}
    original = copy.deepcopy(kept["glr-bank"]["declared_at"])
    kept["glr-bank"]["declared_at"][0][0] = 1.23  # an edited record: not the entry's
    document["suites"]["multi/paper"]["isolators"] = kept
    assert set(shipped_entries([paper], ["cusum-gpv"], document)) == set(kept)
    assert shipped_entries([paper], ["cusum-gpv"], {**document, "fdigym": "0.0.0"}) == {}
    results = run_track(
        [paper], ["cusum-gpv"], tmp_path, shipped=document, bounds=False, progress_bar=False
    )
    entries = results["multi/paper"]["isolators"]
    assert list(entries)[0] == "cusum-gpv" and set(entries) == {"cusum-gpv", *kept}
    assert entries["gps-voting-sets"]["origin"] == "shipped"
    assert "origin" not in entries["glr-bank"] and entries["glr-bank"]["declared_at"] == original


def test_the_classifier_declares_no_component_below_the_least_logit():
    import torch

    from fdigym.agents.multi_label import MultiLabelSettings, SetClassifier, SetFeatures

    class Constant(torch.nn.Module):
        def forward(self, x):
            return torch.tensor([4.0, 2.0, -1.0, 3.5, 0.0, 2.9]).expand(len(x), 6)

    width = SetFeatures.features
    normalization = (np.zeros(width), np.ones(width))
    iso = SetClassifier(Constant(), normalization, MultiLabelSettings(), SHORT, threshold=-1e9)
    declared = run_set_episodes(iso, [PAIR], seed=[5], env_kwargs=SHORT).declared_at
    # the calibrated threshold is far below: the least logit (3) decides, first and second
    assert np.isfinite(declared[0]).tolist() == [True, False, False, True, False, False]
