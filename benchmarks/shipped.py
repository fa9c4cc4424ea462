"""The board's results shipped with the package: every built-in entry's per-episode records and
the limits on each board suite, for this fdigym version, so that ``fdigym bench --isolator
mine`` runs only the new entry and ranks it among them.

Shipped records are trusted only as far as they are checked: they are read for a suite of the
same digest and an fdigym of the same version, a limit only while its checksum holds, and an
entry only after a random sample of its episodes (:func:`verification_sample`: 1 %, at least
:data:`MIN_SAMPLE`) is run again here and gives the same records; an entry that differs is
recomputed. ``python -m fdigym.benchmarks.shipped runs/bench`` ships a board's results (run
with ``--recompute-all`` on this version).
"""

from __future__ import annotations

import gzip
import json
import math
import sys
from pathlib import Path

import numpy as np

from fdigym import __version__
from fdigym.benchmarks.registry import BUILTIN_ISOLATORS
from fdigym.benchmarks.storage import jsonable, load_results
from fdigym.benchmarks.suites import BOARD_SUITES, Suite

#: The shipped results, one gzipped results file per board suite.
FOLDER = Path(__file__).parent / "shipped"
#: Fraction of a shipped entry's episodes run again before its records are read.
SAMPLE_FRACTION = 0.01
#: Fewest episodes run again (the whole suite when smaller): a learned entry's logits are
#: exact only in batches of 32 rows or more, so a smaller sample could differ in rounding.
MIN_SAMPLE = 32


def _path(suite_name: str) -> Path:
    return FOLDER / f"{suite_name.replace('/', '-')}.json.gz"


def shipped_results(suite: Suite) -> dict | None:
    """The shipped results of ``suite`` (built-in entries and limits), or None when none
    were shipped for it, for its digest or for this fdigym version."""
    path = _path(suite.name)
    if not path.is_file():
        return None
    try:
        results = json.loads(gzip.decompress(path.read_bytes()))
    except (OSError, ValueError, EOFError):
        return None
    if results.get("fdigym_version") != __version__:
        return None
    if results.get("suite", {}).get("digest") != suite.digest:
        return None
    return results


def verification_sample(n_episodes: int, rng: np.random.Generator) -> list[int]:
    """The episodes of a shipped entry run again: a random :data:`SAMPLE_FRACTION` of them,
    at least :data:`MIN_SAMPLE` (all of a smaller suite), in suite order."""
    size = min(n_episodes, max(MIN_SAMPLE, math.ceil(SAMPLE_FRACTION * n_episodes)))
    return sorted(int(k) for k in rng.choice(n_episodes, size=size, replace=False))


def ship(board: str | Path) -> list[Path]:
    """Ship the built-in entries and limits of the board at ``board`` (a ``fdigym bench``
    folder of this version): the files written."""
    written = []
    FOLDER.mkdir(exist_ok=True)
    for name in BOARD_SUITES:
        results = load_results(Path(board) / name.replace("/", "-") / "results.json")
        if results is None or results["fdigym_version"] != __version__:
            raise ValueError(f"{board}: no results of suite {name!r} for fdigym {__version__}")
        entries = {
            spec: entry
            for spec, entry in results["isolators"].items()
            if spec in BUILTIN_ISOLATORS and entry["status"] == "ok"
        }
        missing = sorted(set(BUILTIN_ISOLATORS) - set(entries))
        if missing:
            raise ValueError(f"{board}: suite {name!r} lacks built-in entries {missing}")
        shipped = {**results, "isolators": entries}
        text = json.dumps(jsonable(shipped), separators=(",", ":"), allow_nan=False)
        _path(name).write_bytes(gzip.compress(text.encode(), mtime=0))
        written.append(_path(name))
    return written


if __name__ == "__main__":
    for path in ship(sys.argv[1] if len(sys.argv) > 1 else "runs/bench"):
        print(path)
