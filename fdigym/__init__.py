"""fdigym: a Gymnasium benchmark for fault detection and isolation in GE-21 engine control.

Importing ``fdigym`` registers the environments by entry-point strings and imports no
subpackage::

    import gymnasium as gym
    import fdigym  # noqa: F401

    env = gym.make("fdigym/GE21-v0")
"""

from fdigym._blas import apply_coretype_choice

apply_coretype_choice()  # only where the user asks; before gymnasium loads NumPy

import gymnasium  # noqa: E402

from fdigym._version import __version__  # noqa: E402

#: kwargs of ``fdigym/GE21Paper-v0``: the conditions of the paper's Sec. 6.3.
PAPER_KWARGS = {
    "loop": "open",
    "noise": None,
    "operating_point": 9.0,
    "episode_seconds": 10.0,
    "fault_distribution": {
        "probability": 1.0,
        "shapes": ["ramp"],
        "magnitude": [-0.05, -0.10],
        "ramp_time": 1.0,
        "onset": 1.0,
    },
}

for _id, _module, _kwargs in (
    ("fdigym/GE21-v0", "ge21_env:GE21", {}),
    ("fdigym/GE21Paper-v0", "ge21_env:GE21", PAPER_KWARGS),
    ("fdigym/GE21Multi-v0", "multi_env:GE21Multi", {}),
):
    if _id not in gymnasium.registry:
        gymnasium.register(
            id=_id,
            entry_point=f"fdigym.envs.{_module}Env",
            vector_entry_point=f"fdigym.envs.{_module}VectorEnv",
            kwargs=_kwargs,
        )

__all__ = ["PAPER_KWARGS", "__version__"]
