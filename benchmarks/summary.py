"""What the README and the docs' results page say of a board, generated from the folder a
bench wrote (its ``board.json`` and each suite's ``results.json``), so that they state what a
bench measured and nothing else: the ranked table (entry, family, scores per suite, cost) with
the limits and the training-seed table, each suite's metrics per entry, and the entries' cards.

``python -m fdigym.benchmarks.summary runs/bench README.md docs/results.md`` rewrites the
README's block between ``<!-- board:start -->`` and ``<!-- board:end -->`` and the page from a
bench's folder; ``shipped`` in place of the folder, from the results shipped with fdigym.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

from fdigym.benchmarks.board import BOARD_HEADS, CURVES_CAPTION, false_alarm_cell, write_board
from fdigym.benchmarks.cells import markdown_row
from fdigym.benchmarks.records import verified
from fdigym.benchmarks.report import fmt
from fdigym.benchmarks.shipped import shipped_results
from fdigym.benchmarks.suites import BOARD_SUITES, builtin_suite

START, END = "<!-- board:start -->", "<!-- board:end -->"
#: The board's figure of the RL agents' training curves (from their model cards).
CURVES = "learning_curves.png"


def _interval(value: list[float] | None) -> str:
    return "" if value is None else f"{fmt(value[0])}-{fmt(value[1])}"


def _seed_cell(found: dict) -> str:
    interval = ""
    if found["ci95"]:
        interval = f", t [{_interval(found['ci95'])}]" + (" cut" if found["cut"] else "")
    return f"{fmt(found['mean'])} ({fmt(found['min'])}-{fmt(found['max'])}{interval})"


#: Rows of the board the README shows (the whole board is on docs/results.md).
README_ROWS = 5


def board_markdown(board: dict, top: int | None = None) -> str:
    """The board and training-seed tables of ``board`` (a ``board.json``) in Markdown; with
    ``top``, only its first ``top`` rows and the limits (no seed table)."""
    suites = list(board["suites"])
    lines = [
        markdown_row([*BOARD_HEADS, *suites, "false alarms / fault-free", "us / engine-step"]),
        "|---|---|---|---|---|---|" + "---|" * len(suites) + "---|---|",
    ]
    for row in board["rows"][:top]:
        scores = [
            fmt(row["scores"][s]) if row["scores"][s] is not None else "failed" for s in suites
        ]
        cells = [row["rank"], fmt(row["group"]), row.get("name", row["isolator"])]
        cells += [row.get("about", {}).get("family", ""), fmt(row["worst"])]
        cells += [_interval(row["worst_ci95"]), *scores, false_alarm_cell(row["false_alarms"])]
        cells.append(fmt(row.get("us_per_engine_step"), 1))
        lines.append(markdown_row(cells))
    for name, scores in board["limits"].items():
        values = [fmt(scores[s]) for s in suites]
        cells = ["reference", "", f"{name} (not ranked)", "", fmt(min(scores.values())), ""]
        lines.append(markdown_row([*cells, *values, "", ""]))
    seeds = board.get("training_seeds") or []
    if seeds and top is None:
        lines += [
            "",
            "Training seeds (never ranked): the mean score over the seeds and its range "
            "(min-max); a Student-t interval only with five seeds or more.",
            "",
            markdown_row(["entry", "seeds", "worst score", *suites]),
            "|---|---|---|" + "---|" * len(suites),
        ]
        for row in seeds:
            cells = [row["isolator"], ", ".join(map(str, row["seeds"])), _seed_cell(row["worst"])]
            lines.append(markdown_row([*cells, *(_seed_cell(row["suites"][s]) for s in suites)]))
    return "\n".join(lines) + "\n"


def rewrite(readme: str, board: dict) -> str:
    """``readme`` with its board block replaced by :func:`board_markdown` of ``board``'s top
    :data:`README_ROWS` rows; ``ValueError`` without the markers."""
    head, start, rest = readme.partition(START)
    _, end, tail = rest.partition(END)
    if not start or not end:
        raise ValueError(f"the README lacks the markers {START} ... {END}")
    return f"{head}{START}\n{board_markdown(board, README_ROWS)}{END}{tail}"


def _rate(metrics: dict, key: str) -> str:
    found = metrics.get("intervals", {}).get(key)
    if found is None or found["of"] == 0:
        return ""
    return f"{found['count']}/{found['of']} [{_interval(found['ci95'])}]"


def _suite_table(results: dict) -> list[str]:
    """One suite's entries (replicas aside) and limits, by score: the metrics a reader
    compares besides the score."""
    lines = [
        "| entry | score | balanced accuracy | isolation accuracy | false alarms "
        "(fault-free episodes) [95 % CI] | median delay (s) | p95 delay (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    entries = [
        (spec, e)
        for spec, e in {**results["isolators"], **results.get("bounds", {})}.items()
        if "@seed" not in spec and e.get("status") in ("ok", "bound")
    ]
    entries.sort(key=lambda item: -(item[1]["metrics"]["score"] or 0.0))
    for spec, entry in entries:
        m = entry["metrics"]
        name = f"{spec} (not ranked)" if entry["status"] == "bound" else spec
        lines.append(
            f"| {name} | {fmt(m['score'])} | {fmt(m['balanced_accuracy'])} | "
            f"{fmt(m.get('isolation_accuracy'))} | {_rate(m, 'false_alarm_rate')} | "
            f"{fmt(m.get('median_delay_s'), 2)} | {fmt(m.get('p95_delay_s'), 2)} |"
        )
    return lines


def _cards_table(board: dict) -> list[str]:
    lines = [
        "| entry | family | parameters | training episodes | training seconds | code |",
        "|---|---|---|---|---|---|",
    ]
    for row in board["rows"]:
        about = row.get("about", {})
        lines.append(
            f"| {row.get('name', row['isolator'])} | {about.get('family', '')} | "
            f"{fmt(about.get('parameters'))} | {fmt(about.get('training_episodes'))} | "
            f"{fmt(about.get('training_seconds'), 0)} | `{about.get('code', '')}` |"
        )
    return lines


def results_page(folder: str | Path) -> str:
    """The docs' results page of the board in ``folder`` (a bench's output folder)."""
    folder = Path(folder)
    board = json.loads((folder / "board.json").read_text())
    lines = [
        "# Results",
        "",
        "The board of the shipped results: the entries' records on the board's suites that "
        "ship with fdigym, the records `make bench` reproduces. This page is generated by "
        "`python -m fdigym.benchmarks.summary` from the bench's `board.json` and each suite's "
        "`results.json`; [Reading the board](board.md) says what each column means.",
        "",
        f"{board['rule']}",
        "",
        board_markdown(board).rstrip("\n"),
    ]
    for suite, about in board["suites"].items():
        results = json.loads((folder / about["page"] / "results.json").read_text())
        lines += [
            "",
            f"## {suite}",
            "",
            f"{results['suite']['episodes']} episodes, deadline {about['deadline_s']:g} s; "
            "the false-alarm interval is Wilson's.",
            "",
            *_suite_table(results),
        ]
    lines += ["", "## The entries", "", *_cards_table(board)]
    if (folder / CURVES).is_file():
        lines += [
            "",
            "## RL learning curves",
            "",
            CURVES_CAPTION,
            "",
            f"![learning curves]({CURVES})",
        ]
    return "\n".join(lines) + "\n"


def write_shipped_board(folder: str | Path) -> Path:
    """The board of the results shipped with this version (the board ``make bench``
    reproduces) written into ``folder`` as a bench writes it: ``board.json`` and each suite's
    ``results.json``."""
    folder = Path(folder)
    suites = [builtin_suite(name) for name in BOARD_SUITES]
    per_suite = {s.name: shipped_results(s) for s in suites}
    missing = [name for name, found in per_suite.items() if not found]
    if missing:
        raise ValueError(f"no results of this version are shipped for {missing}")
    for s in suites:  # scores from records, always
        found = per_suite[s.name]
        found["isolators"] = {k: verified(s, e, "shipped") for k, e in found["isolators"].items()}
    pages = {s.name: s.name.replace("/", "-") for s in suites}
    for s in suites:
        (folder / pages[s.name]).mkdir(parents=True, exist_ok=True)
        (folder / pages[s.name] / "results.json").write_text(json.dumps(per_suite[s.name]))
    write_board(per_suite, folder, pages, {s.name: s.episodes for s in suites})
    return folder


if __name__ == "__main__":
    # python -m fdigym.benchmarks.summary FOLDER README.md docs/results.md, where FOLDER is a
    # bench's output or "shipped" (the shipped results' board, written to runs/shipped-board)
    given, readme_file, page_file = sys.argv[1], Path(sys.argv[2]), Path(sys.argv[3])
    folder = write_shipped_board("runs/shipped-board") if given == "shipped" else Path(given)
    board = json.loads((folder / "board.json").read_text())
    readme_file.write_text(rewrite(readme_file.read_text(), board))
    page_file.write_text(results_page(folder))
    if (folder / CURVES).is_file():
        shutil.copyfile(folder / CURVES, page_file.parent / CURVES)
    print(f"{readme_file}: board block, {page_file}: results page, from {folder}")
