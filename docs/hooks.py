"""mkdocs hook: the import package's source as griffe reads it. pyproject's package-dir maps
``fdigym.envs`` to ``envs/`` and so on, a layout griffe cannot follow, so the build stages the
package under ``runs/api-src/fdigym`` as links to the repository's files."""

from __future__ import annotations

import shutil
from pathlib import Path

from mkdocs.plugins import event_priority

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parent.parent
STAGE = ROOT / "runs" / "api-src"


@event_priority(100)  # before mkdocstrings reads its paths
def on_config(config, **kwargs):
    package_dirs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-dir"
    ]
    shutil.rmtree(STAGE, ignore_errors=True)
    for package, folder in package_dirs.items():
        staged = STAGE.joinpath(*package.split("."))
        staged.mkdir(parents=True, exist_ok=True)
        for path in (ROOT / folder).glob("*.py"):  # griffe does not walk linked folders
            (staged / path.name).symlink_to(path)
    return config
