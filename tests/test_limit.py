"""The genie reference ``limit``: the nonlinear engine's most probable component knowing the
fault's profile and onset, scored with the entries' rule."""

import numpy as np
import pytest

from fdigym.benchmarks.limit import AmplitudePrior, decoy_fault, limit_bounds
from fdigym.benchmarks.report import (
    TIE_ODDS,
    beaten_episodes,
    confidently_beaten,
    limit_lines,
    scored_above_limit,
)
from fdigym.benchmarks.scoring import stored_metrics_hold
from fdigym.benchmarks.suites import Suite, builtin_suite
from fdigym.envs.episodes import SHIFT_ENV_KWARGS
from fdigym.envs.ge21 import ACTUATORS, COMPONENTS, SurrogateParameters, outputs, state_derivative
from fdigym.envs.innovations import linear_model
from fdigym.isolation import FalseAlarmSpec


def forced_suite(magnitude, shape="bias", op=5.0, env=None, seconds=8.0, false_alarms=None):
    episodes = []
    for k, c in enumerate(COMPONENTS):
        fault = {"component": c, "shape": shape, "onset": 2.0}
        if shape in ("bias", "ramp", "sine"):
            fault["magnitude"] = magnitude
        if shape == "ramp":
            fault["ramp_time"] = 1.0
        if shape == "sine":
            fault["period"] = 2.0
        if shape == "drift":
            fault["rate"] = magnitude
        if shape == "stuck" and c in ACTUATORS:
            fault["value"] = magnitude
        episodes.append({"seed": 10 + k, "options": {"operating_point": op, "faults": [fault]}})
    episodes.append({"seed": 99, "options": {"operating_point": op, "faults": []}})
    kwargs = {"episode_seconds": seconds, **(env or {})}
    return Suite("forced", kwargs, episodes, false_alarms=false_alarms or FalseAlarmSpec())


@pytest.mark.parametrize("shape", ["bias", "ramp", "sine", "drift"])
def test_the_limit_isolates_forced_large_faults(shape):
    found = limit_bounds(forced_suite(0.05, shape))
    assert found["status"] == "bound" and found["name"] == "limit"
    assert found["episodes"]["outcome"] == ["correct"] * 6 + ["correct_rejection"]
    assert found["metrics"]["score"] == 1.0
    assert all(snr > 5 for snr in found["episodes"]["snr"][:6])
    assert found["episodes"]["log_odds"][:6] == [0.0] * 6


def test_stuck_and_dead_components_are_what_they_are():
    # Open loop, twice the noise (the shift conditions): a stuck sensor's reading stops
    # being noisy, a dead one reads absolute zero, a stuck actuator seizes off its trim.
    for shape in ("stuck", "dead"):
        found = limit_bounds(forced_suite(0.1, shape, op=2.0, env=SHIFT_ENV_KWARGS))
        assert found["episodes"]["outcome"] == ["correct"] * 6 + ["correct_rejection"]
        sensors = found["episodes"]["statistic"][len(ACTUATORS) : 6]
        assert all(g == 1e300 for g in sensors)  # decisive: the reading lost its noise


def test_the_nonlinear_a8_at_op9_is_isolated():
    # The paper's -2 % to -10 % A8 ramps at OP9 (noise free), where A8's effect is quadratic:
    # a linearized model names N2.
    paper = builtin_suite("paper")
    a8 = [
        e
        for e in paper.episodes
        if e.faults and e.faults[0].component == "A8" and e.operating_point == 9.0
    ]
    assert len(a8) >= 4
    found = limit_bounds(Suite("a8", paper.env_kwargs, a8))
    assert found["episodes"]["outcome"] == ["correct"] * len(a8)


def test_records_reproduce_the_limits_scores():
    suite = forced_suite(0.003, "ramp", seconds=10.0)
    found = limit_bounds(suite)
    assert stored_metrics_hold(suite, found)
    # Declared at the deadline's last sample, the entries' last chance.
    delays = [d for d in found["episodes"]["delay"] if d is not None]
    assert delays and all(d == pytest.approx(suite.deadline_s) for d in delays)


def test_decoys_come_from_the_suites_faults():
    suite = forced_suite(0.05, "sine")
    pool = [e.faults[0] for e in suite.episodes[:6]]
    draws = [decoy_fault(suite, s) for s in range(50)]
    assert all(d in pool for d in draws) and len({d.component for d in draws}) > 2
    assert decoy_fault(suite, 3) == decoy_fault(suite, 3)
    empty = Suite("none", {}, [{"seed": 1, "options": {"faults": []}}])
    assert decoy_fault(empty, 1).shape in ("bias", "ramp", "sine", "drift")


def test_the_amplitude_prior_is_the_suites():
    suite = builtin_suite("standard/test")
    prior = AmplitudePrior.of(suite)
    # Standard magnitudes are log-uniform up to 10 %: likelier inside than beyond.
    assert prior.log_density("PS3", "bias", 0.02) > prior.log_density("PS3", "bias", 0.5) + 5
    assert prior.log_density("PS3", "bias", 0.0) == -np.inf
    assert AmplitudePrior({}).log_density("PS3", "bias", 0.02) == 0.0  # flat: maximized


def fabricated(limit_outcomes, entry_outcomes, log_odds):
    n = len(limit_outcomes)
    columns = {"declared": ["N2"] * n, "delay": [1.0] * n, "t_end": [5.0] * n}
    bound = {
        "status": "bound",
        "metrics": {"score": 0.5, "false_alarm_rate": 0.0},
        "episodes": {**columns, "outcome": limit_outcomes, "log_odds": log_odds},
    }
    return {
        "suite": {"deadline_s": 5.0},
        "bounds": {"limit": bound},
        "isolators": {
            "x": {
                "status": "ok",
                "metrics": {"score": 0.4},
                "episodes": {**columns, "outcome": entry_outcomes},
            }
        },
    }


def test_entries_beating_the_limit_are_told_apart_as_ties_or_a_broken_bound():
    tie = fabricated(["wrong", "correct"], ["correct", "correct"], [0.5, 0.0])
    assert beaten_episodes(tie) == {"x": [0]} and confidently_beaten(tie) == []
    assert "near ties" in " ".join(limit_lines(tie))
    broken = fabricated(["wrong", "correct"], ["correct", "correct"], [np.log(TIE_ODDS) + 1, 0])
    assert confidently_beaten(broken) == [0]
    assert "NOT a bound" in " ".join(limit_lines(broken))
    assert scored_above_limit(tie) == []
    tie["isolators"]["x"]["metrics"] = {"score": 0.6}  # the limit's is 0.5
    assert scored_above_limit(tie) == ["x"]
    assert "x score above it" in " ".join(limit_lines(tie))


def test_the_linear_model_is_the_surrogates_jacobian():
    A, B, C, D = linear_model(6.0, 0.4)
    p = SurrogateParameters.at(6.0, 0.4)
    from fdigym.envs.ge21 import steady_state

    x0 = steady_state(p, np.zeros((1, 3)))
    h = 1e-6
    for j in range(2):
        dx = np.zeros((1, 2))
        dx[0, j] = h
        column = (
            state_derivative(p, x0 + dx, np.zeros((1, 3)))
            - state_derivative(p, x0 - dx, np.zeros((1, 3)))
        )[0] / (2 * h)
        np.testing.assert_allclose(A[:, j], column, atol=1e-7)
    for j in range(3):
        du = np.zeros((1, 3))
        du[0, j] = h
        np.testing.assert_allclose(
            D[:, j], (outputs(p, x0, du) - outputs(p, x0, -du))[0] / (2 * h), atol=1e-6
        )
    assert C.shape == (3, 2) and B.shape == (2, 3)
