"""Learned isolators: datasets, torch classifiers, checkpoints, the SB3 adapter and the
shipped models."""

import numpy as np
import pytest
import torch
from stable_baselines3.common.vec_env import DummyVecEnv

from fdigym.agents.architectures import ARCHITECTURES, CONSTANT_FEATURE_STD, build_model
from fdigym.agents.classifiers import (
    EXACT_BATCH,
    LearnedIsolator,
    load_checkpoint,
    save_checkpoint,
    shipped_classifier,
)
from fdigym.agents.common import checkpoint_digest, torch_threads
from fdigym.agents.datasets import (
    generate_dataset,
    labels_over_time,
    load_dataset,
    sample_mask,
    save_dataset,
    training_episodes,
)
from fdigym.agents.features import (
    GLR_FEATURE_BANK,
    GLR_FEATURES,
    GLR_PROFILES,
    GLRStream,
    WindowStream,
)
from fdigym.agents.pretrained import CLASSIFIERS, SHIPPED
from fdigym.agents.rl import RLIsolator
from fdigym.agents.rl.env import SB3VecEnv
from fdigym.benchmarks.registry import make_isolator
from fdigym.benchmarks.suites import builtin_suite
from fdigym.envs.episodes import SHIFT_ENV_KWARGS
from fdigym.envs.ge21_env import GE21Env
from fdigym.envs.innovation_features import INNOVATION_FEATURES
from fdigym.envs.reference import REFERENCE_TIME
from fdigym.envs.rollout import run_episodes
from fdigym.metrics import Outcome
from fdigym.splits import SEED_RANGES

TRAIN0 = SEED_RANGES["standard/train"][0]
#: Families that classify one sample of their stream, and the stream's width.
ONE_SAMPLE = {"mlp-innov": INNOVATION_FEATURES, "mlp-glr": GLR_FEATURES}
A8_AT_2S = {
    "operating_point": 9.0,
    "faults": [{"component": "A8", "shape": "bias", "magnitude": -0.05, "onset": 2.0}],
}


def small_dataset(kind="cnn-raw", n=3, window=10, stride=5, samples=None):
    return generate_dataset(
        [TRAIN0 + k for k in range(n)],
        [A8_AT_2S] * n,
        kind=kind,
        window=window,
        stride=stride,
        samples_per_episode=samples,
        progress=False,
    )


def test_dataset_labels_match_the_forced_faults():
    data = small_dataset()
    # Every 5th sample once the 10-sample window is full and cnn-raw's start-up reference
    # (40 samples) learned.
    ends = np.arange(round(REFERENCE_TIME / 0.02), 1001, 5)
    assert data.X.shape == (3 * len(ends), 10, 6) and data.X.dtype == np.float32
    t_end = np.tile(ends * 0.02, 3)
    np.testing.assert_array_equal(data.y, np.where(t_end >= 2.0 - 1e-9, 3, 0))
    np.testing.assert_array_equal(np.bincount(data.episode), [len(ends)] * 3)
    labels = labels_over_time(
        [[{"component": "N2", "onset": 0.04}, {"component": "PS3", "onset": 0.02}]], 3, 0.02
    )
    assert labels.tolist() == [[0, 6, 6, 6]]


@pytest.mark.parametrize("suite", ["standard/test", "shift"])
def test_generation_from_held_out_seeds_is_refused(suite):
    with pytest.raises(ValueError, match=suite):
        generate_dataset([SEED_RANGES[suite][0]], [A8_AT_2S], kind="cnn-raw", progress=False)


def test_training_episodes_come_from_the_train_range():
    seeds, options = training_episodes(5, first=10)
    assert seeds == [TRAIN0 + k for k in range(10, 15)] and len(options) == 5
    assert all("deterioration" not in o for o in options)


def test_training_episodes_randomize_the_age_and_keep_the_fault():
    plain = training_episodes(200)[1]
    aged = training_episodes(200, deterioration=(0.2, 0.9))[1]
    ages = np.array([o["deterioration"] for o in aged])
    assert 0.2 <= ages.min() and ages.max() <= 0.9 and ages.std() > 0.15
    assert [o["faults"] for o in aged] == [o["faults"] for o in plain]
    with pytest.raises(ValueError, match="deterioration"):
        training_episodes(2, deterioration=(0.5, 1.5))


def test_drawn_samples_fall_half_in_the_decision_horizon():
    mask = sample_mask([TRAIN0 + k for k in range(40)], [A8_AT_2S] * 40, 1000, 0.02, 5, 20)
    steps = np.nonzero(mask)[1]
    inside = np.mean((steps >= 100) & (steps <= 350))  # onset 2 s to the 5 s horizon
    assert 0.5 < inside < 0.75  # half drawn there, a quarter of the other half: 0.625
    assert 15 <= mask.sum(axis=1).min() and mask.sum(axis=1).max() <= 20  # repeats merge
    fault_free = sample_mask([TRAIN0], [{"faults": []}], 1000, 0.02, 5, 20)
    assert np.nonzero(fault_free)[1].max() > 350


def test_dataset_samples_do_not_depend_on_chunks_or_workers():
    seeds, options = training_episodes(6, deterioration=(0.0, 1.0))
    kwargs = {"kind": "mlp-innov", "window": 1, "samples_per_episode": 6, "progress": False}
    one = generate_dataset(seeds, options, chunk=6, workers=1, **kwargs)
    shared = generate_dataset(seeds, options, chunk=2, workers=2, **kwargs)
    np.testing.assert_array_equal(one.X, shared.X)
    np.testing.assert_array_equal(one.y, shared.y)
    np.testing.assert_array_equal(one.episode, shared.episode)
    assert set(one.episode) == set(range(6))


def test_dataset_round_trip_and_bad_files(tmp_path):
    data = small_dataset(n=1)
    save_dataset(data, tmp_path / "d.npz")
    again = load_dataset(tmp_path / "d.npz")
    np.testing.assert_array_equal(again.X, data.X)
    assert again.meta == data.meta and again.meta["kind"] == "cnn-raw"
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not an fdigym dataset"):
        load_dataset(tmp_path / "bad.npz")


@pytest.mark.parametrize("kind", list(ARCHITECTURES))
def test_each_classifier_trains_and_its_loss_falls(kind):
    torch.manual_seed(0)
    window = 1 if kind in ONE_SAMPLE else 25
    data = small_dataset(kind, n=2, window=window)
    keep = np.r_[0:64, len(data.y) - 64 : len(data.y)]  # fault-free and faulty windows
    X, y = torch.from_numpy(data.X[keep]), torch.from_numpy(data.y[keep])
    model = build_model(kind, window, X.shape[-1])
    model.standardize.mean.copy_(X.reshape(-1, X.shape[-1]).mean(0))
    model.standardize.std.copy_(X.reshape(-1, X.shape[-1]).std(0).clamp_min(1e-6))
    with torch.no_grad():
        Z = model.prepare(torch.cat([X] * 4))[: len(X)]  # MiniRocket fits on 512 windows
    optimiser = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(25):
        loss = torch.nn.functional.cross_entropy(model.trained_part(Z), y)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.5 * losses[0]


@pytest.mark.parametrize("kind", list(ARCHITECTURES))
def test_checkpoint_round_trip_gives_identical_outputs(kind, tmp_path):
    features = {"raw": 6, "gpv": 12, "both": 18}[ARCHITECTURES[kind].obs_mode]
    window = 1 if kind in ONE_SAMPLE else 25
    features = ONE_SAMPLE.get(kind, features)
    model = build_model(kind, window, features).eval()
    with torch.no_grad():
        model.prepare(torch.randn(600, window, features))  # MiniRocket: its fitted transform
    save_checkpoint(tmp_path / "m.pt", model, kind, window, 0.7, 4, {"note": "test"})
    again, data = load_checkpoint(tmp_path / "m.pt")
    x = torch.randn(8, window, features)
    with torch.no_grad():
        torch.testing.assert_close(model(x), again(x), rtol=0, atol=0)
    assert data["threshold"] == 0.7 and data["persistence"] == 4


def test_a_loaded_minirocket_transforms_with_the_kernels_it_was_trained_on(tmp_path):
    from fdigym.agents.architectures import ROCKET_PARAMETERS

    torch.manual_seed(0)
    model = build_model("minirocket-raw", 25, 6).eval()
    with torch.no_grad():
        model.prepare(torch.randn(600, 25, 6))
    fitted = [getattr(model, name).clone() for name, _ in ROCKET_PARAMETERS]
    assert all(p.numel() for p in fitted)
    save_checkpoint(tmp_path / "m.pt", model, "minirocket-raw", 25, 0.7, 4, {})
    state = torch.load(tmp_path / "m.pt", weights_only=True)["state_dict"]
    # Windows a refit would draw other biases from: the stored ones are used, not a refit.
    state["fit_sample"] = 3.0 * torch.randn_like(state["fit_sample"])
    again = build_model("minirocket-raw", 25, 6).eval()
    again.load_state_dict(state)
    x = torch.randn(8, 25, 6)
    with torch.no_grad():
        torch.testing.assert_close(model(x), again(x), rtol=0, atol=0)
    for (name, _), value in zip(ROCKET_PARAMETERS, fitted, strict=True):
        assert torch.equal(getattr(again, name), value)


class Payload:
    """Pickling this class would run code on load; weights_only refuses it."""


def test_corrupt_or_foreign_checkpoints_give_clear_errors(tmp_path):
    (tmp_path / "junk.pt").write_bytes(b"\x00garbage")
    with pytest.raises(ValueError, match="not a loadable fdigym checkpoint"):
        load_checkpoint(tmp_path / "junk.pt")
    torch.save({"format": "someone/else", "weights": torch.zeros(2)}, tmp_path / "foreign.pt")
    with pytest.raises(ValueError, match="not an fdigym classifier checkpoint"):
        load_checkpoint(tmp_path / "foreign.pt")
    torch.save({"format": "fdigym.classifier/1", "obj": Payload()}, tmp_path / "unsafe.pt")
    with pytest.raises(ValueError, match="not a loadable"):
        load_checkpoint(tmp_path / "unsafe.pt")
    with pytest.raises(ValueError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")
    with pytest.raises(ValueError, match="not an fdigym RL checkpoint"):
        RLIsolator.from_checkpoint(tmp_path / "foreign.pt")


def test_tampered_checkpoints_and_bad_headers_are_refused(tmp_path):
    model = build_model("cnn-raw", 25, 6).eval()
    save_checkpoint(tmp_path / "m.pt", model, "cnn-raw", 25, 0.7, 4, {})
    data = torch.load(tmp_path / "m.pt", weights_only=True)
    name = next(iter(data["state_dict"]))
    flipped = {**data, "state_dict": dict(data["state_dict"])}
    weights = flipped["state_dict"][name].clone()
    weights.view(-1).view(torch.uint8)[0] ^= 1  # one flipped bit
    flipped["state_dict"][name] = weights
    torch.save(flipped, tmp_path / "flipped.pt")
    with pytest.raises(ValueError, match="do not match their SHA-256"):
        load_checkpoint(tmp_path / "flipped.pt")
    torch.save({k: v for k, v in data.items() if k != "sha256"}, tmp_path / "old.pt")
    with pytest.raises(ValueError, match="no SHA-256"):
        load_checkpoint(tmp_path / "old.pt")
    unsealed = {k: v for k, v in data.items() if k != "checkpoint_sha256"}
    torch.save(unsealed, tmp_path / "unsealed.pt")
    with pytest.raises(ValueError, match="no SHA-256 of its header"):
        load_checkpoint(tmp_path / "unsealed.pt")
    for field, bad in (
        ("threshold", float("nan")),
        ("threshold", 1e9),
        ("persistence", 0),
        ("persistence", 1_000_000),
        ("window", 2.5),
        ("window_reference_time", None),  # trained on unreferenced windows
    ):
        # An edited header value is refused by the checksum; resealed, by the field's check.
        torch.save({**data, field: bad}, tmp_path / "bad.pt")
        with pytest.raises(ValueError, match="header does not match its SHA-256"):
            load_checkpoint(tmp_path / "bad.pt")
        edited = {**data, field: bad}
        torch.save({**edited, "checkpoint_sha256": checkpoint_digest(edited)}, tmp_path / "bad.pt")
        if field in ("threshold", "persistence") and bad in (1e9, 1_000_000):
            load_checkpoint(tmp_path / "bad.pt")  # in range: only the checksum guards it
            continue
        with pytest.raises(ValueError, match=f"field '{field}'"):
            load_checkpoint(tmp_path / "bad.pt")


def test_a_checkpoint_loads_only_under_its_own_family_name(tmp_path):
    from fdigym.agents.classifiers import LearnedIsolator
    from fdigym.benchmarks.registry import checkpoint_factory

    save_checkpoint(
        tmp_path / "mlp-innov.pt", build_model("cnn-raw", 25, 6), "cnn-raw", 25, 0.7, 4, {}
    )
    with pytest.raises(ValueError, match="a cnn-raw checkpoint cannot be loaded under the name"):
        LearnedIsolator.from_checkpoint(tmp_path / "mlp-innov.pt", name="mlp-innov")
    with pytest.raises(ValueError, match="cannot be loaded under the name 'mlp-innov'"):
        checkpoint_factory(str(tmp_path / "mlp-innov.pt"))()
    (tmp_path / "mlp-innov.pt").rename(tmp_path / "mine.pt")
    assert checkpoint_factory(str(tmp_path / "mine.pt"))().name == "mine"
    assert LearnedIsolator.from_checkpoint(tmp_path / "mine.pt").name == "cnn-raw"


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_checkpoints_carry_the_sha256_of_their_weights(name):
    from fdigym.agents.common import read_checkpoint, weights_digest
    from fdigym.agents.common import shipped_checkpoint as checkpoint
    from fdigym.agents.pretrained import CLASSIFIERS

    fmt, what = (
        ("fdigym.classifier/1", "classifier") if name in CLASSIFIERS else ("fdigym.rl/2", "RL")
    )
    data = read_checkpoint(checkpoint(name), fmt, what)
    assert data["sha256"] == weights_digest(data["state_dict"])


def always_n2(window=5):
    model = build_model("cnn-raw", window, 6)
    with torch.no_grad():
        for p in model.parameters():
            p.zero_()
        model.net[-1].bias[4] = 10.0  # always "N2"
    return model


def test_learned_isolator_declares_after_warm_up_and_persistence_and_restarts():
    isolator = LearnedIsolator(always_n2(), name="t", window=5, threshold=5.0, persistence=3)
    isolator.reset(2)
    warm_up = round(REFERENCE_TIME / 0.02)
    actions = [
        isolator.act(np.zeros((2, 6)), np.zeros(2, bool)).tolist() for _ in range(warm_up + 2)
    ]
    # The window is full at the 5th sample, the start-up reference learned at the 40th; then
    # 3 samples above threshold.
    assert actions == [[0, 0]] * (warm_up + 1) + [[4, 4]]
    assert isolator.act(np.zeros((2, 6)), np.array([False, True])).tolist() == [4, 0]


def test_learned_isolator_runs_inference_on_its_thread_count():
    seen = []
    model = always_n2()
    model.register_forward_hook(lambda *_: seen.append(torch.get_num_threads()))
    before = torch.get_num_threads()
    for threads in (1, 2):
        isolator = LearnedIsolator(
            model, name="t", window=5, threshold=5.0, persistence=3, threads=threads
        )
        isolator.reset(1)
        isolator.act(np.zeros((1, 6)), np.zeros(1, bool))
    assert seen == [1, 2] and torch.get_num_threads() == before
    with pytest.raises(ValueError, match="threads=0"):
        LearnedIsolator(model, name="t", window=5, threshold=5.0, persistence=3, threads=0)


DETERMINISTIC = {
    "noise": None,
    "operating_point": 9.0,
    "episode_seconds": 0.5,
    "fault_distribution": {
        "probability": 1.0,
        "components": ["PS3"],
        "shapes": ["bias"],
        "magnitude": [-0.05],
        "onset": 0.2,
    },
}


def test_sb3_adapter_matches_dummy_vec_env():
    ours = SB3VecEnv(3, **DETERMINISTIC)
    theirs = DummyVecEnv([lambda: GE21Env(**DETERMINISTIC) for _ in range(3)])
    for venv in (ours, theirs):
        venv.seed(5)
    np.testing.assert_allclose(ours.reset(), theirs.reset(), atol=1e-7)
    rng = np.random.default_rng(0)
    for _ in range(60):
        actions = np.where(rng.random(3) < 0.05, rng.integers(1, 7, 3), 0)
        a, b = ours.step(actions), theirs.step(actions)
        np.testing.assert_allclose(a[0], b[0], atol=1e-7)
        np.testing.assert_allclose(a[1], b[1], atol=1e-7)
        np.testing.assert_array_equal(a[2], b[2])
        for info_a, info_b in zip(a[3], b[3], strict=True):
            assert ("terminal_observation" in info_a) == ("terminal_observation" in info_b)
            if "terminal_observation" in info_b:
                np.testing.assert_allclose(
                    info_a["terminal_observation"], info_b["terminal_observation"], atol=1e-7
                )
                # The horizon is part of the Bayes risk: our episode ends are terminal.
                assert info_a["TimeLimit.truncated"] is False


@pytest.mark.parametrize("name", SHIPPED)
def test_each_shipped_model_loads_and_acts_in_the_vector_env(name):
    isolator = make_isolator(name)
    records = run_episodes(
        isolator, [A8_AT_2S, {"faults": []}] * 2, seed=3, env_kwargs={"episode_seconds": 4.0}
    )
    assert set(records.outcome) <= {o.label for o in Outcome}
    assert len(records.outcome) == 4


@pytest.mark.parametrize("name", CLASSIFIERS)
def test_shipped_classifier_reproduces_its_recorded_validation(name):
    from fdigym.agents.common import shipped_checkpoint as checkpoint
    from fdigym.agents.train import ClassifierSettings, validation_episodes, validation_metrics

    card = load_checkpoint(checkpoint(name))[1]["info"]
    settings = {**card["settings"], "deterioration": tuple(card["settings"]["deterioration"])}
    seeds, options = validation_episodes(ClassifierSettings(**settings))
    assert [seeds[0], seeds[-1]] == card["validation_seeds"]
    metrics = validation_metrics(make_isolator(name), options, seed=seeds)
    # The same episodes and weights: equal but for float summation order across thread counts.
    # One changed declaration of 700 episodes (100 per class) moves the balanced accuracy by
    # 0.0014 and the false-alarm rate by 0.01: the tolerances allow three.
    recorded = card["validation"]
    assert metrics["balanced_accuracy"] == pytest.approx(recorded["balanced_accuracy"], abs=0.005)
    assert metrics["false_alarm_rate"] == pytest.approx(recorded["false_alarm_rate"], abs=0.031)


def test_a_strided_model_is_evaluated_every_stride_samples_from_its_first_ready_one():
    class Echo(torch.nn.Module):
        """Logits of class 1 = the window's last first-channel value; counts its rows."""

        obs_mode, observe_operating_point, evaluation_stride = "raw", False, 3

        def __init__(self):
            super().__init__()
            self.standardize = torch.nn.Module()
            self.standardize.mean = torch.zeros(6)
            self.rows = 0

        def stream(self, window, features, task=None):
            return WindowStream(window, features)

        def forward(self, x):
            self.rows += len(x)
            logits = torch.zeros(len(x), 7)
            logits[:, 1] = x[:, -1, 0]
            return logits

    model = Echo()
    iso = LearnedIsolator(model, name="echo", window=4, threshold=1e9, persistence=1)
    iso.reset(2)
    seen = []
    for k in range(12):
        obs = np.zeros((2, 6), np.float32)
        obs[:, 0] = k
        seen.append(iso.log_odds(obs, np.array([k == 0, k in (0, 6)]))[:, 0])
    seen = np.array(seen)
    # Row 0: ready from sample 3 (a full window of 4), evaluated at 3, 6, 9 and held.
    np.testing.assert_array_equal(seen[:3, 0], -np.inf)
    np.testing.assert_array_equal(seen[3:, 0], [3, 3, 3, 6, 6, 6, 9, 9, 9])
    # Row 1 restarts at sample 6: ready again at 9, evaluated there.
    np.testing.assert_array_equal(seen[6:9, 1], -np.inf)
    np.testing.assert_array_equal(seen[9:, 1], [9, 9, 9])
    assert model.rows == 3 + 2  # row 0 at 3, 6 and 9; row 1 at 3 and 9


def test_a_feature_constant_in_training_is_ignored():
    model = build_model("mlp-innov", 1, 3)
    model.standardize.std.copy_(torch.tensor([CONSTANT_FEATURE_STD, 1.0, 1.0]))
    x = torch.tensor([[[0.0, 0.5, -0.2]]])
    moved = x.clone()
    moved[0, 0, 0] = 1.0  # one stale-reading count: 1e6 deviations if it were standardized
    torch.testing.assert_close(model(moved), model(x), rtol=0, atol=0)
    moved[0, 0, 1] = 1.0
    assert not torch.equal(model(moved), model(x))


def test_mlp_innov_isolates_dead_sensors_it_never_saw_in_training():
    # Dead readings repeat exactly: their stale-reading counts, constant in standard/train,
    # once named the wrong sensor in every such shift episode (N2 <-> N25, PS3 -> STP48).
    options = [
        {
            "operating_point": 2.0,
            "deterioration": 0.5,
            "faults": [{"component": c, "shape": "dead", "onset": 3.0}],
        }
        for c in ("N2", "N25", "PS3")
    ]
    kwargs = {**SHIFT_ENV_KWARGS, "episode_seconds": 8.0}
    records = run_episodes(make_isolator("mlp-innov", kwargs), options, seed=5, env_kwargs=kwargs)
    assert list(records.declared) == ["N2", "N25", "PS3"]


def test_glr_features_are_the_banks_statistics_and_stale_flags():
    from fdigym.baselines.glr import GLRBank
    from fdigym.envs.ge21_env import simulate_observations

    stuck = {"component": "PS3", "shape": "stuck", "onset": 3.0}
    bias = {"component": "A8", "shape": "bias", "onset": 2.0, "magnitude": 0.03}
    options = [
        {"operating_point": 6.0, "faults": [stuck]},
        {"operating_point": 4.0, "faults": [bias]},
    ]
    obs = simulate_observations(
        2, seed=[4, 5], options=options, observe_operating_point=True, episode_seconds=5.0
    )
    stream, bank = GLRStream(), GLRBank(threshold=np.inf, **GLR_FEATURE_BANK)
    stream.reset(2)
    bank.reset(2)
    restart = np.ones(2, dtype=bool)
    stale, ready = [], []
    for k in range(obs.shape[1]):
        x, r = stream.update(obs[:, k], restart)
        bank.act(obs[:, k], restart)
        restart[:] = False
        profiles = bank.profile_statistics
        assert profiles.shape == (2, 6, GLR_PROFILES)
        # The kernel's per-profile statistics: their largest is the component's statistic.
        np.testing.assert_allclose(profiles.max(-1), bank.component_statistics, rtol=1e-12)
        np.testing.assert_allclose(
            x[:, 0, : 6 * GLR_PROFILES], np.log1p(profiles.reshape(2, -1)), rtol=1e-6
        )
        assert np.all(x[:, 0, -1] == obs[:, k, 6])
        stale.append(x[:, 0, 6 * GLR_PROFILES : 6 * GLR_PROFILES + 3])
        ready.append(r)
    stale, ready = np.array(stale), np.array(ready)
    assert not ready[: bank.reference_steps].any() and ready[bank.reference_steps :].all()
    # PS3 (third sensor) repeats from 3 s: flagged after 5 repeats; never the A8 episode's.
    assert not stale[:150].any() and stale[160:, 0, 2].all() and not stale[:, 0, :2].any()
    assert not stale[:, 1].any()


def test_mlp_glr_correction_is_bounded_ranks_by_isolation_only_and_is_not_extrapolated():
    torch.manual_seed(1)
    model = build_model("mlp-glr", 1, GLR_FEATURES)
    x = torch.rand(256, 1, GLR_FEATURES) * 4
    x[:, :, 6 * GLR_PROFILES : 6 * GLR_PROFILES + 3] = 0.0  # no stale flag
    model.prepare(x)
    for p in model.net.parameters():
        torch.nn.init.normal_(p, std=3.0)  # a correction far beyond its bound before tanh
    with torch.no_grad():
        big = x.clone()
        big[:, :, : 6 * GLR_PROFILES] += 10.0  # statistics e^10 times the training ones
        for inputs in (x, big):
            statistic = torch.expm1(inputs[:, 0, : 6 * GLR_PROFILES]).reshape(-1, 6, 6).amax(-1)
            base = model.log_scale.exp() * statistic / 2 + model.offset
            correction = model(inputs)[:, 1:] - base
            assert torch.all(correction.abs() <= model.bound + model.isolation_bound + 1e-3)
            # Only the isolation term moves a component ahead of another.
            spread = correction.amax(1) - correction.amin(1)
            assert torch.all(spread <= 2 * model.isolation_bound + 1e-3)
            assert spread.max() > model.isolation_bound  # the weights do reach the bound
        # Beyond the training range the correction is the one at its edge.
        edge = big.clamp(max=model.high)

        def statistic(inputs):
            return torch.expm1(inputs[:, 0, : 6 * GLR_PROFILES]).reshape(-1, 6, 6).amax(-1)

        grown = model.log_scale.exp() * (statistic(big) - statistic(edge)) / 2
        moved = model(big)[:, 1:] - model(edge)[:, 1:]
        torch.testing.assert_close(moved, grown, rtol=1e-4, atol=1e-2)


def test_mlp_glr_isolates_stuck_and_dead_sensors_it_never_saw_in_training():
    faults = [
        {"component": c, "shape": shape, "onset": 3.0}
        for shape in ("stuck", "dead")
        for c in ("N2", "N25", "PS3")
    ]
    options = [{"operating_point": 2.0, "deterioration": 0.5, "faults": [f]} for f in faults]
    kwargs = {**SHIFT_ENV_KWARGS, "episode_seconds": 8.0}
    records = run_episodes(make_isolator("mlp-glr", kwargs), options, seed=5, env_kwargs=kwargs)
    assert list(records.declared) == ["N2", "N25", "PS3"] * 2


def test_classifier_settings_keep_calibration_seeds_apart_and_know_each_family():
    from fdigym.agents.train import CALIBRATION_SEED, ClassifierSettings

    room = CALIBRATION_SEED - TRAIN0
    ClassifierSettings(episodes=room - 700, validation_episodes=700)
    with pytest.raises(ValueError, match="calibration seeds"):
        ClassifierSettings(episodes=room, validation_episodes=1)
    assert ClassifierSettings.for_kind("mlp-innov", seed=3) == ClassifierSettings(window=1, seed=3)
    with pytest.raises(ValueError, match="not one of"):
        ClassifierSettings.for_kind("rocket")


def test_a_classifier_calibrates_its_threshold_for_a_configuration_it_was_not_trained_on():
    from fdigym.agents.classifiers import fault_free_peaks
    from fdigym.agents.common import shipped_checkpoint as checkpoint
    from fdigym.envs.task import Task
    from fdigym.isolation import FalseAlarmSpec, tail_threshold

    path = checkpoint("mlp-innov")
    trained = LearnedIsolator.from_checkpoint(path)
    quick = FalseAlarmSpec(episodes=300)

    def reset(env_kwargs):
        isolator = LearnedIsolator.from_checkpoint(path, task=Task(env_kwargs, quick))
        isolator.reset(2)
        return isolator

    # Training's loop, sample time and noise: the card's threshold, whatever the horizon.
    assert reset({"episode_seconds": 4.0}).threshold == trained.threshold
    # Open loop with twice the noise: fault-free engines of it pass the card's threshold far
    # more often than the target; the threshold rises to the target's level on them.
    shift = {**SHIFT_ENV_KWARGS, "episode_seconds": 8.0}
    watched = reset(shift)
    fresh = LearnedIsolator.from_checkpoint(path, task=shift)
    # The one calibration specification's engines: 300 drawn, then 30 at the age corners.
    seeds, options = quick.calibration_engines()
    peaks = fault_free_peaks(fresh, seeds, shift, options=options)
    assert np.mean(peaks > trained.threshold) > 10 * trained.trained_rate
    drawn = tail_threshold(peaks[:300], trained.trained_rate, floor=trained.threshold)
    assert watched.threshold == max(drawn, peaks[300:].max())
    assert watched.threshold > trained.threshold
    # A quieter configuration never lowers it (noise-free open loop: the paper's).
    assert reset({"loop": "open", "noise": None, "episode_seconds": 8.0}).threshold == (
        trained.threshold
    )
    # A task stating another target recalibrates in training's configuration too.
    assert reset({"episode_seconds": 4.0}).threshold == trained.threshold
    stricter = LearnedIsolator.from_checkpoint(
        path, task=Task({"episode_seconds": 4.0}, FalseAlarmSpec(rate=1e-4, episodes=300))
    )
    stricter.reset(2)
    assert stricter.threshold > trained.threshold
    with pytest.raises(ValueError, match="trained_rate=1.5"):
        LearnedIsolator(
            trained.model, name="t", window=1, threshold=1.0, persistence=5, trained_rate=1.5
        )


@pytest.mark.parametrize(
    "field, value",
    [("action_repeat", 1), ("shield", False), ("shield_margin", 50.0)],
)
def test_an_rl_checkpoint_with_an_edited_setting_is_refused(tmp_path, field, value):
    from fdigym.agents.common import shipped_checkpoint as checkpoint
    from fdigym.agents.rl import RLIsolator

    data = torch.load(checkpoint("ppo"), weights_only=True)
    assert data["settings"][field] != value
    torch.save({**data, "settings": {**data["settings"], field: value}}, tmp_path / "ppo.pt")
    with pytest.raises(ValueError, match="header does not match its SHA-256"):
        RLIsolator.from_checkpoint(tmp_path / "ppo.pt")


@pytest.mark.parametrize(
    "kind", [k for k in CLASSIFIERS if ARCHITECTURES[k].evaluation_stride == 1]
)
def test_a_rows_logits_do_not_depend_on_the_batch_it_is_computed_in(kind):
    # what lets a classifier skip retired rows: a row gives the same logits in any batch of
    # EXACT_BATCH rows or more
    isolator = shipped_classifier(kind)
    model, std = isolator.model, isolator.model.standardize
    g = torch.Generator().manual_seed(1)
    x = torch.randn(600, isolator.window, std.mean.numel(), generator=g) * std.std + std.mean
    with torch_threads(1), torch.inference_mode():
        full = model(x)
        for size in (EXACT_BATCH, EXACT_BATCH + 7, 100, 599):
            rows = torch.randperm(600, generator=g)[:size].sort().values
            assert torch.equal(model(x[rows]), full[rows]), size


@pytest.mark.parametrize("name", ["tcn-both", "minirocket-raw", "mlp-glr", "glr-bank"])
def test_retiring_ended_rows_leaves_every_episode_as_it_was(name):
    suite = builtin_suite("standard/test", 80)
    records = []
    for retire in (True, False):
        isolator = make_isolator(name)
        if not retire:
            isolator.retire = lambda rows: None
        records.append(
            run_episodes(
                isolator,
                [e.options for e in suite.episodes],
                seed=[e.seed for e in suite.episodes],
            )
        )
    with_retire, without = records
    assert list(with_retire.declared) == list(without.declared)
    assert list(with_retire.outcome) == list(without.outcome)
    np.testing.assert_array_equal(with_retire.t_end, without.t_end)
    assert sum(d is not None for d in with_retire.declared) > 30  # rows did retire


@pytest.mark.parametrize("window", [25, 20, 33, 4])
def test_the_tcns_last_sample_pass_equals_its_full_pass_bit_for_bit(window):
    from fdigym.agents.architectures import BothTCN

    torch.manual_seed(window)
    model = BothTCN(window, 18)
    x = torch.randn(300, window, 18)
    with torch.inference_mode():
        full = model.out(model.blocks(model.inp(model.standardize(x).transpose(1, 2)))[:, :, -1])
        model.eval()
        assert torch.equal(model(x), full)
        model.train()
        assert torch.equal(model(x), full)  # training runs the full pass
