"""Seed splits of the benchmark's suites: disjoint ranges, so that training never sees the
episodes a learned isolator is scored on."""

from __future__ import annotations

#: Seed ranges ``[start, stop)`` of the seeded suites; datasets may only use ``standard/train``.
SEED_RANGES: dict[str, tuple[int, int]] = {
    "standard/train": (1_000_000, 2_000_000),
    "standard/test": (2_000_000, 3_000_000),
    "shift": (3_000_000, 4_000_000),
    "nominal": (4_000_000, 5_000_000),
    # Development suites: the board's generators on seeds of their own, for design choices
    # (thresholds, margins, which variant ships), so the board's suites only ever report.
    "standard/dev": (5_000_000, 6_000_000),
    "shift/dev": (6_000_000, 7_000_000),
    # The multi-fault track's suites.
    "multi/train": (7_000_000, 8_000_000),
    "multi/test": (8_000_000, 9_000_000),
    "multi/dev": (9_000_000, 10_000_000),
    "multi/shift": (10_000_000, 11_000_000),
}
#: The seed ranges training may draw from; every other range is held out.
TRAINING_RANGES = ("standard/train", "multi/train")


def check_seed_allowed(seed: int, purpose: str = "dataset generation") -> None:
    """Refuse every seed outside ``standard/train``, naming the held-out suite it belongs to."""
    for name in sorted(set(SEED_RANGES) - set(TRAINING_RANGES)):
        low, high = SEED_RANGES[name]
        if low <= seed < high:
            raise ValueError(
                f"seed {seed} belongs to the held-out suite {name!r} "
                f"[{low}, {high}); {purpose} may use only standard/train seeds "
                f"{list(SEED_RANGES['standard/train'])}"
            )
    low, high = SEED_RANGES["standard/train"]
    if not low <= seed < high:
        raise ValueError(
            f"seed {seed} is outside standard/train [{low}, {high}); {purpose} "
            "may use only standard/train seeds"
        )
