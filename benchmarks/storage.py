"""Results on disk: JSON written atomically and readable by others, the report folder checked
before any work, results files loaded through their typed model, and a lock on the folder so
that two runs never write one folder."""

from __future__ import annotations

import fcntl
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from fdigym import cache
from fdigym.benchmarks.formats import ResultsFile, validate
from fdigym.checks import parse_json


def jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return None if not np.isfinite(value) else float(value)
    if isinstance(value, np.integer):
        return int(value)
    return value


def write_json_atomic(path: Path, data: dict) -> None:
    """Write ``data`` (numbers made JSON's: non-finite ones as null) to ``path`` atomically
    and compactly (:func:`fdigym.cache.write_json_atomic`): a 45 000-episode suite's results
    stay a few MB and load in seconds (``python -m fdigym.benchmarks.results_scale``)."""
    cache.write_json_atomic(path, jsonable(data), compact=True)


def check_writable(out_dir: str | Path) -> Path:
    """``out_dir`` resolved and created, or ``ValueError`` naming it when it cannot be
    written (checked before any work, so that no run is lost at the end)."""
    out = Path(out_dir).resolve()
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=out, prefix=".write-check.")
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        reason = err.strerror or type(err).__name__
        raise ValueError(f"--out {str(out_dir)!r} is not a writable folder ({reason})") from None
    return out


def checkpoint_path(path: str | Path) -> Path:
    """A checkpoint file to write, checked before any training (so that no trained model is
    lost at the end): not a folder, in a writable folder."""
    file = Path(path)
    if file.is_dir():
        raise ValueError(
            f"--out {str(path)!r} is a folder: give the checkpoint's file, such as "
            f"{str(file / 'model.pt')!r}"
        )
    check_writable(file.parent)
    return file


def load_results(path: Path) -> dict | None:
    """Previous results at ``path``, or None if absent; a corrupt or foreign file raises."""
    if not path.exists():
        return None
    try:
        data = parse_json(path.read_text(), str(path))
    except (OSError, UnicodeDecodeError, ValueError) as err:
        reason = err.strerror if isinstance(err, OSError) and err.strerror else err
        raise ValueError(
            f"{path}: not a results file ({reason}); remove it or use --force"
        ) from None
    try:
        validate(ResultsFile, data, str(path))
    except ValueError as err:
        raise ValueError(f"{err}; remove it or use --force") from None
    return data


@contextmanager
def locked(out_dir: Path):
    """Hold ``out_dir/.lock`` for the block; a second run on the same folder is refused
    (``ValueError``) instead of silently losing one run's results."""
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        handle = open(out_dir / ".lock", "w")  # noqa: SIM115 (held for the block)
    except OSError as err:
        raise ValueError(
            f"{out_dir / '.lock'} cannot be opened as the folder's lock file "
            f"({err.strerror or type(err).__name__}); remove it or use another --out"
        ) from None
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.close()
        raise ValueError(
            f"{out_dir} is in use by another fdigym bench run; wait for it or use another --out"
        ) from None
    try:
        yield
    finally:
        fcntl.flock(handle, fcntl.LOCK_UN)
        handle.close()
