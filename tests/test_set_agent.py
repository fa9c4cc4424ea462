"""The multi-fault track's RL agent: its replay env's rewards and masks, its declaration rule
and calibration, the recorded streams against the deployed agent, training and loading."""

import numpy as np
import pytest
import torch

from fdigym.agents.rl.set_agent import (
    SetAgent,
    SetAgentSettings,
    SetDecisions,
    set_policy,
)
from fdigym.agents.rl.set_replay import SetReplayEnv, SetStreams, record_set_streams
from fdigym.agents.rl.set_training import replay_declarations, train_set_agent
from fdigym.envs.core import Episode
from fdigym.envs.ge21_env import EnvConfig
from fdigym.envs.rollout import run_set_episodes
from fdigym.isolation import persistent_declaration_level

SHORT = {"episode_seconds": 8.0}
PAIR = {
    "operating_point": 6.0,
    "faults": [
        {"component": "A8", "shape": "bias", "magnitude": 0.05, "onset": 2.0},
        {"component": "N2", "shape": "bias", "magnitude": 0.05, "onset": 4.0},
    ],
}
SINGLE = {
    "operating_point": 4.0,
    "faults": [{"component": "PS3", "shape": "bias", "magnitude": 0.08, "onset": 3.0}],
}
FREE = {"operating_point": 8.0, "faults": []}


def hand_streams(onset: list[list[float]], decisions: int = 4) -> SetStreams:
    """Streams of ``len(onset)`` episodes whose decisions are 1 s apart (times 0, 1, ...)."""
    n = len(onset)
    return SetStreams(
        np.zeros((n, decisions, 6), dtype=np.float32),
        np.ones((n, decisions), dtype=bool),
        np.arange(decisions, dtype=float),
        np.array(onset, dtype=float),
        [()] * n,
    )


def test_the_replay_env_judges_each_declaration_and_masks_the_declared():
    inf = np.inf
    # row 0: A8 (2) fails at 1 s, N2 (3) at 2 s; row 1 never fails
    streams = hand_streams([[inf, inf, 1.0, 2.0, inf, inf], [inf] * 6])
    env = SetReplayEnv(streams, 2, (1.0, -1.0, -10.0))
    env._order = np.array([0, 1])
    env.reset()
    steps = [  # actions of rows 0 and 1 at times 0, 1, 2, 3; the rewards expected
        ([2, 1], [-10.0, -10.0]),  # STP48, WF36 while nothing has failed: false alarms
        ([4, 0], [-1.0, 0.0]),  # N2 at 1 s: A8 failed, not declared: a confusion
        ([3, 2], [1.0, -10.0]),  # A8 at 2 s: right
        ([4, 2], [0.0, 0.0]),  # N2, STP48 again (in the sets already): masked, watching
    ]
    for k, (actions, expected) in enumerate(steps):
        masks = env.action_masks()
        assert masks[:, 0].all()
        _, rewards, dones, infos = env.step(np.array(actions))
        np.testing.assert_array_equal(rewards, expected)
        assert dones.all() == (k == 3)
        if k == 0:  # nothing declared before the first step; A8 and WF36 masked after it
            assert masks.all()
            assert not env.action_masks()[0, 2] and not env.action_masks()[1, 1]
    assert "terminal_observation" in infos[0]
    assert env._declared.sum() == 0  # the rows started their next episodes


def test_the_rule_declares_exactly_where_the_calibrated_peak_says():
    rng = np.random.default_rng(3)
    best = rng.integers(0, 2, size=(200, 30))
    level = rng.normal(size=(200, 30))
    rule = SetDecisions(policy=None, persistence=3, without_policy=True)
    peaks = persistent_declaration_level(best, level, 3)
    floored = persistent_declaration_level(best, level, 3, floor=0.2)
    np.testing.assert_array_equal(floored, np.maximum(peaks, 0.2))
    for threshold in (-0.5, 0.0, 0.7):
        rule.start(200)
        fired = np.zeros(200, dtype=bool)
        rows = np.arange(200)
        for d in range(30):
            fired |= rule.decide(rows, best[:, d], level[:, d], threshold) >= 0
            rule.declared[:] = False  # the calibration's engines stay undeclared
        np.testing.assert_array_equal(fired, threshold < peaks)
    # the same component three decisions in a row, above the level: declared, and again only
    # after three more
    rule.start(1)
    named = [rule.decide(np.array([0]), np.array([2]), np.array([1.0]), 0.5)[0] for _ in range(6)]
    assert named == [-1, -1, 2, -1, -1, 2]


def test_the_recorded_streams_are_what_the_deployed_agent_reads(tmp_path):
    from fdigym.agents.pretrained import mlp_glr_sets

    teacher = mlp_glr_sets(SHORT)
    settings = SetAgentSettings(persistence=2)
    torch.manual_seed(0)
    policy = set_policy(settings).eval()
    with torch.no_grad():  # levels that vary with what it reads (an untrained head's are ~0)
        policy.action_net.weight.mul_(300.0)
    agent = SetAgent(policy, teacher, settings, task=SHORT, threshold=0.3)
    options, seeds = [PAIR, SINGLE, FREE], [7_000_001, 7_000_002, 7_000_003]
    live = run_set_episodes(agent, options, seed=seeds, env_kwargs=SHORT).declared_at
    config = EnvConfig.from_kwargs(**SHORT)
    episodes = [Episode.resolve(config, s, o) for s, o in zip(seeds, options, strict=True)]
    streams = record_set_streams(teacher, episodes, settings.action_repeat, SHORT)
    replayed = replay_declarations(agent.rule, streams, 0.3)
    assert 2 <= np.isfinite(live).sum() < live.size  # the test declares, not everything
    np.testing.assert_allclose(replayed, live, equal_nan=True)


def test_training_saves_an_agent_that_loads_with_its_teacher_only(tmp_path):
    from fdigym.agents.pretrained import mlp_glr_sets

    c = SetAgentSettings(
        episodes=8,
        validation_episodes=4,
        calibration_episodes=4,
        timesteps=512,
        num_envs=8,
        n_steps=32,
        batch_size=128,
        curve_points=2,
        critic_warm_up=64,
    )
    path = tmp_path / "ppo-sets.pt"
    info = train_set_agent(path, c, progress=False, command="fdigym train rl-sets --test")
    # the cloned policy first, then every half of the fine-tuning
    assert [p["timesteps"] for p in info["learning_curve"]] == [0, 256, 512]
    assert info["behaviour_cloning"]["samples"] > 0
    assert info["recorded_episodes"] == 8 + 4 + 2 * 4
    card = path.with_suffix(".md").read_text()
    assert "fdigym train rl-sets --test" in card and "| 512 |" in card
    teacher = mlp_glr_sets()
    agent = SetAgent.from_checkpoint(path, teacher)
    ablation = SetAgent.from_checkpoint(path, teacher, without_policy=True)
    assert (agent.name, ablation.name) == ("ppo-sets", "ppo-sets-no-policy")
    assert (agent.floor, ablation.floor) == (0.0, teacher.settings.least_logit)
    with torch.no_grad():
        for p in teacher.model.parameters():
            p.add_(1.0)
    with pytest.raises(ValueError, match="other weights"):
        SetAgent.from_checkpoint(path, teacher)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("declaration_rewards", (1.0, 1.0, -10.0), "correct > 0 > wrong"),
        ("loops", ("closed", "sideways"), "loops"),
        ("persistence", 0, "persistence"),
        ("first_episode", -1, "first_episode"),
        ("critic_warm_up", -1, "critic_warm_up"),
    ],
)
def test_set_agent_settings_name_the_bad_value(field, value, message):
    with pytest.raises(ValueError, match=message):
        SetAgentSettings(**{field: value})
