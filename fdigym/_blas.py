"""OpenBLAS's kernels, left as the environment has them. OpenBLAS picks them by CPU, or by an
inherited ``OPENBLAS_CORETYPE`` (a machine sets it on purpose: older OpenBLAS builds compute
wrong results or crash with some kernels on some processors), so fdigym never changes it on
its own. The innovation filters' designs (Riccati solutions through LAPACK) follow the kernel
in their last bits, and in the noise-free suites a near-tie declaration may follow those
bits: there a shipped record can differ from this machine's, and the verification sample
recomputes the entry (:mod:`fdigym.benchmarks.shipped`). Every results file records the
kernel that ran (:func:`blas_kernels`).

A user who wants another kernel for the whole process sets ``FDIGYM_OPENBLAS_CORETYPE`` (one
of OpenBLAS's x86-64 kernel names, :data:`CORETYPES`): importing ``fdigym`` before NumPy then
sets ``OPENBLAS_CORETYPE`` to it; a name OpenBLAS does not know is an error."""

from __future__ import annotations

import os
import sys

#: The user's choice of kernel type for this process (unset: the environment's own).
CHOICE = "FDIGYM_OPENBLAS_CORETYPE"
#: OpenBLAS's x86-64 kernel names (``driver/others/dynamic.c``), as it accepts them.
CORETYPES = (
    "Katmai",
    "Coppermine",
    "Northwood",
    "Prescott",
    "Banias",
    "Atom",
    "Core2",
    "Penryn",
    "Dunnington",
    "Nehalem",
    "Athlon",
    "Opteron",
    "Opteron_SSE3",
    "Barcelona",
    "Nano",
    "Sandybridge",
    "Bobcat",
    "Bulldozer",
    "Piledriver",
    "Haswell",
    "Steamroller",
    "Excavator",
    "Zen",
    "SkylakeX",
    "Cooperlake",
    "SapphireRapids",
)


def chosen_coretype(environ: os._Environ | dict = os.environ) -> str | None:
    """The kernel type the user asked for through :data:`CHOICE` (None: none asked), in
    OpenBLAS's spelling; ``ValueError`` naming the value and the kernel names otherwise."""
    choice = environ.get(CHOICE, "")
    if not choice:
        return None
    known = {name.lower(): name for name in CORETYPES}
    if choice.lower() not in known:
        raise ValueError(
            f"{CHOICE}={choice[:100]!r} is not one of OpenBLAS's kernel names: "
            f"{', '.join(CORETYPES)}"
        )
    return known[choice.lower()]


def apply_coretype_choice() -> str | None:
    """Set ``OPENBLAS_CORETYPE`` to the user's :func:`chosen_coretype` before NumPy loads
    OpenBLAS (which reads it then). Returns the kernel type set, or None (none asked, or NumPy
    already loaded: too late, and said so)."""
    choice = chosen_coretype()
    if choice is None:
        return None
    if "numpy" in sys.modules:
        import warnings

        warnings.warn(
            f"{CHOICE}={choice} not applied: NumPy was imported before fdigym, and OpenBLAS "
            "chose its kernels then",
            stacklevel=2,
        )
        return None
    os.environ["OPENBLAS_CORETYPE"] = choice
    return choice


def blas_kernels() -> list[dict]:
    """The BLAS libraries this process loaded, with the kernel each runs (threadpoolctl's
    ``internal_api``, ``version`` and ``architecture``), and the inherited
    ``OPENBLAS_CORETYPE``: what a results file records of its numerics."""
    from threadpoolctl import threadpool_info

    found = [
        {k: info.get(k) for k in ("internal_api", "version", "architecture")}
        for info in threadpool_info()
        if info.get("user_api") == "blas"
    ]
    return [*found, {"OPENBLAS_CORETYPE": os.environ.get("OPENBLAS_CORETYPE")}]
