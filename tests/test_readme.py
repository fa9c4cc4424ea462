"""The README's code runs as written (the environment example and the ten-line isolator), and
its board is the board of the results shipped with this version."""

import re
import sys
from pathlib import Path

import numpy as np

from fdigym.envs.rollout import run_episodes

README = Path(__file__).resolve().parent.parent / "README.md"


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_the_environment_example_runs():
    (env_block,) = [b for b in python_blocks() if "gym.make(" in b]
    space: dict = {}
    exec(env_block, space)
    assert space["obs"].shape == (18,) and space["terminated"] is False
    assert space["venv"].num_envs == 4096


def test_the_ten_line_isolator_runs_and_declares(tmp_path, monkeypatch):
    (block,) = [b for b in python_blocks() if "class Threshold" in b]
    assert len(block.strip().splitlines()) <= 12
    (tmp_path / "mymodule.py").write_text(block)
    monkeypatch.syspath_prepend(str(tmp_path))
    sys.modules.pop("mymodule", None)
    from mymodule import Threshold

    fault = {"component": "N2", "shape": "bias", "magnitude": 0.1, "onset": 1.0}
    options = [{"operating_point": 6.0, "faults": [fault]}, {"operating_point": 6.0, "faults": []}]
    records = run_episodes(Threshold(), options, seed=3, env_kwargs={"episode_seconds": 4.0})
    assert list(records.outcome) == ["correct", "correct_rejection"]
    assert np.isfinite(records.delay[0])


def test_the_readmes_board_is_the_board_of_the_shipped_results(shipped_board):
    from fdigym.benchmarks.summary import END, README_ROWS, START, board_markdown

    _, board = shipped_board
    block = README.read_text().split(START)[1].split(END)[0]
    assert block.strip() == board_markdown(board, README_ROWS).strip(), (
        "the README's board is stale: python -m fdigym.benchmarks.summary shipped README.md "
        "docs/results.md"
    )
    assert board["training_seeds"], "the replicas' records are shipped"
