"""The documentation site covers the package: every public module has its API page entry
(the site itself is built with ``mkdocs build --strict`` by ``make docs``)."""

import re

from test_layers import ROOT, package_modules


def test_every_public_module_is_on_an_api_page():
    documented = set()
    for page in (ROOT / "docs" / "api").glob("*.md"):
        documented |= set(re.findall(r"^::: (\S+)$", page.read_text(), flags=re.M))
    public = {
        name
        for name in package_modules()
        if not any(part.startswith("_") for part in name.split("."))
    }
    assert public - documented == set()
    assert documented - set(package_modules()) == set()  # no page names a module that is gone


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
