"""OpenBLAS's kernels, pinned where they can be: OpenBLAS picks them by CPU (or by an
inherited ``OPENBLAS_CORETYPE``), the innovation filters' designs (Riccati solutions through
LAPACK) follow them in their last bits, and in the noise-free suites declarations follow
those bits (on ``multi/paper``, ``glr-sets`` and ``mlp-glr-sets`` each declare differently on
2 of 21 episodes under OpenBLAS's Haswell kernels than under its SkylakeX ones, with which
the shipped results were made). Where the CPU runs AVX-512 (Intel since Skylake-X, AMD since
Zen 4), every process that imports ``fdigym`` before NumPy takes SkylakeX's, so that records
reproduce across such machines of either vendor; ``FDIGYM_OPENBLAS_CORETYPE`` names another
kernel type, or ``auto`` to leave OpenBLAS its own choice."""

from __future__ import annotations

import os
import sys
from pathlib import Path

#: The kernel type the shipped results were made with, and the CPU flags it needs.
SHIPPED_CORETYPE = "SkylakeX"
SKYLAKEX_FLAGS = frozenset({"avx512f", "avx512cd", "avx512bw", "avx512dq", "avx512vl"})
#: The user's choice of kernel type (``auto``: OpenBLAS's).
CHOICE = "FDIGYM_OPENBLAS_CORETYPE"


def pin_openblas_kernels(cpuinfo: Path = Path("/proc/cpuinfo")) -> str | None:
    """Set ``OPENBLAS_CORETYPE`` before NumPy loads OpenBLAS (which reads it then): to
    ``FDIGYM_OPENBLAS_CORETYPE`` where set, else to :data:`SHIPPED_CORETYPE` where the CPU
    has :data:`SKYLAKEX_FLAGS`. Returns the kernel type set, or None (NumPy already loaded,
    ``auto``, or a CPU without them)."""
    choice = os.environ.get(CHOICE, "")
    if "numpy" in sys.modules or choice == "auto":
        return None
    if not choice:
        try:
            lines = cpuinfo.read_text().splitlines()
        except OSError:
            return None
        flags = next(
            (set(ln.split(":", 1)[1].split()) for ln in lines if ln.startswith("flags")), set()
        )
        if not SKYLAKEX_FLAGS <= flags:
            return None
        choice = SHIPPED_CORETYPE
    os.environ["OPENBLAS_CORETYPE"] = choice
    return choice
