"""The disk cache of calibrations: read back, rebuilt when damaged, shipped values served,
values of other code never read."""

import json
import sys
import types

import numpy as np
import pytest

from fdigym import cache


@pytest.fixture
def folders(tmp_path, monkeypatch):
    monkeypatch.setenv(cache.CACHE_ENV, str(tmp_path / "user"))
    monkeypatch.setattr(cache, "SHIPPED", tmp_path / "shipped")
    return tmp_path / "user" / "calibrations", tmp_path / "shipped"


def test_a_cached_calibration_is_read_back_and_a_corrupted_one_rebuilt(folders):
    user, _ = folders
    calls = []

    def compute():
        calls.append(1)
        return 13.5

    key = ["causal-limit", {"dt": 0.02}]
    assert cache.disk_cached(key, compute) == 13.5
    assert cache.disk_cached(key, compute) == 13.5
    assert len(calls) == 1
    (path,) = user.iterdir()
    for damage in ('{"key": "x", "value": 1.0, "check": "y"}', "{trunc", ""):
        path.write_text(damage)
        assert cache.disk_cached(key, compute) == 13.5
    path.write_text(path.read_text().replace("13.5", "99.0"))
    assert cache.disk_cached(key, compute) == 13.5
    assert len(calls) == 5
    assert cache.disk_cached(["causal-limit", {"dt": 0.05}], compute) == 13.5 and len(calls) == 6


def test_arrays_round_trip_and_shipped_values_serve_an_empty_user_cache(folders):
    user, shipped = folders
    value = cache.disk_cached(["bank", 1], lambda: np.array([1.5, 2.25, 3.0]))
    np.testing.assert_array_equal(value, [1.5, 2.25, 3.0])
    (path,) = user.iterdir()
    shipped.mkdir()
    path.rename(shipped / path.name)
    cache.write_manifest()
    before = cache.SOURCES["shipped"]
    value = cache.disk_cached(["bank", 1], lambda: pytest.fail("recomputed a shipped value"))
    np.testing.assert_array_equal(value, [1.5, 2.25, 3.0])
    assert cache.SOURCES["shipped"] == before + 1
    # an edited shipped value, its checksum recomputed, is not the file the manifest pins: it
    # is recomputed (into the user's cache; the package is read only)
    record = json.loads((shipped / path.name).read_text())
    forged = [9.0, 9.0, 9.0]
    digest = record["key"]
    check = cache._check(digest, forged)
    (shipped / path.name).write_text(json.dumps({"key": digest, "value": forged, "check": check}))
    assert cache.disk_cached(["bank", 1], lambda: 7.0) == 7.0
    assert (user / path.name).is_file()


@pytest.mark.parametrize(
    "forge", [lambda v: v * 1000, lambda v: float("nan"), lambda v: -1.0, lambda v: v * 0.001]
)
def test_a_forged_cached_calibration_with_its_checksum_is_recomputed(folders, forge):
    user, _ = folders
    bounds = (25.0, 1e4)  # a GLR threshold's: the floor and the log-likelihood ceiling
    assert cache.disk_cached(["glr", 2], lambda: 30.0, bounds) == 30.0
    (path,) = user.iterdir()
    record = json.loads(path.read_text())
    value = forge(record["value"])
    text = json.dumps(
        {"key": record["key"], "value": value, "check": cache._check(record["key"], value)}
    )
    path.write_text(text)
    rejected = cache.SOURCES["rejected"]
    with pytest.warns(UserWarning, match="not finite inside"):
        assert cache.disk_cached(["glr", 2], lambda: 30.0, bounds) == 30.0
    assert cache.SOURCES["rejected"] == rejected + 1


def test_a_calibration_of_other_code_is_not_read_back(folders, tmp_path, monkeypatch):
    package = tmp_path / "plugin"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "rule.py").write_text("LEVEL = 1\n")
    module = types.ModuleType("plugin_under_test")
    module.__file__ = str(package / "__init__.py")
    monkeypatch.setitem(sys.modules, "plugin_under_test", module)
    digest = cache.code_digest.__wrapped__
    first = digest(("plugin_under_test",))
    assert digest(("plugin_under_test",)) == first
    (package / "rule.py").write_text("LEVEL = 2\n")
    assert digest(("plugin_under_test",)) != first
    calls = []
    for level in (1, 2, 1):
        (package / "rule.py").write_text(f"LEVEL = {level}\n")
        cache.disk_cached(["rule", digest(("plugin_under_test",))], lambda: calls.append(1) or 4.0)
    assert len(calls) == 2  # the first code's value is read back when that code returns


def test_the_code_digest_does_not_depend_on_how_the_packages_lie_on_disk(tmp_path):
    # A wheel nests the subpackages inside the core's folder; a checkout maps them from
    # sibling folders. The shipped calibrations are keyed by this digest: equal in both.
    import shutil
    import site
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    wheel = tmp_path / "site" / "fdigym"
    shutil.copytree(root / "fdigym", wheel, ignore=shutil.ignore_patterns("__pycache__"))
    for folder in ("envs", "baselines", "agents", "benchmarks"):
        shutil.copytree(root / folder, wheel / folder, ignore=shutil.ignore_patterns("__pycache__"))
    code = (
        "import fdigym.envs.ge21, fdigym.baselines, fdigym.agents.common\n"
        "from fdigym.cache import code_digest\n"
        "print(fdigym.cache.__file__)\n"
        "print(code_digest(('fdigym.envs', 'fdigym.baselines', 'fdigym.agents')))\n"
        "print(code_digest(('fdigym.envs', 'fdigym.baselines')))\n"
        "print(code_digest(()))\n"
    )
    # -S: no site processing, so the checkout's editable-install finder is not loaded.
    path = [str(tmp_path / "site"), *site.getsitepackages()]
    found = subprocess.run(
        [sys.executable, "-S", "-c", "import fdigym.cache\n" + code],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={"PYTHONPATH": ":".join(path), "PATH": "/usr/bin:/bin"},
        check=True,
    ).stdout.split()
    assert found[0].startswith(str(wheel))
    here = subprocess.run(
        [sys.executable, "-c", "import fdigym.cache\n" + code],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        check=True,
    ).stdout.split()
    assert here[0].startswith(str(root / "fdigym"))
    assert found[1:] == here[1:]
    assert len(set(found[1:])) == 3
