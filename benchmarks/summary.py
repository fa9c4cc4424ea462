"""The README's board, generated from a ``board.json``: the ranked table (entry, family,
scores per suite, cost) with the limits, and the training-seed table, written between marker
comments so that the README states what a bench wrote and nothing else.

``python -m fdigym.benchmarks.summary runs/bench/board.json README.md`` rewrites the block
between ``<!-- board:start -->`` and ``<!-- board:end -->``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from fdigym.benchmarks.report import fmt

START, END = "<!-- board:start -->", "<!-- board:end -->"


def _interval(value: list[float] | None) -> str:
    return "" if value is None else f"{fmt(value[0])}-{fmt(value[1])}"


def _seed_cell(found: dict) -> str:
    interval = f" [{_interval(found['ci95'])}]" if found["ci95"] else ""
    return f"{fmt(found['mean'])}{interval}"


def board_markdown(board: dict) -> str:
    """The board and training-seed tables of ``board`` (a ``board.json``) in Markdown."""
    suites = list(board["suites"])
    lines = [
        "| rank | group | entry | family | worst score | 95 % CI | "
        + " | ".join(suites)
        + " | us / engine-step |",
        "|---|---|---|---|---|---|" + "---|" * len(suites) + "---|",
    ]
    for row in board["rows"]:
        scores = [
            fmt(row["scores"][s]) if row["scores"][s] is not None else "failed" for s in suites
        ]
        name = row.get("name", row["isolator"])
        lines.append(
            f"| {row['rank']} | {fmt(row['group'])} | {name} | "
            f"{row.get('about', {}).get('family', '')} | {fmt(row['worst'])} | "
            f"{_interval(row['worst_ci95'])} | "
            + " | ".join(scores)
            + f" | {fmt(row.get('us_per_engine_step'), 1)} |"
        )
    for name, scores in board["limits"].items():
        values = [fmt(scores[s]) for s in suites]
        lines.append(
            f"| limit | | {name} (not ranked) | | {fmt(min(scores.values()))} | | "
            + " | ".join(values)
            + " | |"
        )
    seeds = board.get("training_seeds") or []
    if seeds:
        lines += [
            "",
            "Training seeds: the mean score over the seeds with its 95 % Student-t interval.",
            "",
            "| entry | seeds | worst score | " + " | ".join(suites) + " |",
            "|---|---|---|" + "---|" * len(suites),
        ]
        for row in seeds:
            cells = [_seed_cell(row["suites"][s]) for s in suites]
            lines.append(
                f"| {row['isolator']} | {', '.join(map(str, row['seeds']))} | "
                f"{_seed_cell(row['worst'])} | " + " | ".join(cells) + " |"
            )
    return "\n".join(lines) + "\n"


def rewrite(readme: str, board: dict) -> str:
    """``readme`` with its board block replaced by :func:`board_markdown` of ``board``;
    ``ValueError`` without the markers."""
    head, start, rest = readme.partition(START)
    _, end, tail = rest.partition(END)
    if not start or not end:
        raise ValueError(f"the README lacks the markers {START} ... {END}")
    return f"{head}{START}\n{board_markdown(board)}{END}{tail}"


if __name__ == "__main__":
    board_file, readme_file = (Path(a) for a in sys.argv[1:3])
    readme_file.write_text(rewrite(readme_file.read_text(), json.loads(board_file.read_text())))
    print(f"{readme_file}: board block from {board_file}")
