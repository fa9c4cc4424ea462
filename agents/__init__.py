"""Learned isolators: datasets, torch classifiers and stable-baselines3 agents.

``fdigym.agents.SB3Isolator`` runs any model saved by stable-baselines3 or sb3-contrib that was
trained on a fdigym env (:mod:`fdigym.agents.rl.sb3_zip`), loaded on first use.
"""

from typing import Any


def __getattr__(name: str) -> Any:
    if name == "SB3Isolator":
        from fdigym.agents.rl.sb3_zip import SB3Isolator

        return SB3Isolator
    raise AttributeError(f"module 'fdigym.agents' has no attribute {name!r}")
