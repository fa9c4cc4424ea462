"""Third-party-style isolators for the harness tests, loaded by ``module:Class``."""

import numpy as np


class AlwaysWatch:
    """Never declares: every fault is missed, every fault-free episode correctly rejected."""

    name = "always-watch"
    obs_mode = "raw"

    def reset(self, n_envs, seed=None):
        self.n = n_envs

    def act(self, obs, done):
        return np.zeros(self.n, dtype=np.int64)


class Raises(AlwaysWatch):
    """Fails on its tenth step."""

    name = "raises"

    def reset(self, n_envs, seed=None):
        super().reset(n_envs, seed)
        self.calls = 0

    def act(self, obs, done):
        self.calls += 1
        if self.calls == 10:
            raise RuntimeError("isolator exploded")
        return super().act(obs, done)


class WrongShape(AlwaysWatch):
    """Returns one action too many."""

    name = "wrong-shape"

    def act(self, obs, done):
        return np.zeros(self.n + 1, dtype=np.int64)


class NaNActions(AlwaysWatch):
    """Returns floating-point NaN actions."""

    name = "nan-actions"

    def act(self, obs, done):
        return np.full(self.n, np.nan)


class OutOfRange(AlwaysWatch):
    """Returns action 9."""

    name = "out-of-range"

    def act(self, obs, done):
        return np.full(self.n, 9, dtype=np.int64)


class Hangs(AlwaysWatch):
    """Never returns from its fifth step."""

    name = "hangs"

    def reset(self, n_envs, seed=None):
        super().reset(n_envs, seed)
        self.calls = 0

    def act(self, obs, done):
        import time

        self.calls += 1
        while self.calls >= 5:
            time.sleep(0.05)
        return super().act(obs, done)
