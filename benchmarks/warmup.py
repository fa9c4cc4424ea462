"""Imported once by the bench's fork server (:data:`fdigym.benchmarks.workers.PRELOAD`): it
runs the compiled kernels (the engine's, the innovation features', the GLR test's) on a tiny
batch, so that every worker forked from the server starts with them loaded instead of
loading them from numba's cache itself (about 0.4 s per worker on 2 cores)."""

from __future__ import annotations

import numpy as np

from fdigym.baselines.glr import GLRBank
from fdigym.envs.ge21_env import GE21VectorEnv


def warm_kernels() -> None:
    """One step of every observation path and of the GLR test, two rows each."""
    watch = np.zeros(2, dtype=np.int64)
    for mode in ("both", "innovations"):
        venv = GE21VectorEnv(num_envs=2, obs_mode=mode, observe_operating_point=True)
        venv.reset(seed=0)
        venv.step(watch)
    bank = GLRBank(threshold=np.inf)
    bank.reset(2)
    bank.act(np.zeros((2, 7)), np.ones(2, dtype=bool))


warm_kernels()
