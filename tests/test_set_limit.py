"""The multi-fault track's limit: the most probable assignment of components to an episode's
faults knowing their profiles, declared at each fault's deadline, and the track board's check
that it bounds."""

import numpy as np

from fdigym.benchmarks.multi_track import track_board
from fdigym.benchmarks.set_limit import SET_LIMIT, _hypotheses, _observe, set_limit_bound
from fdigym.benchmarks.suites import Suite, builtin_suite
from fdigym.envs.config import EnvConfig
from fdigym.envs.episodes import SHIFT_ENV_KWARGS
from fdigym.envs.ge21 import ACTUATORS, COMPONENTS
from fdigym.metrics import set_metrics


def test_the_set_limit_is_exact_on_the_papers_cases_at_each_faults_deadline():
    paper = builtin_suite("multi/paper")
    bound = set_limit_bound(paper)
    assert bound["status"] == "bound" and bound["metrics"]["score"] == 1.0
    staggered = next(
        k for k, e in enumerate(paper.episodes) if len({f.onset for f in e.faults}) == 2
    )
    at = dict(zip(COMPONENTS, bound["declared_at"][staggered], strict=True))
    # N2 from 1 s and PS3 from 3 s, declared at their own deadlines (5 s after each onset).
    assert at["N2"] == 6.0 and at["PS3"] == 8.0
    assert sum(v is not None for v in at.values()) == 2
    assert bound["declared_at"][-1] == [None] * len(COMPONENTS)  # the fault-free engine
    assert all(odds == 0.0 for odds in bound["log_odds"][:-1])


def test_a_noisy_stuck_sensor_is_assigned_only_where_its_reading_holds():
    stuck = {"component": "PS3", "shape": "stuck", "onset": 3.0}
    bias = {"component": "A8", "shape": "bias", "magnitude": 0.05, "onset": 2.0}
    episode = {"seed": 5, "options": {"operating_point": 2.0, "faults": [bias, stuck]}}
    suite = Suite("stuck-pair", {**SHIFT_ENV_KWARGS, "episode_seconds": 10.0}, [episode])
    config = EnvConfig.from_kwargs(**{**suite.env_kwargs, "obs_mode": "raw"})
    (seen,) = _observe(suite, config, suite.episodes)
    assignments = {h.components for h in _hypotheses(0, seen, config)}
    stuck_at = {COMPONENTS[c[1]] for c in assignments}
    assert stuck_at == {"PS3", *ACTUATORS}  # a noisy sensor only where its reading holds
    assert max(h.holding for h in _hypotheses(0, seen, config)) == 1
    bound = set_limit_bound(suite)
    assert bound["metrics"]["exact_set_accuracy"] == 1.0


def declared_one_second_after_onset(suite):
    """Declaration times ``(episodes, 6)`` naming every fault 1 s after its onset."""
    truth = np.full((len(suite.episodes), len(COMPONENTS)), np.nan)
    for i, e in enumerate(suite.episodes):
        for f in e.faults:
            truth[i, COMPONENTS.index(f.component)] = f.onset + 1.0
    return truth


def entry_of(suite, declared_at):
    """A track entry's results from its declaration times."""
    faults = [e.faults for e in suite.episodes]
    return {
        "status": "ok",
        "name": "x",
        "about": {"family": "test"},
        "adapter": False,
        "declared_at": np.where(np.isnan(declared_at), None, declared_at).tolist(),
        "metrics": set_metrics(faults, declared_at),
    }


def test_the_track_board_says_where_the_limit_does_not_bound():
    paper = builtin_suite("multi/paper")
    truth = declared_one_second_after_onset(paper)
    silent = np.full_like(truth, np.nan)
    blind = {**entry_of(paper, silent), "status": "bound", "log_odds": [10.0] * 20 + [None]}
    results = {
        paper.name: {
            "isolators": {"perfect": entry_of(paper, truth), "silent": entry_of(paper, silent)},
            "bounds": {SET_LIMIT: blind},
        }
    }
    board = track_board(results, [paper])
    cell = board["limit"][paper.name]
    assert cell["score"] == 0.25 and cell["above"] == ["perfect"]  # exact on fault-free only
    assert cell["beaten_episodes"] == {"perfect": 20}
    assert cell["confidently_beaten"] == {"perfect": 20}
    # The limit's row leaves the entries' scores and intervals as they are.
    del results[paper.name]["bounds"]
    assert track_board(results, [paper])["rows"] == board["rows"]
