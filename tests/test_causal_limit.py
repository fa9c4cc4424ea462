"""The causal references: window-limited tests that know the fault's profile (and amplitude)
but not its onset, calibrated to the false-alarm target, scored with the entries' rule; and
the board's distance to the frontier."""

import gzip
import json
from pathlib import Path

import numpy as np
import pytest

from fdigym.benchmarks import causal_limit
from fdigym.benchmarks.causal_limit import (
    CAUSAL_LIMITS,
    KNOWN,
    PROFILE,
    Evidence,
    causal_bounds,
    decide,
    scan,
)
from fdigym.benchmarks.references import FRONTIER, above_frontier, frontier_distance
from fdigym.benchmarks.scoring import stored_metrics_hold
from fdigym.benchmarks.suites import BOARD_SUITES, Suite, builtin_suite
from fdigym.envs.episodes import SHIFT_ENV_KWARGS
from fdigym.envs.ge21 import ACTUATORS, COMPONENTS
from fdigym.isolation import FalseAlarmSpec
from tests.test_limit import forced_suite

SHIPPED = Path(__file__).resolve().parents[1] / "benchmarks" / "shipped"


#: A 300-episode calibration where the test is not about the false-alarm rate.
QUICK = FalseAlarmSpec(episodes=300)


def brute_force(templates, eps, known):
    """``max(0, max_tau L_c(tau, t))`` written out, onset by onset."""
    m, window, _ = templates.shape
    out = np.zeros((m, len(eps)))
    for c in range(m):
        for t in range(len(eps)):
            for tau in range(max(0, t - window + 1), t + 1):
                r = templates[c, : t - tau + 1]
                s = float(np.sum(r * eps[tau : t + 1]))
                e = float(np.sum(r * r))
                value = s - e / 2 if known else (s * s / (2 * e) if e > 0 else 0.0)
                out[c, t] = max(out[c, t], value)
    return out


@pytest.mark.parametrize("known", [True, False])
def test_the_scan_is_the_window_limited_test_and_causal(known):
    rng = np.random.default_rng(3)
    templates = rng.normal(size=(6, 7, 3))
    templates[2, :3] = 0.0  # a signature that starts late: no evidence at first
    eps = rng.normal(size=(40, 3)) + 0.5 * templates[1, 0]
    out = np.empty((6, 40))
    scan(templates, eps, known, out)
    np.testing.assert_allclose(out, brute_force(templates, eps, known), rtol=1e-10, atol=1e-12)
    later = eps.copy()
    later[25:] = rng.normal(size=(15, 3)) * 10
    changed = np.empty((6, 40))
    scan(templates, later, known, changed)
    np.testing.assert_array_equal(changed[:, :25], out[:, :25])  # the past only


def test_a_larger_margin_never_declares_earlier_and_the_lead_decides():
    rng = np.random.default_rng(0)
    g = np.cumsum(rng.exponential(size=(30, 6, 50)), axis=2)
    evidence = Evidence({KNOWN: g}, np.full((30, 6), -1))
    declared, component, sample, statistic = decide(evidence, KNOWN, 20.0, 0.0)
    later = decide(evidence, KNOWN, 20.0, 5.0)
    for k in range(30):
        assert declared[k] and statistic[k] > 20.0
        assert component[k] == COMPONENTS[int(np.argmax(g[k, :, sample[k]]))]
        assert (not later[0][k]) or later[2][k] >= sample[k]
    proof = np.full((30, 6), -1)
    proof[0, 4] = 3  # a sensor proven stuck at sample 3 is declared there
    found = decide(Evidence({KNOWN: g}, proof), KNOWN, 1e9, 0.0)
    assert (found[0][0], found[1][0], found[2][0]) == (True, "N25", 3)
    assert not any(found[0][1:])


@pytest.mark.parametrize("shape", ["bias", "ramp", "sine", "drift"])
def test_the_causal_references_isolate_forced_large_faults_after_onset(shape):
    suite = forced_suite(0.05, shape, false_alarms=QUICK)
    found = causal_bounds(suite)
    for name in CAUSAL_LIMITS:
        records = found[name]["episodes"]
        assert records["outcome"] == ["correct"] * 6 + ["correct_rejection"], name
        assert all(0.0 <= d <= suite.deadline_s for d in records["delay"][:6])
        assert found[name]["threshold"] > 0.0
        assert found[name]["margin"] == causal_limit.MARGIN[name]
        assert stored_metrics_hold(suite, found[name])


def test_stuck_and_dead_sensors_are_declared_where_their_readings_prove_it():
    for shape in ("stuck", "dead"):
        suite = forced_suite(0.1, shape, op=2.0, env=SHIFT_ENV_KWARGS, false_alarms=QUICK)
        found = causal_bounds(suite)
        for name in CAUSAL_LIMITS:
            records = found[name]["episodes"]
            sensors = slice(len(ACTUATORS), 6)
            assert records["outcome"][sensors] == ["correct"] * 3, (shape, name)
            # Two equal readings prove it within one sample of onset.
            assert all(0.0 <= d <= 0.02 + 1e-9 for d in records["delay"][sensors])


def test_the_threshold_holds_on_fresh_fault_free_engines():
    # Calibrated on its 2000 engines, tested on 2000 others: at most the target's Wilson
    # bound of them pass either rule's threshold.
    suite = Suite(
        "quiet",
        {"episode_seconds": 6.0},
        [{"seed": 4_900_000 + k, "options": {"faults": []}} for k in range(2000)],
    )
    found = causal_bounds(suite)
    for name in CAUSAL_LIMITS:
        alarms = sum(o == "false_alarm" for o in found[name]["episodes"]["outcome"])
        assert found[name]["metrics"]["false_alarm_rate"] == alarms / 2000
        assert alarms <= 8  # Wilson 95 % upper bound of a 1e-3 rate on 2000 episodes: 3.4e-3


def fabricated(scores_hits):
    """One suite's results: entries and the frontier with the given per-episode hits."""
    n = len(next(iter(scores_hits.values())))
    episodes = [
        {
            "seed": k,
            "options": {
                "faults": [{"component": "N2", "shape": "bias", "onset": 1.0, "magnitude": 0.05}]
            },
        }
        for k in range(n)
    ]
    suite = Suite("made", {}, episodes)

    def entry(hits, status):
        return {
            "status": status,
            "metrics": {"score": float(np.mean(hits))},
            "episodes": {
                "outcome": ["correct" if h else "missed" for h in hits],
                "declared": ["N2" if h else None for h in hits],
                "delay": [1.0 if h else None for h in hits],
            },
        }

    results = {
        "suite": {"deadline_s": 5.0},
        "isolators": {k: entry(v, "ok") for k, v in scores_hits.items() if k != FRONTIER},
        "bounds": {FRONTIER: entry(scores_hits[FRONTIER], "bound")},
    }
    return results, suite.episodes


def test_entries_above_the_frontier_beyond_chance_are_named():
    rng = np.random.default_rng(1)
    frontier = rng.random(400) < 0.6
    close = frontier.copy()
    close[:4] = True  # a few episodes more: within chance
    results, episodes = fabricated(
        {FRONTIER: frontier, "close": close, "better": np.ones(400, bool)}
    )
    found = above_frontier(results, episodes)
    assert list(found) == ["better"] and found["better"][0] > 0.2
    distance = frontier_distance(results)
    assert distance["entry"] == "better" and distance["distance"] == pytest.approx(
        np.mean(frontier) - 1.0
    )


@pytest.mark.parametrize("suite_name", BOARD_SUITES)
def test_no_shipped_entry_scores_above_the_frontier_beyond_chance(suite_name, capsys):
    path = SHIPPED / f"{suite_name.replace('/', '-')}.json.gz"
    results = json.loads(gzip.decompress(path.read_bytes()))
    suite = builtin_suite(suite_name)
    assert set(CAUSAL_LIMITS) <= set(results["bounds"])
    assert above_frontier(results, suite.episodes) == {}
    distance = frontier_distance(results)
    with capsys.disabled():
        print(
            f"\n{suite_name}: best {distance['entry']} {distance['score']:.3f}, "
            f"{FRONTIER} {distance['frontier']:.3f} (distance {distance['distance']:+.3f}); "
            f"{PROFILE} {results['bounds'][PROFILE]['metrics']['score']:.3f}"
        )
