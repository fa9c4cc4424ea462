"""Calibrated values on disk: a threshold computed once per machine, or shipped with the
package, keyed by everything it depends on (the code it runs included).

A value is stored as JSON under the SHA-256 of its key (its inputs and the code's digest:
:func:`code_digest`), with a checksum of key and value. Reads look first in the calibrations
shipped in the package (:data:`SHIPPED`, written by ``python -m
fdigym.benchmarks.calibrations``), each pinned by its file's SHA-256 in the folder's
:data:`MANIFEST`, then in the user's cache (:data:`CACHE_ENV`, default ``~/.cache/fdigym``).
The checksum catches damage, not forgery (anyone can recompute it), so a value read from the
user's cache is used only when it is plausible: finite and inside the range its caller states
for the statistic (``bounds``); otherwise it is recomputed, counted as ``rejected`` in
:data:`SOURCES` (which the reports show) and a warning names the file. A forged value inside
the stated range is not caught: the board's own configurations are served from the pinned
shipped values. Writes go to the user's cache only.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import tempfile
import warnings
from collections import Counter
from collections.abc import Callable
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from fdigym._version import __version__
from fdigym.checks import shorten

#: Environment variable naming the folder of cached calibrations (default ``~/.cache/fdigym``).
CACHE_ENV = "FDIGYM_CACHE"
#: The calibrations shipped with the package (read only).
SHIPPED = Path(__file__).parent / "calibrations"
#: The file of :data:`SHIPPED` pinning each shipped value's file by its SHA-256.
MANIFEST = "manifest.json"
#: How this process's values were found: ``shipped``, ``cached``, ``computed``, or
#: ``rejected`` (a cached value outside its bounds, then computed).
SOURCES: Counter = Counter()
#: The file names of the values this process read or computed (what a shipment copies).
USED: set[str] = set()


def user_folder() -> Path:
    """The user's calibration cache."""
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "fdigym") / "calibrations"


@cache
def code_digest(modules: tuple[str, ...]) -> str:
    """SHA-256 of the package version and the source of every ``.py`` file in the packages
    holding ``modules`` (imported modules' names) and in the core: a value cached for other
    code is never read back. Each file counts under its package's name and its path inside
    that package, so the digest is the same however the packages lie on disk (a checkout's
    editable install maps them to sibling folders, a wheel nests them in the core's)."""
    packages = {"fdigym": _folder("fdigym")}
    for name in modules:
        package = _top_package(name)
        packages[package] = _folder(package)
    core = packages["fdigym"]
    # Where a subpackage nests in the core's folder (a wheel), its files are its own.
    nested = {core / p.rsplit(".", 1)[1] for p in SUBPACKAGES}
    nested |= {folder for package, folder in packages.items() if package != "fdigym"}
    digest = hashlib.sha256(__version__.encode())
    for package in sorted(packages):
        folder = packages[package]
        for path in sorted(folder.rglob("*.py")):
            inside = [f for f in nested if f != folder and path.is_relative_to(f)]
            if not inside:
                digest.update(f"{package}/{path.relative_to(folder).as_posix()}".encode())
                digest.update(path.read_bytes())
    return digest.hexdigest()


#: The core's subpackages: sibling folders of the core in a checkout, inside it in a wheel.
SUBPACKAGES = ("fdigym.envs", "fdigym.baselines", "fdigym.agents", "fdigym.benchmarks")


def _top_package(name: str) -> str:
    """The package whose code a module's cached values depend on: its fdigym subpackage,
    the core, or (a module of another distribution) its own package."""
    for package in SUBPACKAGES:
        if name == package or name.startswith(package + "."):
            return package
    if name == "fdigym" or name.startswith("fdigym."):
        return "fdigym"
    return sys.modules[name].__package__ or name


def _folder(package: str) -> Path:
    return Path(sys.modules[package].__file__).parent


def file_digest(path: str | Path) -> str:
    """SHA-256 of a file's bytes (a checkpoint's, for records made with its weights)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _plain(value: Any) -> Any:
    array = np.asarray(value, dtype=float)
    return float(array) if array.ndim == 0 else array.tolist()


def _check(digest: str, value: Any) -> str:
    return hashlib.sha256(f"{digest}:{json.dumps(value)}".encode()).hexdigest()


def _read(path: Path, digest: str) -> Any:
    try:
        stored = json.loads(path.read_text())
        if stored["key"] == digest and stored["check"] == _check(digest, stored["value"]):
            value = stored["value"]
            return float(value) if isinstance(value, (int, float)) else np.asarray(value, float)
    except (OSError, ValueError, KeyError, TypeError):
        pass
    return None


def _pinned(name: str) -> bool:
    """Whether the shipped file ``name`` is the one the shipped manifest pins."""
    try:
        pinned = json.loads((SHIPPED / MANIFEST).read_text())["sha256"].get(name)
        return pinned is not None and pinned == file_digest(SHIPPED / name)
    except (OSError, ValueError, KeyError, AttributeError):
        return False


def write_manifest() -> Path:
    """Pin every shipped value's file by its SHA-256 (run after shipping them)."""
    digests = {p.name: file_digest(p) for p in sorted(SHIPPED.glob("*.json")) if p.name != MANIFEST}
    (SHIPPED / MANIFEST).write_text(json.dumps({"sha256": digests}, indent=1) + "\n")
    return SHIPPED / MANIFEST


def plausible(value: Any, bounds: tuple[float, float]) -> bool:
    """Whether every number of ``value`` is finite and inside ``bounds`` (low, high)."""
    low, high = bounds
    numbers = np.atleast_1d(np.asarray(value, dtype=float))
    return bool(numbers.size) and all(math.isfinite(x) and low <= x <= high for x in numbers)


def write_json_atomic(path: Path, data: Any, compact: bool = False) -> None:
    """Write plain JSON data to ``path`` (folders made) through a temporary file, synced, and
    an atomic replace, readable by others: a reader sees the old file or the new one.
    ``compact``: no indentation or spaces (a large results file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            layout = {"separators": (",", ":")} if compact else {"indent": 1}
            json.dump(data, f, allow_nan=False, **layout)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes it 0600
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def disk_cached(
    key: object,
    compute: Callable[[], Any],
    bounds: tuple[float, float] = (-math.inf, math.inf),
) -> float | np.ndarray:
    """``compute()`` (a number or an array of numbers), read back from the pinned shipped
    calibrations or the user's cache when ``key`` (JSON: everything the value depends on) was
    stored before, a cached value only inside ``bounds`` (the range its statistic can take:
    module docstring); computed and stored in the user's cache otherwise."""
    text = json.dumps(key, sort_keys=True, separators=(",", ":"), default=_default)
    digest = hashlib.sha256(text.encode()).hexdigest()
    name = f"{digest}.json"
    USED.add(name)
    value = _read(SHIPPED / name, digest) if _pinned(name) else None
    if value is not None:
        SOURCES["shipped"] += 1
        return value
    value = _read(user_folder() / name, digest)
    if value is not None and plausible(value, bounds):
        SOURCES["cached"] += 1
        return value
    if value is not None:
        SOURCES["rejected"] += 1
        warnings.warn(
            f"{user_folder() / name}: cached calibration {shorten(repr(_plain(value)), 200)} is "
            f"not finite inside [{bounds[0]:g}, {bounds[1]:g}], the range of its statistic: "
            "recomputed",
            stacklevel=2,
        )
    value = _plain(compute())
    SOURCES["computed"] += 1
    try:
        record = {"key": digest, "value": value, "check": _check(digest, value)}
        write_json_atomic(user_folder() / name, record)
    except (OSError, ValueError):  # an unwritable cache, or a value JSON cannot hold
        pass
    return float(value) if isinstance(value, float) else np.asarray(value, float)


def _default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)
