"""The genie bound: the GLR that knows the fault's time profile, and the isolation SNR."""

import numpy as np
import pytest

from fdigym.benchmarks.genie import fault_profile, genie_bound, glr_decisions
from fdigym.benchmarks.suites import Suite
from fdigym.envs.ge21 import COMPONENTS, SurrogateParameters, outputs, state_derivative
from fdigym.innovations import linear_model


def forced_suite(magnitude, shape="bias", op=5.0):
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
        episodes.append({"seed": 10 + k, "options": {"operating_point": op, "faults": [fault]}})
    episodes.append({"seed": 99, "options": {"operating_point": op, "faults": []}})
    return Suite("forced", {"episode_seconds": 8.0}, episodes)


@pytest.mark.parametrize("shape", ["bias", "ramp", "sine", "drift"])
def test_the_genie_isolates_forced_large_faults(shape):
    result = genie_bound(forced_suite(0.05, shape))
    assert result["status"] == "bound"
    outcomes = result["episodes"]["outcome"]
    assert outcomes == ["correct"] * 6 + ["correct_rejection"]
    assert result["metrics"]["balanced_accuracy"] == 1.0
    assert all(snr > 5 for snr in result["episodes"]["snr"][:6])


def test_snr_grows_with_the_fault_and_small_faults_are_hard():
    small = genie_bound(forced_suite(0.0005))["episodes"]["snr"][:6]
    large = genie_bound(forced_suite(0.01))["episodes"]["snr"][:6]
    for s, big in zip(small, large, strict=True):
        assert big == pytest.approx(20 * s, rel=0.05)  # linear in the amplitude
    assert min(small) < 3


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


def test_glr_picks_the_signature_the_data_follow():
    rng = np.random.default_rng(0)
    w = rng.normal(size=(6, 200, 3))
    eps = 0.5 * w[4] + rng.normal(size=(200, 3))
    assert glr_decisions(eps, w)[-1] == 4


def test_fault_profiles():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    ramp = {"component": "A8", "shape": "ramp", "magnitude": -0.1, "onset": 1.0, "ramp_time": 2.0}
    np.testing.assert_allclose(fault_profile(ramp, t, True), [0, 0, 0.5, 1.0])
    np.testing.assert_allclose(fault_profile(ramp, t, False), [0, 0, -0.05, -0.1])
    dead = {"component": "N2", "shape": "dead", "onset": 2.0}
    np.testing.assert_allclose(fault_profile(dead, t, False), [0, 0, -1.0, -1.0])
