"""Calibrated values on disk: a threshold computed once per machine, or shipped with the
package, keyed by everything it depends on (the code it runs included).

A value is stored as JSON under the SHA-256 of its key, with a checksum of key and value: a
file that does not parse, or whose checksum does not hold, is recomputed and rewritten. Reads
look in the user's cache (:data:`CACHE_ENV`, default ``~/.cache/fdigym``), then in the
calibrations shipped in the package (:data:`SHIPPED`, written by
``python -m fdigym.benchmarks.calibrations``); writes go to the user's cache only.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import tempfile
from collections import Counter
from collections.abc import Callable
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from fdigym._version import __version__

#: Environment variable naming the folder of cached calibrations (default ``~/.cache/fdigym``).
CACHE_ENV = "FDIGYM_CACHE"
#: The calibrations shipped with the package (read only).
SHIPPED = Path(__file__).parent / "calibrations"
#: How this process's values were found: ``shipped``, ``cached`` or ``computed``.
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
    code is never read back."""
    folders = {Path(__file__).parent} | {
        Path(sys.modules[name].__file__).parent for name in modules
    }
    digest = hashlib.sha256(__version__.encode())
    for folder in sorted(folders):
        for path in sorted(folder.rglob("*.py")):
            digest.update(str(path.relative_to(folder)).encode() + path.read_bytes())
    return digest.hexdigest()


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


def write_json_atomic(path: Path, data: Any) -> None:
    """Write plain JSON data to ``path`` (folders made) through a temporary file, synced, and
    an atomic replace, readable by others: a reader sees the old file or the new one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(data, f, indent=1, allow_nan=False)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes it 0600
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def disk_cached(key: object, compute: Callable[[], Any]) -> float | np.ndarray:
    """``compute()`` (a number or an array of numbers), read back from the user's cache or
    the shipped calibrations when ``key`` (JSON: everything the value depends on) was stored
    before; computed and stored in the user's cache otherwise."""
    text = json.dumps(key, sort_keys=True, separators=(",", ":"), default=_default)
    digest = hashlib.sha256(text.encode()).hexdigest()
    name = f"{digest}.json"
    USED.add(name)
    for folder, source in ((user_folder(), "cached"), (SHIPPED, "shipped")):
        value = _read(folder / name, digest)
        if value is not None:
            SOURCES[source] += 1
            return value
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
