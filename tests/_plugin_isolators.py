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


class ExitsCleanly(AlwaysWatch):
    """Calls ``sys.exit(0)`` in ``act``."""

    name = "exits"

    def act(self, obs, done):
        import sys

        sys.exit(0)


class HardExit(AlwaysWatch):
    """Calls ``os._exit(0)`` in ``act``: no exception, no cleanup."""

    name = "hard-exit"

    def act(self, obs, done):
        import os

        os._exit(0)


class IgnoresAlarmAndHangs(AlwaysWatch):
    """Ignores SIGALRM, then never returns."""

    name = "ignores-alarm"

    def act(self, obs, done):
        import signal
        import time

        signal.signal(signal.SIGALRM, signal.SIG_IGN)
        while True:
            time.sleep(0.05)


class ChangesDirectory(AlwaysWatch):
    """Moves the process to another directory in ``reset``."""

    name = "changes-directory"

    def reset(self, n_envs, seed=None):
        import os
        import tempfile

        os.chdir(tempfile.gettempdir())
        super().reset(n_envs, seed)


class _Unprintable(Exception):
    def __str__(self):
        raise RuntimeError("no text for you")


class RaisesUnprintable(AlwaysWatch):
    """Raises an exception whose ``__str__`` raises."""

    name = "raises-unprintable"

    def act(self, obs, done):
        raise _Unprintable()


#: Where :class:`SpawnsChild` writes its child's pid (the worker has no other channel).
CHILD_PID_FILE = "fdigym-test-spawned-child.pid"


class SpawnsChild(AlwaysWatch):
    """Starts a long-lived child process (its pid in :data:`CHILD_PID_FILE` of the temporary
    folder), then fails."""

    name = "spawns-child"

    def reset(self, n_envs, seed=None):
        import os
        import subprocess
        import tempfile

        child = subprocess.Popen(["sleep", "600"])
        with open(os.path.join(tempfile.gettempdir(), CHILD_PID_FILE), "w") as f:
            f.write(str(child.pid))
        raise RuntimeError("left a child behind")


class HugeError(AlwaysWatch):
    """Raises an exception with a 5 MB message."""

    name = "huge-error"

    def act(self, obs, done):
        raise RuntimeError("x" * 5_000_000)


class RunningMean:
    """A shared stream (:class:`fdigym.isolation.SharedStream`): each row's running mean of
    its readings, ready after five samples; it counts the samples it computed."""

    key = "running-mean"

    def __init__(self):
        self.updates = 0

    def reset(self, n):
        self.total = np.zeros((n, 6))
        self.count = np.zeros(n, dtype=np.int64)
        self.live = np.ones(n, dtype=bool)

    def retire(self, rows):
        self.live = ~np.asarray(rows, dtype=bool)

    def ready_after(self, samples):
        return np.asarray(samples) >= 5

    def update(self, obs, restart):
        self.updates += 1
        self.total[restart] = 0.0
        self.count[restart] = 0
        self.total[self.live] += obs[self.live, :6]
        self.count[self.live] += 1
        return self.total / np.maximum(self.count, 1)[:, None], self.ready_after(self.count)


class MeanShift(AlwaysWatch):
    """Declares the reading whose running mean moved furthest from where it was when the
    stream became ready, once past ``limit``: a reader of :class:`RunningMean`, declared to
    the harness."""

    name = "mean-shift"
    shares_stream = RunningMean.key
    limit = 0.005

    def __init__(self):
        self.shared_stream = RunningMean()

    def reset(self, n_envs, seed=None):
        super().reset(n_envs, seed)
        self.shared_stream.reset(n_envs)
        self.fresh = np.ones(n_envs, dtype=bool)
        self.start = np.full((n_envs, 6), np.nan)

    def act(self, obs, done):
        restart = np.asarray(done) | self.fresh
        self.fresh[:] = False
        mean, ready = self.shared_stream.update(obs, restart)
        self.start[restart | ~ready] = np.nan
        first = ready & np.isnan(self.start[:, 0])
        self.start[first] = mean[first]
        shift = np.abs(mean - self.start)
        shift = np.where(ready[:, None], shift, 0.0)
        declare = shift.max(axis=1) > self.limit
        return np.where(declare, 1 + shift.argmax(axis=1), 0).astype(np.int64)


class WideMeanShift(MeanShift):
    """:class:`MeanShift` with a wider limit."""

    name = "wide-mean-shift"
    limit = 0.02


class MeanShiftRaises(MeanShift):
    """A reader of :class:`RunningMean` that fails on its tenth step."""

    name = "mean-shift-raises"

    def act(self, obs, done):
        self.calls = getattr(self, "calls", 0) + 1
        if self.calls == 10:
            raise RuntimeError("reader exploded")
        return super().act(obs, done)


#: Environment variable naming the file where :class:`HangsWithChild` writes its worker's and
#: its child's pids.
PIDS_ENV = "FDIGYM_TEST_PIDS"


class HangsWithChild(AlwaysWatch):
    """Starts a long-lived child, writes its worker's pid and the child's (to the file
    :data:`PIDS_ENV` names), then never returns from its first step."""

    name = "hangs-with-child"

    def reset(self, n_envs, seed=None):
        import os
        import subprocess

        super().reset(n_envs, seed)
        child = subprocess.Popen(["sleep", "600"])
        with open(os.environ[PIDS_ENV], "w") as f:
            f.write(f"{os.getpid()} {child.pid}")

    def act(self, obs, done):
        import time

        while True:
            time.sleep(0.05)


class Unseeded(AlwaysWatch):
    """Declares N2 at random moments from an unseeded generator: its records are not a
    function of its episodes."""

    name = "unseeded"

    def reset(self, n_envs, seed=None):
        super().reset(n_envs, seed)
        self.rng = np.random.default_rng()

    def act(self, obs, done):
        return np.where(self.rng.random(self.n) < 0.01, 4, 0).astype(np.int64)


class ReadsTheBatch(AlwaysWatch):
    """Declares N2 where a row's reading is above the batch's mean: a row's actions depend on
    the other rows."""

    name = "reads-the-batch"

    def act(self, obs, done):
        above = obs[:, 3] > obs[:, 3].mean() + 0.05
        return np.where(above, 4, 0).astype(np.int64)


class MisspelledFamily(AlwaysWatch):
    """States a family the board does not know."""

    name = "misspelled-family"
    family = "model based"
