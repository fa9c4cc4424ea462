"""The documentation site covers the package: every public module has its API page entry
(the site itself is built with ``mkdocs build --strict`` by ``make docs``)."""

import re

from test_layers import ROOT, package_modules


def test_every_public_module_is_on_an_internals_page_and_the_public_api_exists():
    import importlib

    documented = set()
    for page in (ROOT / "docs" / "api" / "internals").glob("*.md"):
        documented |= set(re.findall(r"^::: (\S+)$", page.read_text(), flags=re.M))
    public = {
        name
        for name in package_modules()
        if not any(part.startswith("_") for part in name.split("."))
    }
    assert public - documented == set()
    assert documented - set(package_modules()) == set()  # no page names a module that is gone
    api = re.findall(r"^::: (\S+)$", (ROOT / "docs" / "api" / "index.md").read_text(), re.M)
    assert len(api) >= 20
    for target in api:  # each an object of a module of the package
        module, _, name = target.rpartition(".")
        assert module in package_modules(), target
        assert hasattr(importlib.import_module(module), name), target


def test_the_environment_page_states_the_observation_space_as_it_is():
    import gymnasium as gym
    import numpy as np

    import fdigym  # noqa: F401
    from fdigym.envs.config import GPV_NAMES, RAW_NAMES

    rows = {}
    page = (ROOT / "docs" / "environment.md").read_text()
    for line in page.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) == 6 and cells[0].isdigit():
            rows[int(cells[0])] = cells
    space = gym.make("fdigym/GE21-v0", obs_mode="both").observation_space
    names = RAW_NAMES + GPV_NAMES
    assert sorted(rows) == list(range(10))  # one row each, then the angles grouped
    for i, cells in rows.items():
        assert cells[1] == f"`{names[i]}`"
        np.testing.assert_allclose(
            [float(cells[4]), float(cells[5])], [space.low[i], space.high[i]], atol=6e-4
        )
    assert np.all(space.low[10:] == 0) and np.allclose(space.high[10:], np.pi / 2)
    assert len(names) == space.shape[0] == 18


def test_the_results_page_is_the_board_of_the_shipped_results(shipped_board):
    from fdigym.benchmarks.summary import results_page

    folder, _ = shipped_board
    assert (ROOT / "docs" / "results.md").read_text() == results_page(folder), (
        "docs/results.md is stale: python -m fdigym.benchmarks.summary shipped README.md "
        "docs/results.md"
    )
    assert (ROOT / "docs" / "learning_curves.png").is_file() == (
        folder / "learning_curves.png"
    ).is_file()


def test_the_reproduction_page_is_what_the_reproduction_writes(tmp_path):
    from fdigym.benchmarks.reproduce import write_reproduction

    write_reproduction(tmp_path, page=False)
    shipped = ROOT / "docs" / "reproduce"
    assert (shipped / "reproduce.md").read_text() == (tmp_path / "reproduce.md").read_text(), (
        "docs/reproduce is stale: python -m fdigym.benchmarks.reproduce docs/reproduce"
    )
    assert sorted(p.name for p in shipped.iterdir()) == sorted(p.name for p in tmp_path.iterdir())


def test_the_suites_page_states_each_built_in_suite_as_it_is():
    from fdigym.benchmarks.suites import BUILTIN_SUITES, builtin_suite

    page = (ROOT / "docs" / "suites.md").read_text()
    table = page.split("<!-- suites:start -->")[1].split("<!-- suites:end -->")[0]
    rows = {}
    for line in table.strip().splitlines()[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows[cells[0].strip("`")] = cells
    assert list(rows) == list(BUILTIN_SUITES)
    default = builtin_suite("nominal").config
    for name, (_, episodes, first, env, _) in rows.items():
        suite = builtin_suite(name)
        assert int(episodes) == len(suite.episodes)
        assert int(first) == suite.episodes[0].seed
        assert env.startswith(f"{suite.config.loop} loop")
        noise = max(suite.config.noise.sensor)
        assert ("noise free" in env) == (noise == 0.0)
        assert ("twice the noise" in env) == (noise == 2 * max(default.noise.sensor))


def test_the_protocol_pages_isolator_runs_and_declares():
    block = re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "protocol.md").read_text(), re.S)
    space: dict = {}
    exec(block[-1], space)
    from fdigym.envs.rollout import run_episodes

    fault = {"component": "N25", "shape": "bias", "magnitude": 0.1, "onset": 2.0}
    options = [{"operating_point": 6.0, "faults": [fault]}, {"operating_point": 6.0, "faults": []}]
    records = run_episodes(
        space["SensorJump"](), options, seed=3, env_kwargs={"episode_seconds": 4.0}
    )
    assert list(records.outcome) == ["correct", "correct_rejection"]
    assert 0.0 <= records.delay[0] < 0.1
