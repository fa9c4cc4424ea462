"""numba's ``njit`` with the on-disk cache where one can be written (numba's own cache folder
beside the source, then the user's cache folder), compiled per process where none can."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from numba import njit


def compiled(fn: Callable | None = None, *, allocates: bool = False, **options: Any) -> Any:
    """``numba.njit(cache=True, error_model="numpy", **options)`` for the engine's per-row code.

    Functions that allocate no arrays (``allocates=False``, the kernel's hot path) are compiled
    without numba's reference-counting runtime (``_nrt=False``): with it, every helper that
    takes an array inside the loop over rows paid an atomic incref/decref pair per row that
    numba's pruning could not remove across branches (measured: 260 against 109 ns per
    engine-step at 4096 rows). ``error_model="numpy"`` drops the division-by-zero checks (a
    division by zero gives inf, as in NumPy). ``fastmath={"contract"}`` lets LLVM fuse
    multiply-adds (FMA) and nothing else: the same compiled code serves every row, so an
    engine's results do not depend on its batch, but may differ from NumPy in the last bit
    (about 5 % faster at 4096 rows). Falls back to ``cache=False`` when numba finds no
    writable cache location (a read-only install and home): slower imports, same code.
    """
    options = {"error_model": "numpy", "fastmath": {"contract"}, **options}
    if not allocates:
        options["_nrt"] = False

    def decorate(f: Callable) -> Any:
        try:
            return njit(cache=True, **options)(f)
        except RuntimeError as err:  # numba: "cannot cache function ...: no locator available"
            if "no locator available" not in str(err):
                raise
            return njit(cache=False, **options)(f)

    return decorate if fn is None else decorate(fn)
