"""The board's results shipped with the package: every built-in entry's per-episode records and
the limits on each board suite, for this fdigym version, so that ``fdigym bench --isolator
mine`` runs only the new entry and ranks it among them.

Shipped records are trusted only as far as they are checked. Every shipped file is pinned by
its SHA-256 in :data:`MANIFEST` (written with them): a file whose bytes differ (an edited
installation) is refused by name and its entries computed. They are read for a suite of the
same digest and an fdigym of the same version, a limit only while its checksum holds, and an
entry only after a sample of its episodes (:func:`verification_sample`: 1 %, at least
:data:`MIN_SAMPLE`, drawn from :data:`SAMPLE_SEED`, the entry and the suite) is run again here
and gives the same records: what the manifest cannot see, this machine's numerics. An entry
that differs is recomputed. Whatever is read, its metrics are recomputed from its records
before it is shown (:func:`fdigym.benchmarks.records.verified`).

The records of the learned entries' training-seed replicas (``mlp-glr@seed1``) ship too (the
manifest pins them with their suite's file): a board that computes an entry reads its
replicas' records (:func:`recorded_replicas`) where the replica's checkpoint is the one they
were made with, for the spread over training seeds, instead of running every seed again. ``python -m
fdigym.benchmarks.shipped runs/bench`` ships a board's results (run with ``--recompute-all``
on this version, which computes the replicas too).
"""

from __future__ import annotations

import gzip
import hashlib
import json
import math
import sys
from collections.abc import Callable, Sequence
from functools import cache
from pathlib import Path

import numpy as np

from fdigym import __version__
from fdigym.benchmarks.registry import BUILTIN_ISOLATORS
from fdigym.benchmarks.seeds import replica_of
from fdigym.benchmarks.storage import jsonable, load_results
from fdigym.benchmarks.suites import BOARD_SUITES, Suite
from fdigym.cache import file_digest

#: The shipped results, one gzipped results file per board suite.
FOLDER = Path(__file__).parent / "shipped"
#: Fraction of a shipped entry's episodes run again before its records are read.
SAMPLE_FRACTION = 0.01
#: Fewest episodes run again (the whole suite when smaller): a learned entry's logits are
#: exact only in batches of 32 rows or more, so a smaller sample could differ in rounding.
MIN_SAMPLE = 32
#: The seed of the verification samples (with the entry's and the suite's names).
SAMPLE_SEED = 47
#: The file in :data:`FOLDER` pinning every shipped file by its SHA-256 (:func:`write_manifest`).
MANIFEST = "manifest.json"


def _path(suite_name: str) -> Path:
    return FOLDER / f"{suite_name.replace('/', '-')}.json.gz"


def write_manifest() -> Path:
    """Pin every shipped file by its SHA-256 (run after shipping any of them)."""
    digests = {p.name: file_digest(p) for p in sorted(FOLDER.glob("*.json.gz"))}
    (FOLDER / MANIFEST).write_text(json.dumps({"sha256": digests}, indent=1) + "\n")
    return FOLDER / MANIFEST


def read_shipped(path: Path, log: Callable[[str], None] = print) -> dict | None:
    """The JSON document of the shipped file ``path``, or None when it is absent, unreadable
    or not the file the manifest pins (said through ``log``, naming it and both digests)."""
    if not path.is_file():
        return None
    body = path.read_bytes()
    try:
        pinned = json.loads((path.parent / MANIFEST).read_text())["sha256"].get(path.name)
    except (OSError, ValueError, KeyError, AttributeError):
        pinned = None
    found = hashlib.sha256(body).hexdigest()
    if pinned != found:
        log(
            f"shipped file {path} is not the one fdigym {__version__} ships (sha256 {found}, "
            f"its manifest {path.parent / MANIFEST} pins {pinned}): not read"
        )
        return None
    try:
        return json.loads(gzip.decompress(body))
    except (OSError, ValueError, EOFError):
        return None


def shipped_results(suite: Suite, log: Callable[[str], None] = print) -> dict | None:
    """The shipped results of ``suite`` (built-in entries and limits), or None when none
    were shipped for it, for its digest or for this fdigym version, or the file is not the
    one the manifest pins."""
    results = read_shipped(_path(suite.name), log)
    if results is None:
        return None
    if results.get("fdigym_version") != __version__:
        return None
    if results.get("suite", {}).get("digest") != suite.digest:
        return None
    return results


#: A checkpoint's digest, read once per run (every suite's records are checked against it).
_installed_digest = cache(file_digest)


def recorded_replicas(results: dict, specs: Sequence[str]) -> dict[str, dict]:
    """The shipped entries of the training-seed replicas (``mlp-glr@seed1``) of the entries
    ``specs`` computes, not computed themselves, whose checkpoint is installed with the
    digest they were recorded with (their card's path: the installed one)."""
    from fdigym.agents.pretrained import REPLICA_FOLDER, replicas

    found = {}
    for spec, (name, seed) in replicas().items():
        entry = results["isolators"].get(spec, {})
        if name not in specs or spec in specs or entry.get("status") != "ok":
            continue
        checkpoint = REPLICA_FOLDER / f"{name}-seed{seed}.pt"
        if (entry.get("about") or {}).get("weights") == _installed_digest(checkpoint):
            card = checkpoint.with_suffix(".md")
            about = {**entry["about"], "card": str(card) if card.is_file() else None}
            found[spec] = {**entry, "about": about}
    return found


def verification_sample(n_episodes: int, suite_name: str, spec: str) -> list[int]:
    """The episodes of shipped entry ``spec`` on suite ``suite_name`` run again: a random
    :data:`SAMPLE_FRACTION` of them, at least :data:`MIN_SAMPLE` (all of a smaller suite), in
    suite order, drawn from :data:`SAMPLE_SEED` and both names (the same sample every run)."""
    size = min(n_episodes, max(MIN_SAMPLE, math.ceil(SAMPLE_FRACTION * n_episodes)))
    words = hashlib.sha256(f"{suite_name}\n{spec}".encode()).digest()
    rng = np.random.default_rng([SAMPLE_SEED, *np.frombuffer(words, dtype=np.uint32)])
    return sorted(int(k) for k in rng.choice(n_episodes, size=size, replace=False))


def verification_statement(n_episodes: int, sample: Sequence[int]) -> dict:
    """What a verification sample is: its seed, size, the suite's episodes and the
    probability that it holds one given episode (catches one changed episode)."""
    return {
        "seed": SAMPLE_SEED,
        "sample": len(sample),
        "episodes": n_episodes,
        "catches_one_changed_episode": len(sample) / max(n_episodes, 1),
    }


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
            if (spec in BUILTIN_ISOLATORS or replica_of(spec)) and entry["status"] == "ok"
        }
        missing = sorted(set(BUILTIN_ISOLATORS) - set(entries))
        if missing:
            raise ValueError(f"{board}: suite {name!r} lacks built-in entries {missing}")
        shipped = {**results, "isolators": entries}
        text = json.dumps(jsonable(shipped), separators=(",", ":"), allow_nan=False)
        _path(name).write_bytes(gzip.compress(text.encode(), mtime=0))
        written.append(_path(name))
    written.append(write_manifest())
    return written


if __name__ == "__main__":
    for path in ship(sys.argv[1] if len(sys.argv) > 1 else "runs/bench"):
        print(path)
