"""The calibrations shipped with the package: the thresholds every built-in entry calibrates
for the configurations of the board's suites, and the causal references' levels, so that a
fresh installation runs the board without simulating their fault-free engines again.

``python -m fdigym.benchmarks.calibrations`` computes them (reading the user's cache and the
shipped folder where they hold the value for the current code) and writes exactly those into
:data:`fdigym.cache.SHIPPED`, removing what the current code no longer reads, and pins each
by its SHA-256 in the folder's manifest (:func:`fdigym.cache.write_manifest`). A shipped value
is read only under its key's digest, which covers the weights, the configuration, the
false-alarm specification and the code (:func:`fdigym.cache.code_digest`): after a change to
any of them the value is recomputed at run time, never served stale.
"""

from __future__ import annotations

import shutil
import sys
from collections.abc import Callable, Sequence
from functools import partial

from fdigym import cache
from fdigym.agents.pretrained import replicas
from fdigym.benchmarks.causal_limit import causal_thresholds
from fdigym.benchmarks.causal_set_limit import CAUSAL_SET_LIMITS, causal_set_thresholds
from fdigym.benchmarks.formats import MULTI_ENV_ID
from fdigym.benchmarks.registry import BUILTIN_ISOLATORS, SET_ISOLATORS, make_isolator
from fdigym.benchmarks.suites import BOARD_SUITES, MULTI_BOARD_SUITES, Suite, builtin_suite
from fdigym.benchmarks.workers import run_watched


def _calibrate(spec: str | None, suite: Suite, progress: Callable | None = None) -> dict:
    """One entry's calibrations for ``suite``'s configuration (``None``: the causal
    references', the multi-fault track's on its suites)."""
    if spec is None and suite.env_id == MULTI_ENV_ID:
        for name in CAUSAL_SET_LIMITS:
            causal_set_thresholds(suite, [name])
    elif spec is None:
        causal_thresholds(suite)
    else:
        make_isolator(spec, suite.task).reset(1)
    return {"status": "ok", "used": sorted(cache.USED)}


def ship(
    specs: Sequence[str] | None = None,
    suites: Sequence[str] = BOARD_SUITES,
    workers: int = 2,
    log: Callable[[str], None] = print,
) -> list[str]:
    """Compute the calibrations of ``specs`` and the references on ``suites``, and those of the
    multi-fault track's own entries and causal references on its suites, and ship them: the
    file names written into :data:`fdigym.cache.SHIPPED`. ``specs`` defaults to every
    built-in entry and every shipped replica (the board runs them all)."""
    if specs is None:
        specs = [*BUILTIN_ISOLATORS, *replicas()]
    jobs = [(spec, builtin_suite(name)) for name in suites for spec in (*specs, None)]
    jobs += [
        (spec, builtin_suite(name))
        for name in MULTI_BOARD_SUITES
        for spec in (*SET_ISOLATORS, None)
    ]
    used: set[str] = set()
    for k, entry in run_watched(
        [partial(_calibrate, spec, suite) for spec, suite in jobs], workers=workers
    ):
        spec, suite = jobs[k]
        what = spec or "the references"
        if entry["status"] != "ok":
            raise RuntimeError(f"{what} on {suite.name}: {entry['error']}")
        used |= set(entry["used"])
        log(f"{what} on {suite.name}: {len(entry['used'])} calibration(s)")
    cache.SHIPPED.mkdir(exist_ok=True)
    for name in sorted(used):
        source = cache.user_folder() / name
        if source.is_file():
            shutil.copyfile(source, cache.SHIPPED / name)
    for stale in cache.SHIPPED.glob("*.json"):
        if stale.name not in used and stale.name != cache.MANIFEST:
            stale.unlink()
    cache.write_manifest()
    return sorted(used)


if __name__ == "__main__":
    shipped = ship()
    print(f"{len(shipped)} calibrations in {cache.SHIPPED}", file=sys.stderr)
