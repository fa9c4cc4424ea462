"""The multi-fault track's report: its page (``multi.md`` and the self-contained
``multi.html``), its figures (exact-set accuracy against the deadline, exact-set accuracy by
kind of pair, delays of a pair's first and second declarations) and its section of
``board.json`` (``tracks.multi``; the single-fault board's sections stay as they are).

``python -m fdigym.benchmarks.multi_report RUN`` ships a track run's results (``RUN`` is the
``--out`` of ``fdigym bench --track multi``) with the package, and writes the track's board
and figures into the docs' page from them (a test rebuilds that page from the shipped
results)."""

from __future__ import annotations

import gzip
import json
import shutil
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from fdigym.benchmarks.causal_set_limit import CAUSAL_SET_LIMIT, CAUSAL_SET_PROFILE
from fdigym.benchmarks.cells import html_text, markdown_row, markdown_text, plain
from fdigym.benchmarks.html_page import cell, page, sortable_table, svg_figure
from fdigym.benchmarks.plots import curve_axes, entry_styles, new_figure, render
from fdigym.benchmarks.report import TIE_ODDS
from fdigym.benchmarks.set_limit import SET_LIMIT
from fdigym.benchmarks.storage import write_json_atomic
from fdigym.metrics import SetKind

#: Figures of the track's page: file stem and caption.
FIGURES = {
    "multi_deadline": "Exact-set accuracy (balanced over the kinds of episode) within a "
    "deadline after each fault's onset, on each suite.",
    "multi_kinds": "Exact-set accuracy at the deadline by kind of episode, on multi/test (dashed: "
    "the limit's, dotted: the causal reference's).",
    "multi_delays": "Median delay of a pair's first and second isolated fault, on multi/test.",
}
PAIR_KINDS = [k.value for k in SetKind]
#: The width of the text board's entry column (the longest built-in name with its mark).
ENTRY_WIDTH = 36
#: What the track's limit knows and does, for the page.
LIMIT_TEXT = (
    f"{SET_LIMIT} (not ranked) knows each fault's time profile (shape, onset, ramp time, "
    "period), the operating point and the engine age, not the components nor the amplitudes; "
    "it names the most probable assignment of components to the faults from the readings up to "
    "the last fault's deadline and declares each at its fault's deadline: it knows more than "
    "any isolator, so no entry should score above it."
)
#: What the track's causal references know and do, for the page.
CAUSAL_TEXT = (
    f"{CAUSAL_SET_LIMIT} (not ranked) knows each fault's time profile and amplitude, not its "
    "onset or component, and reads the readings as they come: a bank of window-limited CUSUM "
    "tests at the false-alarm target names the first fault, whose template is then taken out "
    "of the innovations to test the second. It is what a causal isolator can reach, the line "
    f"the track's distance to the frontier is measured to; {CAUSAL_SET_PROFILE} is the same "
    "with the amplitudes unknown (window-limited GLR tests)."
)


def board_text(board: dict) -> str:
    """The track's board as plain text (the command line prints it)."""
    suites = board["suites"]
    head = f"{'rank':>4}  {'entry':<{ENTRY_WIDTH}} {'worst':>6} {'95 % CI':>15}  " + "  ".join(
        f"{s:>12}" for s in suites
    )
    lines = ["multi-fault track: " + board["rule"], head]
    for row in board["rows"]:
        ci = row["worst"]["ci95"]
        mark = " (adapter)" if row["adapter"] else ""
        cells = "  ".join(f"{row['suites'][s]['score']:>12.3f}" for s in suites)
        lines.append(
            f"{row['rank']:>4}  {plain(row['entry']) + mark:<{ENTRY_WIDTH}} "
            f"{row['worst']['score']:>6.3f} "
            f"[{ci[0]:.3f}, {ci[1]:.3f}]  {cells}"
        )
    for name, cells_of in _references(board):
        if any("score" in cells_of.get(s, {}) for s in suites):
            cells = "  ".join(f"{_number(cells_of.get(s, {}).get('score')):>12}" for s in suites)
            label = f"{name} (reference)"
            lines.append(f"{'':>4}  {label:<{ENTRY_WIDTH}} {'':>6} {'':>15}  {cells}")
    lines += [plain(line) for line in limit_lines(board) + causal_lines(board)]
    for suite, failed in board["failed"].items():
        for name, error in failed.items():
            lines.append(plain(f"failed on {suite}: {name}: {error}"))
    return "\n".join(lines)


def limit_lines(board: dict) -> list[str]:
    """Sentences on the limit: where it failed, and where it does not bound (entries score
    above it, or are exact on episodes it got wrong at confident odds)."""
    lines = []
    for suite, found in board.get("limit", {}).items():
        if "failed" in found:
            lines.append(f"{SET_LIMIT} on {suite} (not ranked) failed: {found['failed']}")
            continue
        if found["above"]:
            lines.append(
                f"{SET_LIMIT} is NOT a bound on {suite}: {', '.join(found['above'])} score above it"
            )
        if found["confidently_beaten"]:
            who = ", ".join(f"{n} {k}" for n, k in found["confidently_beaten"].items())
            lines.append(
                f"{SET_LIMIT} on {suite}: entries exact on episodes it got wrong at odds of "
                f"{TIE_ODDS:g} to 1 or more ({who}): not a bound there"
            )
    return lines


def causal_lines(board: dict) -> list[str]:
    """Sentences on the causal reference: per suite the best entry's distance below it, where
    it failed, and the entries above it beyond their paired interval."""
    lines = []
    for suite, found in board.get("causal", {}).get(CAUSAL_SET_LIMIT, {}).items():
        if "failed" in found:
            lines.append(f"{CAUSAL_SET_LIMIT} on {suite} (not ranked) failed: {found['failed']}")
            continue
        if found["best"] is not None:
            side = "below" if found["distance"] >= 0.0 else "above"
            lines.append(
                f"{suite}: the best entry, {found['best']}, is {abs(found['distance']):.3f} "
                f"{side} {CAUSAL_SET_LIMIT} ({found['score']:.3f})"
            )
        for name, (low, high) in found["above"].items():
            lines.append(
                f"{name} scores above {CAUSAL_SET_LIMIT} on {suite} beyond chance (paired "
                f"interval of the difference [{low:.3f}, {high:.3f}])"
            )
    return lines


def _references(board: dict) -> list[tuple[str, dict]]:
    """Each reference of the board and its cells by suite: the limit, then the causal ones."""
    return [(SET_LIMIT, board.get("limit", {})), *board.get("causal", {}).items()]


def write_track_report(board: dict, results: dict, out: str | Path) -> list[Path]:
    """``multi.md``, ``multi.html``, the figures (png and svg) and ``board.json``'s
    ``tracks.multi`` in ``out``: the files written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    figures = {
        "multi_deadline": deadline_figure(board, results),
        "multi_kinds": kinds_figure(board, board["suites"][0]),
        "multi_delays": delays_figure(board, board["suites"][0]),
    }
    written = []
    svgs = {}
    for stem, fig in figures.items():
        (out / f"{stem}.png").write_bytes(render(fig, "png"))
        svgs[stem] = render(fig, "svg")
        written.append(out / f"{stem}.png")
    (out / "multi.md").write_text(_markdown(board))
    (out / "multi.html").write_text(_html(board, svgs))
    written += [out / "multi.md", out / "multi.html", _merge_board_json(out, board)]
    return written


def _merge_board_json(out: Path, board: dict) -> Path:
    path = out / "board.json"
    document = json.loads(path.read_text()) if path.is_file() else {}
    document.setdefault("tracks", {})["multi"] = board
    write_json_atomic(path, document)
    return path


def _header(board: dict) -> list[str]:
    suites = board["suites"]
    jaccard = [f"{s} Jaccard" for s in suites]
    return ["rank", "entry", "family", "worst score [95 % CI]", "group", *suites, *jaccard]


def adapter_cap(board: dict) -> dict[str, float]:
    """Per suite, the highest score an adapted single-fault entry can reach: it keeps its
    first declaration, so it gets no pair exact, and the score averages the kinds present."""
    found = {}
    for suite in board["suites"]:
        kinds = {k for r in board["rows"] for k in r["suites"][suite]["exact_by_kind"]}
        pairs = {k for k in kinds if k.endswith("pair")}
        found[suite] = (len(kinds) - len(pairs)) / len(kinds) if kinds else 0.0
    return found


def adapter_line(board: dict) -> str:
    """What the adapter rows are, with their cap on every suite."""
    caps = ", ".join(f"{s} {c:.3f}" for s, c in adapter_cap(board).items())
    return (
        "Entries marked adapter are single-fault isolators whose first declaration stands: they "
        "get no pair exact, so their score is capped at the share of the kinds that are not "
        f"pairs ({caps}); Jaccard (the declared set against the true one) compares them with "
        "the set isolators where exact-set accuracy cannot."
    )


def _markdown(board: dict) -> str:
    suites = board["suites"]
    lines = [
        "# The multi-fault track",
        "",
        f"The {board['rule']}. " + board["groups_rule"],
        "",
        markdown_row(_header(board)),
        "|" + "---|" * len(_header(board)),
    ]
    for row in board["rows"]:
        w = row["worst"]
        name = f"{row['entry']} *(adapter)*" if row["adapter"] else f"**{row['entry']}**"
        cells = [
            str(row["rank"]),
            name,
            row["family"],
            f"{w['score']:.3f} [{w['ci95'][0]:.3f}, {w['ci95'][1]:.3f}]",
            str(w["group"]),
            *[f"{row['suites'][s]['score']:.3f}" for s in suites],
            *[_number(row["suites"][s]["jaccard"]) for s in suites],
        ]
        lines.append(markdown_row(cells))
    for name, cells_of in _references(board):
        if cells_of:
            scores = [_number(cells_of.get(s, {}).get("score")) for s in suites]
            scores += [_number(cells_of.get(s, {}).get("jaccard")) for s in suites]
            bound = ["", f"*{name} (reference, not ranked)*", "reference", "", ""]
            lines.append(markdown_row([*bound, *scores]))
    lines += ["", adapter_line(board), "", LIMIT_TEXT, "", CAUSAL_TEXT]
    lines += [f"\n{markdown_text(line)}" for line in limit_lines(board) + causal_lines(board)]
    for suite in suites:
        lines += ["", f"## {suite}", "", _suite_table(board, suite)]
    lines += [""] + [f"![{stem}]({stem}.png)\n\n{caption}\n" for stem, caption in FIGURES.items()]
    return "\n".join(lines)


_COLUMNS = ("score", "exact", "jaccard", "fault recall", "FA / episode", "FA fault-free")


def _suite_table(board: dict, suite: str) -> str:
    kinds = [
        k
        for k in PAIR_KINDS
        if any(k in r["suites"][suite]["exact_by_kind"] for r in board["rows"])
    ]
    head = ["entry", *_COLUMNS, *[f"exact: {k}" for k in kinds], "delay 1st / 2nd [s]"]
    lines = [markdown_row(head), "|" + "---|" * len(head)]
    for row in board["rows"]:
        c = row["suites"][suite]
        free = c["fault_free_false_alarm_rate"]
        delays = c["delays_s"]
        cells = [
            row["entry"],
            f"{c['score']:.3f} [{c['ci95'][0]:.3f}, {c['ci95'][1]:.3f}]",
            _number(c["exact_set_accuracy"]),
            _number(c["jaccard"]),
            _number(c["fault_recall"]),
            _number(c["false_alarms_per_episode"]),
            f"{free['count']}/{free['of']}",
            *[_number(c["exact_by_kind"].get(k)) for k in kinds],
            f"{_number(delays['first'], 2)} / {_number(delays['second'], 2)}",
        ]
        lines.append(markdown_row(cells))
    for name, cells_of in _references(board):
        limit = cells_of.get(suite, {})
        if "score" not in limit:
            continue
        cells = [
            f"*{name} (reference)*",
            f"{limit['score']:.3f} [{limit['ci95'][0]:.3f}, {limit['ci95'][1]:.3f}]",
            _number(limit["exact_set_accuracy"]),
            _number(limit["jaccard"]),
            _number(limit["fault_recall"]),
            _number(limit["false_alarms_per_episode"]),
            "-",
            *[_number(limit["exact_by_kind"].get(k)) for k in kinds],
            "-",
        ]
        lines.append(markdown_row(cells))
    return "\n".join(lines)


def _number(value: float | None, digits: int = 3) -> str:
    return "-" if value is None or not np.isfinite(value) else f"{value:.{digits}f}"


def _html(board: dict, svgs: dict[str, bytes]) -> str:
    suites = board["suites"]
    rows = []
    for row in board["rows"]:
        w = row["worst"]
        rows.append(
            "<tr>"
            + cell(str(row["rank"]), row["rank"], numeric=True)
            + cell(row["entry"] + (" (adapter)" if row["adapter"] else ""))
            + cell(row["family"])
            + cell(f"{w['score']:.3f} [{w['ci95'][0]:.3f}, {w['ci95'][1]:.3f}]", w["score"], True)
            + cell(str(w["group"]))
            + "".join(
                cell(f"{row['suites'][s]['score']:.3f}", row["suites"][s]["score"], True)
                for s in suites
            )
            + "".join(
                cell(_number(row["suites"][s]["jaccard"]), row["suites"][s]["jaccard"], True)
                for s in suites
            )
            + "</tr>"
        )
    body = (
        f"<p>The {html_text(board['rule'])}. {html_text(adapter_line(board))}</p>"
        + sortable_table("multi-board", _header(board), rows)
        + f"<p>{html_text(board['groups_rule'])}</p>"
        + "".join(f"<p>{html_text(line)}</p>" for line in _limit_summary(board))
        + "".join(svg_figure(stem, svgs[stem], caption) for stem, caption in FIGURES.items())
    )
    return page("fdigym: the multi-fault track", body)


def _limit_summary(board: dict) -> list[str]:
    head = []
    for name, cells_of in _references(board):
        scores = [
            f"{s} {cells_of[s]['score']:.3f}"
            for s in board["suites"]
            if "score" in cells_of.get(s, {})
        ]
        text = LIMIT_TEXT if name == SET_LIMIT else ""
        head += [f"{name} scores: {', '.join(scores)}. {text}".strip()] if scores else []
    text = [CAUSAL_TEXT] if board.get("causal") else []
    return [*head, *text, *limit_lines(board), *causal_lines(board)]


def deadline_figure(board: dict, results: dict) -> Figure:
    """Exact-set accuracy within a deadline against the deadline, a panel per suite."""
    suites = board["suites"]
    fig, _ = new_figure(4.5 * len(suites), 4.0)
    axes = fig.subplots(1, len(suites), sharey=True, squeeze=False)[0]
    names = [r["entry"] for r in board["rows"]]
    styles = entry_styles(names)
    for suite, ax in zip(suites, axes, strict=True):
        for name in names:
            curve = np.array(results[suite]["isolators"][name]["metrics"]["exact_vs_deadline"])
            ax.plot(curve[:, 0], curve[:, 1], label=name, **styles[name])
        deadline = results[suite]["suite"]["deadline_s"]
        ax.axvline(deadline, color="grey", lw=0.8, ls=":")
        limit = board.get("limit", {}).get(suite, {})
        if "score" in limit:
            ax.plot(
                [deadline], [limit["score"]], "k*", ms=9, label=f"{SET_LIMIT} (at the deadline)"
            )
        causal = board.get("causal", {}).get(CAUSAL_SET_LIMIT, {}).get(suite, {})
        if "score" in causal:
            label = f"{CAUSAL_SET_LIMIT} (at the deadline)"
            ax.plot([deadline], [causal["score"]], "kP", ms=8, label=label)
        ax.set_title(suite, fontsize=9)
        curve_axes(ax, "deadline after each onset [s]", "exact-set accuracy within it")
    return fig


def _top(board: dict, count: int = 8) -> list[dict]:
    """The ``count`` best rows (the figures stay readable)."""
    return board["rows"][:count]


def kinds_figure(board: dict, suite: str) -> Figure:
    """Grouped bars: exact-set accuracy by kind of episode, for the best entries, and the
    limit's (dashed)."""
    rows = _top(board)
    kinds = [k for k in PAIR_KINDS if any(k in r["suites"][suite]["exact_by_kind"] for r in rows)]
    fig, _ = new_figure(9.0, 3.6)
    ax = fig.subplots()
    width = 0.8 / max(len(rows), 1)
    styles = entry_styles([r["entry"] for r in rows])
    for k, row in enumerate(rows):
        values = [row["suites"][suite]["exact_by_kind"].get(kind, np.nan) for kind in kinds]
        ax.bar(
            np.arange(len(kinds)) + k * width,
            values,
            width,
            label=row["entry"],
            color=styles[row["entry"]]["color"],
        )
    causal = board.get("causal", {}).get(CAUSAL_SET_LIMIT, {})
    for name, cells, style in (
        (SET_LIMIT, board.get("limit", {}), "--"),
        (CAUSAL_SET_LIMIT, causal, ":"),
    ):
        by_kind = cells.get(suite, {}).get("exact_by_kind")
        if by_kind:
            ax.hlines(
                [by_kind.get(kind, np.nan) for kind in kinds],
                np.arange(len(kinds)) - width / 2,
                np.arange(len(kinds)) + 0.8 - width / 2,
                colors="black",
                linestyles=style,
                label=name,
            )
    ax.set_xticks(np.arange(len(kinds)) + 0.4 - width / 2, kinds)
    ax.set_ylim(0, 1.02)
    ax.set_ylabel("exact-set accuracy at the deadline")
    ax.legend(fontsize=6, ncol=5, loc="upper center", bbox_to_anchor=(0.5, -0.1))
    fig.tight_layout()
    return fig


def delays_figure(board: dict, suite: str) -> Figure:
    """Bars: median delay of a pair's first and second isolated fault, best entries."""
    rows = _top(board)
    fig, _ = new_figure(9.0, 3.4)
    ax = fig.subplots()
    x = np.arange(len(rows))
    for k, which in enumerate(("first", "second")):
        values = [row["suites"][suite]["delays_s"][which] for row in rows]
        ax.bar(
            x + 0.4 * k,
            [np.nan if v is None else v for v in values],
            0.4,
            label=f"{which} fault of a pair",
        )
    ax.set_xticks(x + 0.2, [r["entry"] for r in rows], rotation=30, ha="right", fontsize=7)
    ax.set_ylabel("median delay after its onset [s]")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


#: The track's results shipped with the package, and the docs' page of the track.
SHIPPED_TRACK = Path(__file__).parent / "shipped" / "multi-track.json.gz"
DOCS_PAGE = Path(__file__).resolve().parents[1] / "docs" / "multi.md"
MARKERS = ("<!-- multi-board:start -->", "<!-- multi-board:end -->")


def shipped_track(log: Callable[[str], None] = print) -> dict | None:
    """The shipped track results (``multi_results.json``'s document), or None (absent, or
    not the file the manifest pins: :func:`fdigym.benchmarks.shipped.read_shipped`)."""
    from fdigym.benchmarks.shipped import read_shipped

    return read_shipped(SHIPPED_TRACK, log)


def docs_section(board: dict) -> str:
    """The board as the docs' page shows it: the ranking and each suite's table."""
    lines = _markdown(board).split("\n")
    body = lines[lines.index(next(line for line in lines if line.startswith("| rank"))) :]
    figures = next(k for k, line in enumerate(body) if line.startswith("!["))
    return "\n".join(body[:figures]).strip()


def write_docs(board: dict, page: Path = DOCS_PAGE) -> None:
    """The docs page with ``board`` between its markers."""
    text = page.read_text()
    head, rest = text.split(MARKERS[0])
    _, tail = rest.split(MARKERS[1])
    page.write_text(f"{head}{MARKERS[0]}\n{docs_section(board)}\n{MARKERS[1]}{tail}")


def ship(run: Path) -> Path:
    """Ship the run's ``multi_results.json`` and write the docs page and its figures."""
    from fdigym.benchmarks.multi_track import RESULTS_FILE, track_board, track_suites
    from fdigym.benchmarks.shipped import write_manifest

    document = json.loads((run / RESULTS_FILE).read_text())
    SHIPPED_TRACK.write_bytes(
        gzip.compress(json.dumps(document, separators=(",", ":")).encode(), 9, mtime=0)
    )
    write_manifest()
    suites = track_suites(list(document["suites"]))
    write_docs(track_board(document["suites"], suites))
    for stem in FIGURES:
        shutil.copyfile(run / f"{stem}.png", DOCS_PAGE.parent / f"{stem}.png")
    return SHIPPED_TRACK


if __name__ == "__main__":
    print(f"shipped {ship(Path(sys.argv[1]))}; wrote {DOCS_PAGE}")
