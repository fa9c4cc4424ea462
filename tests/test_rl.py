"""The RL agents: the SB3 adapter (action repeat, warm-up masks, the episodes of a split),
the isolator's decision schedule, behaviour cloning, PPO learning on the Bayes-risk reward,
and the shipped agents (their validation, DQN's bounded action values)."""

from dataclasses import replace

import numpy as np
import pytest

from fdigym.agents.rl import RLIsolator, RLSettings
from fdigym.agents.rl.data import behaviour_cloning, curriculum_episodes, fault_size
from fdigym.agents.rl.env import SB3VecEnv
from fdigym.agents.rl.models import build_model
from fdigym.envs.config import BayesRisk
from fdigym.envs.ge21_env import GE21VectorEnv
from fdigym.envs.task import Task

RISK = {"obs_mode": "innovations", "bayes_risk": True}
BIAS = {"component": "N2", "shape": "bias", "magnitude": 0.05, "onset": 1.5}


def test_action_repeat_sums_the_rewards_of_its_samples_and_masks_the_warm_up():
    kwargs = {**RISK, "episode_seconds": 3.0}
    episodes = ([7, 8], [{"operating_point": 6.0, "faults": [BIAS]}] * 2)
    ours = SB3VecEnv(2, action_repeat=5, episodes=episodes, **kwargs)
    plain = GE21VectorEnv(num_envs=2, **kwargs)
    ours.reset()
    plain.reset(seed=episodes[0], options={"per_env": episodes[1]})
    masks = []
    total, expected = 0.0, 0.0
    for _ in range(30):  # 150 samples = 3 s: one episode
        masks.append(ours.action_masks()[0].copy())
        ours.step_async(np.array([2, 0]))  # row 0 would declare STP48 as soon as allowed
        obs, reward, done, info = ours.step_wait()
        total += reward[1]
        for _ in range(5):
            expected += plain.step(np.zeros(2, dtype=np.int64))[1][1]
        if done[0]:
            break
    # No declaration before the start-up reference (40 samples = 8 decisions).
    assert [m[1:].any() for m in masks[:9]] == [False] * 8 + [True]
    assert info[0]["outcome"] == "false_alarm"  # declared at 0.82 s, before the 1.5 s onset
    assert reward[0] == pytest.approx(-BayesRisk().false_alarm_cost)
    assert total == pytest.approx(expected)  # row 1 watched: the same rewards, summed


def test_open_declarations_are_judged_and_the_engine_goes_on():
    kwargs = {**RISK, "episode_seconds": 3.0}
    episodes = ([7, 7, 7], [{"operating_point": 6.0, "faults": [BIAS]}] * 3)
    env = SB3VecEnv(
        3, action_repeat=5, episodes=episodes, declaration_rewards=(1, -1, -10), **kwargs
    )
    env.reset()
    extra, dones = [], []
    for _ in range(30):  # decision k reads the observation at 0.1 k s
        env.step_async(np.array([4, 2, 0]))  # N2 (the failing one), STP48, watching
        _, reward, done, _ = env.step_wait()
        extra.append(reward[:2] - reward[2])  # the same engine: watching's reward is shared
        dones.append(done.copy())
    extra = np.array(extra)
    # Masked during the reference (8 decisions), false alarms until the 1.5 s onset, then
    # correct for N2 and wrong for STP48; the episode ends at its horizon only.
    assert np.array_equal(extra[:8], np.zeros((8, 2)))
    assert np.array_equal(extra[8:15], np.full((7, 2), -10.0))
    assert np.array_equal(extra[15:], np.tile([1.0, -1.0], (15, 1)))
    assert not np.any(dones[:29]) and np.all(dones[29])


def test_settings_choose_the_training_protocol():
    assert RLSettings().training_env(1).declaration_rewards is None
    open_ = RLSettings(declaration_rewards=[2, -1, -100])
    assert open_.declaration_rewards == (2.0, -1.0, -100.0)
    assert open_.training_env(1).declaration_rewards == (2.0, -1.0, -100.0)
    for bad in ([1, -1], [0, -1, -10], [1, 1, -10], "big"):
        with pytest.raises(ValueError, match="declaration_rewards"):
            RLSettings(declaration_rewards=bad)


def test_the_isolator_decides_where_training_decided():
    class Recorder:
        def __init__(self):
            self.calls = []

        def predict(self, x, deterministic):
            self.calls.append(len(x))
            return np.zeros(len(x), dtype=np.int64), None

    policy = Recorder()
    isolator = RLIsolator(policy, RLSettings(action_repeat=5), name="t")
    venv = GE21VectorEnv(num_envs=3, obs_mode="innovations", episode_seconds=2.0)
    obs, _ = venv.reset(seed=1)
    isolator.reset(3)
    decided = []
    done = np.zeros(3, dtype=bool)
    for _k in range(60):
        before = len(policy.calls)
        isolator.act(obs, done)
        decided.append(len(policy.calls) > before)
        obs, _, terminated, truncated, _ = venv.step(np.zeros(3, dtype=np.int64))
        done = terminated | truncated
    # As the adapter's masks: the first decision at sample 40 (0.8 s), then every 5.
    assert [k for k, d in enumerate(decided) if d] == [40, 45, 50, 55]
    assert policy.calls == [3] * 4


def test_curriculum_keeps_large_faults_and_fault_free_episodes():
    options = [
        {"faults": []},
        {"faults": [{**BIAS, "magnitude": -0.01}]},
        {"faults": [{**BIAS, "magnitude": 0.03}]},
        {"faults": [{"component": "A8", "shape": "stuck", "onset": 2.0}]},
        {"faults": [{"component": "A8", "shape": "drift", "rate": 0.001, "onset": 2.0}]},
    ]
    seeds, kept = curriculum_episodes((list(range(5)), options), 0.02)
    assert seeds == [0, 2, 3]
    assert fault_size(options[4]["faults"][0]) == pytest.approx(0.01)


def test_behaviour_cloning_makes_the_policy_follow_its_teacher():
    settings = RLSettings(bc_epochs=40, hidden=64)
    env = SB3VecEnv(2, **settings.env_kwargs)
    model = build_model(settings, env)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(40_000, env.observation_space.shape[0])).astype(np.float32)
    # The teacher declares the component of the largest of six features above 2, else waits.
    top = np.argmax(x[:, :6], axis=1)
    y = np.where(x[:, :6].max(axis=1) > 2.0, top + 1, 0)
    loss = behaviour_cloning(model, x, y, settings.bc_epochs, settings.seed)
    predicted, _ = model.policy.predict(x, deterministic=True)
    assert loss < 0.5 and np.mean(predicted == y) > 0.9


def test_ppo_training_improves_the_bayes_risk_over_the_initial_policy():
    """From scratch, no warm start: a near-uniform initial policy declares as soon as the
    warm-up allows, before onset (-10). A short MaskablePPO run learns to wait."""
    from sb3_contrib.common.maskable.evaluation import evaluate_policy

    kwargs = {
        **RISK,
        "episode_seconds": 3.0,
        "fault_distribution": {"probability": 1.0, "magnitude": [0.1], "onset": 1.5},
    }
    settings = RLSettings(num_envs=16, n_steps=32, batch_size=256, learning_rate=3e-4, hidden=64)
    env = SB3VecEnv(16, action_repeat=5, **kwargs)
    env.seed(0)
    model = build_model(settings, env)
    before, _ = evaluate_policy(model, env, n_eval_episodes=32)
    model.learn(total_timesteps=12_288)
    after, _ = evaluate_policy(model, env, n_eval_episodes=32)
    # Measured: -10.0 before (a false alarm in every episode), -0.15 after.
    assert before < -5.0 and after > before + 3.0


def test_open_declarations_teach_a_uniform_policy_which_component_failed():
    """From SB3's uniform initial policy, which declares at 6 of 7 decisions: with every
    declaration judged and the engine going on, a short MaskablePPO run learns to watch before
    onset and to name the failed component after it (one of two, large bias faults)."""
    import torch

    kwargs = {
        **RISK,
        "episode_seconds": 3.0,
        "fault_distribution": {
            "probability": 1.0,
            "components": ["N2", "PS3"],
            "shapes": ["bias"],
            "magnitude": [0.1],
            "onset": [1.5, 1.5],
        },
    }
    settings = RLSettings(
        num_envs=16, n_steps=32, batch_size=256, learning_rate=1e-3, hidden=64, gamma=0.0
    )
    env = SB3VecEnv(16, action_repeat=5, declaration_rewards=(1.0, -1.0, -10.0), **kwargs)
    env.seed(0)
    model = build_model(settings, env)
    model.learn(total_timesteps=16_384)
    test = SB3VecEnv(16, action_repeat=5, **kwargs)
    test.seed(1)
    obs = test.reset()
    failed = np.argmin(test.venv.component_onset, axis=1)  # each row's component index
    before, after, named = [], [], []
    for k in range(29):  # decision k reads the observation at 0.1 k s; onset at 1.5 s
        probs = model.policy.get_distribution(torch.as_tensor(obs)).distribution.probs
        probs = probs.detach().numpy()
        if 8 <= k < 15:  # past the reference, before onset
            before.append(probs[:, 0])
        elif k >= 20:
            after.append(probs[:, 0])
            named.append(np.argmax(probs[:, 1:], axis=1) == failed)
        obs = test.step(np.zeros(16, dtype=np.int64))[0]
    # Measured: watching with probability 0.99 before onset, 4e-10 after, the failed component
    # ranked first in every row's decisions.
    assert np.mean(before) > 0.9 and np.mean(after) < 0.5 and np.mean(named) > 0.9


def test_shipped_dqn_action_values_stay_within_the_reward_bounds():
    from fdigym.agents.datasets import training_episodes
    from fdigym.agents.pretrained import load
    from fdigym.agents.rl.settings import VALIDATION_FIRST

    agent = load("dqn")
    risk = BayesRisk(**agent.settings.bayes_risk)
    seeds, options = training_episodes(64, first=VALIDATION_FIRST + 5000, deterioration=(0, 1))
    venv = GE21VectorEnv(num_envs=64, **agent.settings.env_kwargs)
    observations = agent.settings.make_observations()
    observations.reset(64)
    obs, _ = venv.reset(seed=seeds, options={"per_env": options})
    q = []
    for k in range(venv.config.max_steps):
        observations.update(obs, np.full(64, k == 0))
        if k >= 40 and k % 5 == 0:  # the agent's decision samples
            seen = observations.observe()
            if k % 25 == 0:
                q.append(agent.q_values(seen))
        obs = venv.step(np.zeros(64, dtype=np.int64))[0]
    q = np.concatenate(q)
    # A return lies in [-(delay cost of the whole episode + the largest one-off cost), 0].
    low = -(risk.delay_cost * venv.config.episode_seconds + risk.false_alarm_cost)
    assert q.min() >= low - 1.0 and q.max() <= 0.5, (q.min(), q.max())


@pytest.mark.parametrize("name", ["ppo", "dqn", "ppo-scratch"])
def test_shipped_agent_reproduces_its_recorded_validation(name):
    from fdigym.agents.common import read_checkpoint
    from fdigym.agents.common import shipped_checkpoint as checkpoint
    from fdigym.agents.datasets import training_episodes
    from fdigym.agents.pretrained import load
    from fdigym.agents.rl.settings import RL_FORMAT, VALIDATION_FIRST
    from fdigym.agents.train import validation_metrics

    card = read_checkpoint(checkpoint(name), RL_FORMAT, "RL")["info"]
    settings = card["settings"]
    seeds, options = training_episodes(
        settings["validation_episodes"],
        first=VALIDATION_FIRST,
        deterioration=tuple(settings["deterioration"]),
    )
    assert [seeds[0], seeds[-1]] == card["validation_seeds"]
    metrics = validation_metrics(load(name), options, seed=seeds)
    # The same episodes and weights; float summation order may differ by thread count and
    # batch size: three changed declarations of 700 move these by at most 0.005 and 0.031.
    recorded = card["validation"]
    assert metrics["balanced_accuracy"] == pytest.approx(recorded["balanced_accuracy"], abs=0.005)
    assert metrics["false_alarm_rate"] == pytest.approx(recorded["false_alarm_rate"], abs=0.031)


def test_settings_refuse_bad_values_and_know_each_algorithm():
    with pytest.raises(ValueError, match="algo='sac'"):
        RLSettings(algo="sac")
    # past the first validation seed (VALIDATION_FIRST)
    with pytest.raises(ValueError, match="episodes=200000 must be an integer <= 100000"):
        RLSettings(episodes=200_000)
    with pytest.raises(ValueError, match="delay_cost"):
        RLSettings(bayes_risk={"delay_cost": -1})
    for algo in ("ppo", "dqn"):  # both read mlp-glr's log-odds behind its shield
        shipped = RLSettings.of_entry(algo)
        assert (shipped.observations, shipped.warm_start, shipped.shield) == (
            "glr",
            "mlp-glr",
            True,
        )
    assert RLSettings.of_entry("ppo", timesteps=None).timesteps == RLSettings().timesteps


def test_training_mix_adds_fault_free_engines_over_the_whole_envelope():
    from fdigym.agents.rl.data import training_mix
    from fdigym.agents.train import CALIBRATION_SEED
    from fdigym.splits import SEED_RANGES

    seeds, options = training_mix(300, 100, RLSettings())
    quiet = [o for s, o in zip(seeds, options, strict=True) if s >= CALIBRATION_SEED]
    assert len(seeds) == 400 and len(quiet) == 100
    assert all(o["faults"] == [] for o in quiet)
    ops = [o["operating_point"] for o in quiet]
    assert min(ops) < 2.0 and max(ops) > 8.0  # below the standard suites' OP 3 too
    low, high = SEED_RANGES["standard/train"]
    assert all(low <= s < high for s in seeds)
    assert seeds[:300] != sorted(seeds[:300])  # interleaved, not appended


def test_the_policy_ignores_entries_constant_in_training():
    import torch
    from gymnasium import spaces

    from fdigym.agents.rl.data import constant_features, training_mix
    from fdigym.agents.rl.policies import AsinhExtractor
    from fdigym.envs.innovation_features import INNOVATION_FEATURES

    c = RLSettings()
    constant = constant_features(training_mix(40, 10, c), c, n=50)
    # The sensors' stale-reading counts (noisy readings never repeat): 78-80 of the layout.
    stale = INNOVATION_FEATURES - 7
    assert {stale, stale + 1, stale + 2} <= set(constant)
    assert not set(constant) & set(range(stale))  # innovations and their means all move
    extractor = AsinhExtractor(spaces.Box(-np.inf, np.inf, (INNOVATION_FEATURES,)), constant)
    x = torch.ones(2, INNOVATION_FEATURES)
    moved = x.clone()
    moved[:, list(constant)] = 1e6
    assert torch.equal(extractor(moved), extractor(x))
    assert extractor(x)[0, 0] == pytest.approx(np.arcsinh(1.0))


GLR = RLSettings(observations="glr", warm_start="mlp-glr", action_repeat=5)


def _raw_episodes(n: int, seconds: float = 3.0, seed: int = 3) -> np.ndarray:
    """Raw readings with the operating point of ``n`` episodes with an N2 bias at 1.5 s."""
    from fdigym.envs.ge21_env import simulate_observations

    options = [{"operating_point": 6.0, "faults": [BIAS]}] * n
    return simulate_observations(
        n, seed=seed, options=options, episode_seconds=seconds, **GLR.env_kwargs
    )


def test_glr_observations_hold_the_decision_sample_and_the_persisted_statistics():
    from fdigym.agents.features import GLR_FEATURES, GLRStream
    from fdigym.agents.rl.env import GLRObservations

    obs = _raw_episodes(2)
    ours, plain = GLRObservations(), GLRStream()
    ours.reset(2)
    plain.reset(2)
    window = []
    for k in range(obs.shape[1]):
        restart = np.full(2, k == 0)
        ours.update(obs[:, k], restart)
        window.append(plain.update(obs[:, k], restart)[0][:, 0])
        if k % 5 == 0:
            seen = ours.observe()
            assert np.array_equal(seen[:, :GLR_FEATURES], window[-1])
            persisted = np.min(window, axis=0)[:, : seen.shape[1] - GLR_FEATURES]
            assert np.array_equal(seen[:, GLR_FEATURES:], persisted)
            window = []
    assert seen[:, 6 * 6 :].max() > 1.0  # the N2 bias raised a statistic


def test_posterior_extractor_reads_the_teachers_log_odds_and_leads():
    import torch

    from fdigym.agents.features import GLR_FEATURES
    from fdigym.agents.pretrained import load
    from fdigym.agents.rl.env import GLRObservations

    obs = _raw_episodes(4)
    observations = GLRObservations()
    observations.reset(4)
    for k in range(obs.shape[1]):
        observations.update(obs[:, k], np.full(4, k == 0))
    seen = observations.observe()
    env = GLR.training_env(1)
    extractor = build_model(GLR, env).policy.features_extractor
    with torch.no_grad():
        features = extractor(torch.from_numpy(seen)).numpy()
    teacher = load("mlp-glr")
    odds = teacher.input_log_odds(seen[:, None, :GLR_FEATURES], np.ones(4, dtype=bool))
    assert np.allclose(np.sinh(features[:, :6]), odds, rtol=1e-5, atol=1e-4)
    lead = np.sinh(features[:, 6:12])
    order = np.sort(odds, axis=1)
    top = np.argmax(odds, axis=1)
    assert np.allclose(lead[np.arange(4), top], order[:, -1] - order[:, -2], atol=1e-3)
    assert (top == 3).all()  # N2, the fault of the episodes
    assert (np.delete(lead, 3, axis=1) <= 0).all()  # the others trail the leader
    assert not any(p.requires_grad for p in extractor.teacher.parameters())


def test_glr_isolator_decides_every_repeat_from_the_start_for_its_env():
    class Recorder:
        def __init__(self):
            self.calls = []

        def predict(self, x, deterministic):
            self.calls.append(x.shape)
            return np.zeros(len(x), dtype=np.int64), None

    policy = Recorder()
    isolator = RLIsolator(policy, GLR, name="t", task={"loop": "open"})
    assert (isolator.obs_mode, isolator.observe_operating_point) == ("raw", True)
    assert isolator.observations.stream.bank.config.loop == "open"
    obs = _raw_episodes(3, seconds=1.2)
    isolator.reset(3)
    decided = []
    for k in range(obs.shape[1]):
        before = len(policy.calls)
        isolator.act(obs[:, k], np.full(3, k == 0))
        decided.append(len(policy.calls) > before)
    # Once the GLR bank's reference is learned (0.8 s), every 5 samples from the start.
    assert [k for k, d in enumerate(decided) if d] == [40, 45, 50, 55, 60]
    assert policy.calls[0] == (3, isolator.observations.size)


def test_behaviour_cloning_follows_the_glr_teacher_closely():
    from dataclasses import replace

    from fdigym.agents.pretrained import load
    from fdigym.agents.rl.data import teacher_decisions

    settings = replace(GLR, bc_episodes=60, bc_fault_free=20, bc_epochs=30, hidden=64)
    x, y = teacher_decisions(load("mlp-glr"), settings, progress=False)
    model = build_model(settings, settings.training_env(1))
    behaviour_cloning(model, x, y, settings.bc_epochs, settings.seed)
    predicted, _ = model.policy.predict(x, deterministic=True)
    # The log-odds and leads make the teacher's rule a threshold per axis (measured: 0.99).
    assert 0.2 < np.mean(y > 0) < 0.8 and np.mean(predicted == y) > 0.97


def test_a_shield_turns_the_declarations_it_refuses_into_watching():
    kwargs = {**RISK, "episode_seconds": 3.0}
    episodes = ([7, 8], [{"operating_point": 6.0, "faults": [BIAS]}] * 2)
    env = SB3VecEnv(2, action_repeat=5, episodes=episodes, **kwargs)
    env.shield = lambda obs: np.array([False, True])  # row 0 may never declare
    env.reset()
    outcomes = {}
    for _ in range(30):
        masks = env.action_masks()
        env.step_async(np.array([2, 2]))
        _, _, done, info = env.step_wait()
        outcomes.update({i: info[i]["outcome"] for i in np.flatnonzero(done) if i not in outcomes})
        if len(outcomes) == 2:
            break
    assert not masks[0, 1:].any() and masks[0, 0]
    assert outcomes == {0: "missed", 1: "false_alarm"}  # row 0 watched to the end


#: (loop, operating point, inside the teacher's training envelope)
ENVELOPE_CASES = [("closed", 6.0, True), ("closed", 2.0, False), ("open", 6.0, False)]


@pytest.mark.parametrize(("loop", "op", "inside"), ENVELOPE_CASES)
def test_shipped_ppo_declares_only_where_its_teachers_threshold_and_margin_are_passed(
    loop, op, inside
):
    import torch

    from fdigym.agents.features import GLR_FEATURES
    from fdigym.agents.pretrained import load
    from fdigym.envs.ge21_env import simulate_observations

    env_kwargs = {"loop": loop, "episode_seconds": 4.0}
    agent, teacher = load("ppo", env_kwargs), load("mlp-glr")
    extractor = agent.policy.features_extractor
    threshold = float(extractor.threshold[0])  # float32 of the teacher's
    assert agent.settings.shield and threshold == pytest.approx(teacher.threshold, rel=1e-7)
    # Inside training's envelope the lead is the policy's to weigh; outside, the teacher's ln 100.
    assert agent.settings.shield_margin == 0.0
    assert agent.settings.shield_margin_off_envelope == pytest.approx(teacher.margin)
    margin = 0.0 if inside else teacher.margin

    class AlwaysN2(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.features_extractor = extractor

        def predict(self, x, deterministic):
            self.seen = x
            return np.full(len(x), 4), None

    policy = AlwaysN2()
    isolator = RLIsolator(policy, agent.settings, name="t", task=env_kwargs)
    # An N2 bias and a 1 % WF36 bias, whose evidence passes the threshold long before its lead
    # passes the margin.
    wf36 = {"component": "WF36", "shape": "bias", "magnitude": 0.01, "onset": 1.5}
    options = [{"operating_point": op, "faults": [f]} for f in [BIAS] * 4 + [wf36] * 4]
    obs = simulate_observations(8, seed=3, options=options, **{**GLR.env_kwargs, **env_kwargs})
    isolator.reset(8)
    declared, confident, passed = [], [], []
    for k in range(obs.shape[1]):
        actions = isolator.act(obs[:, k], np.full(8, k == 0))
        if k >= 40 and k % 5 == 0:
            persisted = np.hstack([policy.seen[:, GLR_FEATURES:], policy.seen[:, 36:GLR_FEATURES]])
            odds = teacher.input_log_odds(persisted[:, None, :], np.ones(8, dtype=bool))
            top2 = np.sort(odds, axis=1)[:, -2:]
            passed.append(top2[:, 1] > threshold)
            confident.append(passed[-1] & (top2[:, 1] - top2[:, 0] >= margin))
            declared.append(actions == 4)
    declared, confident, passed = np.array(declared), np.array(confident), np.array(passed)
    assert np.array_equal(declared, confident)
    assert 0 < confident.sum() < confident.size  # before and after the bias's evidence
    # Outside, the margin refused some that passed the threshold.
    assert (passed & ~confident).any() == (not inside)


def test_the_shield_takes_the_off_envelope_margin_outside_the_teachers_envelope():
    from fdigym.agents.pretrained import load
    from fdigym.agents.rl.isolator import shield_of

    agent = load("ppo")
    extractor = agent.policy.features_extractor
    rng = np.random.default_rng(0)
    obs = rng.exponential(3.0, size=(400, extractor.features + 36)).astype(np.float32)
    obs[:, extractor.features - 1] = rng.uniform(1.0, 9.0, 400)  # the operating point
    inside = extractor.trained_operating_points(obs)
    assert 0 < inside.sum() < len(obs)  # OP 3-9 inside, below 3 outside
    loose, strict = (extractor.confident(obs, margin=m) for m in (0.0, 4.0))
    assert (loose & ~strict).any()
    settings = replace(agent.settings, shield_margin=0.0, shield_margin_off_envelope=4.0)
    closed, opened = (
        shield_of(agent.policy, settings),
        shield_of(agent.policy, settings, Task({"loop": "open"})),
    )
    assert np.array_equal(closed(obs), np.where(inside, loose, strict))
    assert np.array_equal(opened(obs), strict)  # another loop: outside everywhere
    # Without an off-envelope margin the one margin holds everywhere.
    same = replace(settings, shield_margin=4.0, shield_margin_off_envelope=None)
    assert np.array_equal(shield_of(agent.policy, same)(obs), strict)


def test_a_shield_needs_the_glr_observations():
    with pytest.raises(ValueError, match="shield=True needs observations='glr'"):
        RLSettings(shield=True)
    with pytest.raises(ValueError, match="observations='glr' needs warm_start"):
        RLSettings(observations="glr", warm_start=None)
    with pytest.raises(ValueError, match="observations='pixels'"):
        RLSettings(observations="pixels")
    with pytest.raises(ValueError, match="shield_margin=-1"):
        RLSettings(observations="glr", warm_start="mlp-glr", shield=True, shield_margin=-1)
    with pytest.raises(ValueError, match="shield_margin_off_envelope=-0.5"):
        RLSettings(observations="glr", warm_start="mlp-glr", shield_margin_off_envelope=-0.5)


def test_an_agent_reads_its_teacher_from_the_folder_it_is_given(tmp_path):
    import torch

    from fdigym.agents.common import checkpoint_digest
    from fdigym.agents.common import shipped_checkpoint as checkpoint
    from fdigym.agents.pretrained import load

    # `fdigym train pretrained --out DIR` trains mlp-glr into DIR: the agents must read that one.
    data = torch.load(checkpoint("mlp-glr"), weights_only=True)
    edited = {**data, "threshold": 123.5}
    torch.save({**edited, "checkpoint_sha256": checkpoint_digest(edited)}, tmp_path / "mlp-glr.pt")
    settings = RLSettings.of_entry("ppo")
    for folder, expected in ((None, load("mlp-glr").threshold), (tmp_path, 123.5)):
        model = build_model(settings, settings.training_env(1), teachers=folder)
        threshold = float(model.policy.features_extractor.threshold[0])
        assert threshold == pytest.approx(expected, rel=1e-6)
    with pytest.raises(ValueError, match="missing"):
        build_model(settings, settings.training_env(1), teachers=tmp_path / "elsewhere")


def test_an_agents_ablation_declares_its_teachers_leader_wherever_the_shield_passes():
    from fdigym.agents.features import GLR_FEATURES
    from fdigym.agents.pretrained import load
    from fdigym.agents.rl.policies import posterior_extractor
    from fdigym.benchmarks.registry import make_isolator
    from fdigym.envs.ge21_env import simulate_observations

    env_kwargs = {"episode_seconds": 4.0}
    ablation, teacher = make_isolator("dqn-no-policy", env_kwargs), load("mlp-glr")
    assert ablation.name == "dqn-no-policy" and ablation.without_policy
    extractor = posterior_extractor(ablation.policy)
    seen = []
    leading = extractor.leading_actions
    extractor.leading_actions = lambda x: seen.append(x) or leading(x)
    wf36 = {"component": "WF36", "shape": "bias", "magnitude": 0.01, "onset": 1.5}
    options = [{"operating_point": 6.0, "faults": [f]} for f in [BIAS] * 3 + [wf36] * 3]
    obs = simulate_observations(6, seed=5, options=options, **{**GLR.env_kwargs, **env_kwargs})
    ablation.reset(6)
    declared, expected = [], []
    for k in range(obs.shape[1]):
        before = len(seen)
        actions = ablation.act(obs[:, k], np.full(6, k == 0))
        if len(seen) == before:
            assert not actions.any()  # no decision, no declaration
            continue
        x = seen[-1]
        persisted = np.hstack([x[:, GLR_FEATURES:], x[:, 36:GLR_FEATURES]])
        odds = teacher.input_log_odds(persisted[:, None, :], np.ones(len(x), dtype=bool))
        allowed = extractor.confident(x, margin=ablation.settings.shield_margin)
        assert len(x) == 6  # every row decides on the same samples of its episode
        expected.append(np.where(allowed, 1 + np.argmax(odds, axis=1), 0))
        declared.append(actions)
    assert np.array_equal(np.concatenate(declared), np.concatenate(expected))
    flat = np.concatenate(expected)
    assert (flat > 0).any() and (flat == 0).any()  # before and after the evidence
    with pytest.raises(ValueError, match="without_policy needs a shielded agent"):
        RLIsolator(None, RLSettings(), name="x", without_policy=True)


def test_every_algorithm_of_the_settings_has_a_model():
    from fdigym.agents.rl.models import BUILDERS
    from fdigym.agents.rl.settings import ALGORITHMS

    assert tuple(BUILDERS) == ALGORITHMS


@pytest.mark.parametrize("suite_name", ["standard/test", "shift"])
def test_the_glr_readers_run_together_record_what_each_records_alone(suite_name):
    """mlp-glr and the agents read one GLR stream in a run together: each one's records equal
    its own run's, in the training configuration and in a watched one (the shift suite), with
    batches above and below the classifiers' exact batch as episodes end."""
    from fdigym.benchmarks.registry import make_isolator
    from fdigym.benchmarks.suites import builtin_suite
    from fdigym.envs.rollout import run_episodes, run_together

    suite = builtin_suite(suite_name)
    episodes = suite.episodes[:: len(suite.episodes) // 48][:48]
    options = [e.options for e in episodes]
    seeds = [e.seed for e in episodes]
    specs = ["mlp-glr", "ppo", "dqn-no-policy"]
    readers = [make_isolator(spec, suite.env_kwargs) for spec in specs]
    alone = [run_episodes(r, options, seed=seeds, env_kwargs=suite.env_kwargs) for r in readers]
    together = run_together(readers, options, seed=seeds, env_kwargs=suite.env_kwargs)
    assert len({r.shared_stream.key for r in readers}) == 1
    for spec, a, b in zip(specs, alone, together, strict=True):
        for field in ("outcome", "declared", "delay", "t_end"):
            assert np.array_equal(
                getattr(a, field), getattr(b, field), equal_nan=field in ("delay", "t_end")
            ), (spec, field)
    assert (alone[0].declared != None).sum() > 10  # noqa: E711


def test_the_hyperparameter_file_holds_the_shipped_agents_settings():
    from dataclasses import asdict

    from fdigym.agents.common import SHIPPED_AGENTS, read_checkpoint, shipped_checkpoint
    from fdigym.agents.rl.settings import RL_FORMAT

    for name in SHIPPED_AGENTS:
        recorded = read_checkpoint(shipped_checkpoint(name), RL_FORMAT, "RL")["settings"]
        # fields added after a checkpoint was trained take their defaults, as when it loads
        loaded = RLSettings(**{**recorded, "deterioration": tuple(recorded["deterioration"])})
        assert asdict(loaded) == asdict(RLSettings.of_entry(name))


@pytest.mark.parametrize(
    "text,needle",
    [
        ("mine:\n  algo: ppo\n  colour: 3\n", r"entry 'mine': unknown key\(s\) \['colour'\]"),
        ("mine:\n  algo: ppo\n  env: CartPole-v1\n", "env='CartPole-v1'"),
        ("mine:\n  n_timesteps: 1000\n", "needs algo"),
        ("mine:\n  algo: ppo\n  n_envs: 0\n", "entry 'mine': num_envs=0 must be an integer >= 1"),
        ("- ppo\n", "must map entry names"),
        ("mine: [\n", "not a readable hyperparameter file"),
    ],
)
def test_a_malformed_hyperparameter_file_is_refused_naming_entry_and_key(tmp_path, text, needle):
    from fdigym.agents.rl.settings import load_hyperparams

    path = tmp_path / "hp.yml"
    path.write_text(text)
    with pytest.raises(ValueError, match=needle):
        load_hyperparams(path)


def test_a_hyperparameter_file_of_rl_zoo_names_sets_the_settings(tmp_path):
    path = tmp_path / "hp.yml"
    path.write_text("mine:\n  algo: dqn\n  n_envs: 16\n  n_timesteps: !!float 2e4\n")
    settings = RLSettings.of_entry("mine", config=path, seed=3)
    assert (settings.algo, settings.num_envs, settings.timesteps, settings.seed) == (
        "dqn",
        16,
        20000,
        3,
    )
    with pytest.raises(ValueError, match="no entry 'yours'"):
        RLSettings.of_entry("yours", config=path)


def _scratch_settings(**overrides) -> RLSettings:
    return RLSettings(
        algo="ppo",
        observations="innovations",
        warm_start=None,
        shield=False,
        critic_warm_up=0,
        **overrides,
    )


def test_a_declare_prior_starts_the_policy_watching_whatever_it_observes():
    import torch

    settings = _scratch_settings(declare_prior=0.05)
    env = settings.training_env(8, action_repeat=5)
    model = build_model(settings, env)
    obs = env.reset()
    for _ in range(60):  # past the start-up reference: varied observations
        obs, *_ = env.step(np.zeros(8, dtype=np.int64))
    probs = model.policy.get_distribution(torch.as_tensor(obs)).distribution.probs
    np.testing.assert_allclose(probs[:, 0].detach().numpy(), 0.95, rtol=1e-6)
    np.testing.assert_allclose(probs[:, 1:].sum(1).detach().numpy(), 0.05, rtol=1e-5)
    with pytest.raises(ValueError, match="declare_prior=1.5"):
        _scratch_settings(declare_prior=1.5)
    with pytest.raises(ValueError, match="declare_prior"):
        RLSettings.of_entry("ppo", declare_prior=0.05)  # a cloned policy has its own
    with pytest.raises(ValueError, match="false_alarm_calibration"):
        RLSettings.of_entry("ppo", false_alarm_calibration=True)  # shielded already


def test_a_calibrated_agent_declares_only_above_the_fault_free_engines_level(tmp_path, monkeypatch):
    from fdigym.envs.rollout import run_episodes
    from fdigym.envs.task import Task
    from fdigym.isolation import FalseAlarmSpec

    monkeypatch.setenv("FDIGYM_CACHE", str(tmp_path))
    spec = FalseAlarmSpec(episodes=40)
    settings = _scratch_settings(false_alarm_calibration=True)
    model = build_model(settings, settings.training_env(1))
    agent = RLIsolator(model.policy, settings, name="calibrated", task=Task(false_alarms=spec))

    def levels(seen):  # a known statistic: the largest innovation feature, declaring N2
        return np.full(len(seen), 4, dtype=np.int64), np.abs(seen[:, :-1]).max(axis=1)

    monkeypatch.setattr(agent, "declaration_levels", levels)
    agent.reset(2)
    peaks = agent.fault_free_peaks()
    assert peaks.shape == (44,) and np.all(np.isfinite(peaks))  # 40 drawn, 4 corner engines
    assert agent.threshold == spec.threshold(peaks, floor=0.0) > 0.0
    fault = {"component": "N2", "shape": "bias", "magnitude": 0.2, "onset": 2.0}
    records = run_episodes(
        agent, [{"faults": [fault]}, {"faults": []}], seed=5, env_kwargs={"episode_seconds": 6.0}
    )
    assert list(records.outcome) == ["correct", "correct_rejection"]
    agent.threshold = np.inf
    assert list(run_episodes(agent, [{"faults": [fault]}], seed=5).outcome) == ["missed"]


def test_persistence_asks_the_same_declaration_above_the_level_decisions_in_a_row(monkeypatch):
    settings = _scratch_settings(false_alarm_calibration=True, persistence=3)
    model = build_model(settings, settings.training_env(1))
    agent = RLIsolator(model.policy, settings, name="persistent", calibrate=False)

    def declarations(threshold: float) -> np.ndarray:
        """The actions of four decisions of two rows: row 0 ranks N2 first at every one;
        row 1 switches from N2 to STP48."""
        agent.reset(2)
        agent.threshold = threshold
        script = iter(
            (np.array([4, best]), np.array([level, 9.0]))
            for best, level in [(4, 5.0), (4, 3.0), (2, 7.0), (2, 6.0)]
        )
        monkeypatch.setattr(agent, "declaration_levels", lambda seen: next(script))
        monkeypatch.setattr(agent, "_deciding", lambda obs, done: np.array([0, 1]))
        monkeypatch.setattr(agent, "_seen", lambda obs, rows: None)
        return np.array([agent.act(np.zeros((2, 8)), np.zeros(2, bool)) for _ in range(4)])

    # the third decision of three naming N2 above the level declares it; row 1 never does
    np.testing.assert_array_equal(declarations(2.0), [[0, 0], [0, 0], [4, 0], [0, 0]])
    assert not declarations(4.0).any()  # the second level (3.0) is below it
    with pytest.raises(ValueError, match="persistence=3 is of the false-alarm calibration"):
        _scratch_settings(persistence=3)


def test_an_agent_without_a_teacher_ships_under_its_scratch_family():
    from fdigym.agents.common import shipped_checkpoint

    assert RLSettings.of_entry("ppo-scratch").family == "ppo-scratch"
    assert RLSettings.of_entry("ppo").family == "ppo"
    assert RLIsolator.from_checkpoint(shipped_checkpoint("ppo-scratch")).name == "ppo-scratch"
    refused = "a ppo-scratch checkpoint cannot be loaded under the name 'ppo'"
    with pytest.raises(ValueError, match=refused):
        RLIsolator.from_checkpoint(shipped_checkpoint("ppo-scratch"), name="ppo")
