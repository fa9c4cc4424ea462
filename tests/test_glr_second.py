"""The second-fault test of ``glr-sets``: the held profiles' continuation, the kernel's gain
against a direct least-squares fit, and a second fault after a sine that only it isolates."""

import numpy as np
import pytest

from fdigym.baselines.glr import signature_tables
from fdigym.baselines.glr_second import HeldProfiles, _held_column, _held_row
from fdigym.baselines.glr_sets import GLRSetBank
from fdigym.envs.config import EnvConfig
from fdigym.envs.ge21 import COMPONENTS
from fdigym.envs.ge21_env import simulate_observations
from fdigym.envs.innovations import grid_nodes, quadratic_input_design, scheduled_filters
from fdigym.envs.rollout import run_set_episodes

THRESHOLD = 42.41  # the calibrated threshold of the default configuration


def test_held_profiles_continue_their_responses_past_the_table():
    config = EnvConfig()
    node = 20
    design = scheduled_filters(config)[node]
    quadratic = quadratic_input_design(design, float(grid_nodes()[node]), config)
    held = HeldProfiles.build([(design, quadratic)], config.dt, (2.0,), (1.5, 3.3))
    assert held.period.tolist() == [1, 1, 0, 75, 165]  # step, ramp, drift, two sines
    steps = 900
    t = np.arange(steps) * config.dt
    ones, zeros = np.ones(steps), np.zeros(steps)
    long = [(ones, zeros), (np.minimum(t / 2.0, 1.0), zeros), (t, ones)]
    long += [(np.sin(2 * np.pi * t / p), np.cos(2 * np.pi * t / p)) for p in (1.5, 3.3)]
    reference = signature_tables(design, np.array(long), quadratic)[0]  # (steps, 6, 5, 2, 3)
    out = np.zeros((2, 3))
    for p in range(5):
        assert held.length[p] < 600  # past the table from here on
        for age in (0, 40, 300, 599, 777, 899):
            row, extra = _held_row(age, p, held.arrays)
            for a in range(len(COMPONENTS)):
                _held_column(held.table, 0, row, extra, a, out)
                scale = np.abs(reference[:, a, p]).max()
                np.testing.assert_allclose(out, reference[age, a, p], atol=2e-4 * scale)


def _pair_rows():
    """A sine on STP48 with a bias on PS3 5 s later, and the same sine alone."""
    sine = {"component": "STP48", "shape": "sine", "magnitude": -0.0779, "onset": 2.61}
    sine["period"] = 1.83
    bias = {"component": "PS3", "shape": "bias", "magnitude": 0.0132, "onset": 8.75}
    pair = {"operating_point": 3.9068, "deterioration": 0.0, "faults": [sine, bias]}
    return [pair, {**pair, "faults": [sine]}]


def test_the_gain_is_the_joint_least_squares_fit_over_the_held_fault_alone():
    options = _pair_rows()[:1]
    obs = simulate_observations(1, seed=[9000048], options=options, observe_operating_point=True)
    bank = GLRSetBank(task={}, threshold=THRESHOLD)
    bank.reset(1)
    done = np.ones(1, dtype=bool)
    for k in range(int(9.0 / bank.config.dt)):
        bank.act(obs[:, k], done)
        done[:] = False
    second = bank._second
    a = int(second.held[0])
    assert COMPONENTS[a] == "STP48"  # declared, held, and the test running
    x, nd, p = second.profiles, bank._node[0], int(second.profile[0])
    now, at = int(second.held_age[0]) - 1, int((bank._count[0] - 1) % bank.length)
    best = np.zeros(len(COMPONENTS))
    out = np.zeros((2, 3))
    for j in np.flatnonzero(bank._age[0] >= 1):
        span = int(bank._age[0, j])
        eps = np.array([second.history[0, (at - span + 1 + k) % bank.length] for k in range(span)])
        held = np.zeros((span, 2, 3))
        for k in range(span):
            row, extra = _held_row(now - span + 1 + k, p, x.arrays)
            _held_column(x.table, nd, row, extra, a, out)
            held[k] = out
        e = eps.reshape(-1)
        alone = _projection(held.transpose(0, 2, 1).reshape(-1, 2), e)
        for b in set(range(len(COMPONENTS))) - {a}:
            for q in range(bank.n_profiles):
                other = bank._sig[nd, :span, b, q].transpose(0, 2, 1).reshape(-1, 2)
                both = np.hstack([held.transpose(0, 2, 1).reshape(-1, 2), other])
                best[b] = max(best[b], _projection(both, e) - alone)
    np.testing.assert_allclose(second.gain[0], best, rtol=1e-5, atol=1e-6 * np.abs(best).max())
    assert best.argmax() == COMPONENTS.index("PS3")  # 0.25 s after its onset, the bias leads


def _projection(columns: np.ndarray, e: np.ndarray) -> float:
    """``e``'s energy in the span of ``columns`` (a column of zeros left out)."""
    columns = columns[:, np.abs(columns).sum(axis=0) > 0]
    fit, *_ = np.linalg.lstsq(columns, e, rcond=None)
    return float(e @ columns @ fit)


def test_a_second_fault_after_a_sine_is_isolated_by_the_test_alone():
    options = _pair_rows()
    stp48, n25, ps3 = (COMPONENTS.index(c) for c in ("STP48", "N25", "PS3"))
    bank = GLRSetBank(task={}, threshold=THRESHOLD)
    declared = run_set_episodes(bank, options, seed=[9000048, 9000048]).declared_at
    np.testing.assert_allclose(declared[0, [stp48, ps3]], [2.98, 9.06])
    assert np.isfinite(declared[0]).sum() == 2
    assert np.isfinite(declared[1]).sum() == 1  # the sine alone: nothing more declared
    # the pairs' rule alone holds the sine settled and names another sensor, too late
    pairs_only = GLRSetBank(task={}, threshold=THRESHOLD, explained_threshold=1e12)
    declared = run_set_episodes(pairs_only, options[:1], seed=[9000048]).declared_at
    np.testing.assert_allclose(declared[0, [stp48, n25]], [2.98, 9.98])
    assert np.isnan(declared[0, ps3])


@pytest.mark.parametrize(
    ("kwarg", "value"),
    [("explained_threshold", 0.0), ("explained_fraction", 1.0), ("explained_periods", ())],
)
def test_the_second_fault_tests_settings_are_checked(kwarg, value):
    with pytest.raises(ValueError, match=kwarg):
        GLRSetBank(task={}, threshold=THRESHOLD, **{kwarg: value})
