"""numba's ``njit`` with the on-disk cache where one can be written (numba's own cache folder
beside the source, then the user's cache folder), compiled per process where none can."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from numba import njit


def compiled(fn: Callable | None = None, **options: Any) -> Any:
    """``numba.njit(cache=True, **options)``, falling back to ``cache=False`` when numba finds
    no writable cache location (a read-only install and home): slower imports, same code."""

    def decorate(f: Callable) -> Any:
        try:
            return njit(cache=True, **options)(f)
        except RuntimeError as err:  # numba: "cannot cache function ...: no locator available"
            if "no locator available" not in str(err):
                raise
            return njit(cache=False, **options)(f)

    return decorate if fn is None else decorate(fn)
