"""Fixtures shared by test modules."""

import json

import pytest

import fdigym  # noqa: F401


@pytest.fixture(scope="session")
def shipped_board(tmp_path_factory):
    """The folder of the board of the results shipped with this version, and its board."""
    from fdigym.benchmarks.summary import write_shipped_board

    folder = write_shipped_board(tmp_path_factory.mktemp("shipped-board"))
    return folder, json.loads((folder / "board.json").read_text())
