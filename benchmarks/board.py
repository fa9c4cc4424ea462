"""The board over several suites: per entry its score on each suite, ranked by the worst of
them (robustness first), with the interval and rank group of that worst score; the terminal
table, ``leaderboard.md``, a self-contained ``leaderboard.html`` linking each suite's page,
and ``board.json``."""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from fdigym.agents.pretrained import learning_curves
from fdigym.benchmarks import html_page
from fdigym.benchmarks.cells import html_text, markdown_row, markdown_text, plain, terminal_table
from fdigym.benchmarks.plots import (
    cost_figure,
    learning_curve_figure,
    render,
    suite_scores_figure,
)
from fdigym.benchmarks.ranking import board_ranking, suite_ranking
from fdigym.benchmarks.references import (
    FRONTIER,
    LIMIT,
    REFERENCE_TEXT,
    REFERENCES,
    above_frontier,
    frontier_distance,
)
from fdigym.benchmarks.report import (
    TIE_ODDS,
    beaten_episodes,
    confidently_beaten,
    fmt,
    lower_end,
    number_or_zero,
    resolution_line,
    run_description,
)
from fdigym.benchmarks.scoring import usable_bound
from fdigym.benchmarks.seeds import MIN_SEEDS_FOR_INTERVAL, replica_of, seed_rows
from fdigym.envs.core import Episode
from fdigym.intervals import rate_with_interval
from fdigym.isolation import Family

BOARD_RULE = (
    "Ranked by the worst of the entry's per-suite scores (robustness first), higher first; "
    "ties broken by the mean of its per-suite scores."
)
SUITES_CAPTION = (
    "Each entry's score on each suite with its 95 % bootstrap interval (exact on the designed "
    "paper suite), in board order; the lines are the references (solid: limit, dashed: "
    "causal-limit, dotted: causal-limit@profile)."
)
COST_CAPTION = (
    "Each entry's worst per-suite score against its cost in microseconds per engine-step on "
    "standard/test (log scale), coloured by family: up and to the left is better."
)
CURVES_CAPTION = (
    "Training curves of the shipped RL agents (from their model cards): the mean return of "
    "the last training episodes, exploration included (minus the Bayes risk where a "
    "declaration ends the episode; where it does not, as for ppo-scratch, the sum of the "
    "declarations' rewards less the delay cost), and the balanced accuracy of the deployed "
    "agent on validation episodes of standard/train seeds, against decisions."
)


def board_rows(
    per_suite: dict[str, dict], episodes: dict[str, Sequence[Episode]] | None = None
) -> list[dict]:
    """The board over several suites' results: per entry its ``score`` on each suite and the
    worst of them (a suite where the entry failed counts as 0), ranked by that worst score;
    for the entries that ran on every suite, the interval of the worst score and its rank
    group (:func:`fdigym.benchmarks.ranking.board_ranking`, from the episodes the results
    ``episodes`` of each suite, resolved; without them, none)."""
    names: list[str] = []
    for results in per_suite.values():
        # Replicas of other training seeds are the spread of their entry, not entries.
        names += [n for n in results["isolators"] if n not in names and replica_of(n) is None]
    rows = []
    for name in names:
        scores, failed = {}, []
        for suite, results in per_suite.items():
            entry = results["isolators"].get(name, {})
            if entry.get("status") == "ok":
                scores[suite] = entry["metrics"].get("score")
            else:
                scores[suite] = None
                failed.append(suite)
        values = [number_or_zero(v) for v in scores.values()]
        rows.append(
            {
                "isolator": name,
                **_identity(per_suite, name),
                "scores": scores,
                "false_alarms": _false_alarms(per_suite, name),
                "worst": min(values),
                "mean": float(np.mean(values)),
                "failed": failed,
            }
        )
    rows.sort(key=lambda r: (-r["worst"], -r["mean"], r["isolator"]))
    for k, row in enumerate(rows, start=1):
        row["rank"] = k
        row["group"] = row["worst_ci95"] = None
    complete = [r for r in rows if not r["failed"]]
    if complete and episodes is not None:
        ranking = board_ranking(
            per_suite, [r["isolator"] for r in complete], [r["worst"] for r in complete], episodes
        )
        for row in complete:
            found = ranking["entries"][row["isolator"]]
            row.update(group=found["group"], worst_ci95=found["ci95"])
            row["vs_next_ci95"] = found.get("vs_next_ci95")
    return rows


#: The suite whose cost per engine-step the board shows (where the entry ran on it).
COST_SUITE = "standard/test"


def _identity(per_suite: dict[str, dict], spec: str) -> dict:
    """An entry's display ``name`` (its own ``name`` attribute), ``about`` (family, code,
    size, training, card: :func:`fdigym.isolation.describe`) and cost per engine-step (on
    :data:`COST_SUITE`, else the first suite it ran on)."""
    ran = {
        suite: results["isolators"][spec]
        for suite, results in per_suite.items()
        if results["isolators"].get(spec, {}).get("status") == "ok"
    }
    first = ran.get(COST_SUITE) or next(iter(ran.values()), {})
    return {
        "name": first.get("name") or spec,
        "about": first.get("about") or {"family": Family.UNSTATED.value},
        "us_per_engine_step": (first.get("metrics") or {}).get("us_per_engine_step"),
        "cost_timed": "shipped" if first.get("origin") in SHIPPED_ORIGINS else "this run",
    }


def _false_alarms(per_suite: dict[str, dict], spec: str) -> dict | None:
    """An entry's false alarms over the board's fault-free episodes, every suite pooled:
    count, episodes and the 95 % Wilson interval of the rate (None where it failed)."""
    found = []
    for results in per_suite.values():
        entry = results["isolators"].get(spec, {})
        rate = (entry.get("metrics") or {}).get("intervals", {}).get("false_alarm_rate")
        if entry.get("status") != "ok" or rate is None:
            return None
        found.append(rate)
    return rate_with_interval(sum(f["count"] for f in found), sum(f["of"] for f in found))


def false_alarm_cell(found: dict | None) -> str:
    """``count/episodes [low, high]`` of :func:`_false_alarms` (``-`` where none)."""
    if found is None:
        return "-"
    low, high = found["ci95"]
    return f"{found['count']}/{found['of']} [{low:.4f}, {high:.4f}]"


def _shown(row: dict) -> str:
    """An entry as the board shows it: its name, and its spec where they differ."""
    return row["name"] if row["name"] == row["isolator"] else f"{row['name']} ({row['isolator']})"


def board_text(
    per_suite: dict[str, dict], episodes: dict[str, Sequence[Episode]] | None = None
) -> str:
    """The board as a plain-text table for the terminal."""
    suites = list(per_suite)
    rows = board_rows(per_suite, episodes)
    heads = ["#", "grp", "isolator", "family", "worst", "95 % CI", *suites, "FA", "us/step"]
    table = [heads] + [
        [
            str(r["rank"]),
            fmt(r["group"]),
            _shown(r),
            r["about"]["family"],
            fmt(r["worst"]),
            fmt(r["worst_ci95"]),
            *(fmt(r["scores"][s]) if r["scores"][s] is not None else "FAILED" for s in suites),
            false_alarm_cell(r["false_alarms"]),
            fmt(r["us_per_engine_step"], 1),
        ]
        for r in rows
    ]
    lines = terminal_table(table)
    tail = resolution_line([{**r, "status": "ok"} for r in rows if r["group"] is not None])
    seeds = seed_table(seed_rows(per_suite), suites)
    return (
        f"board of {len(suites)} suites (score per suite); {BOARD_RULE}\n"
        + "\n".join(lines)
        + (f"\n{plain(tail)}" if tail else "")
        + ("\n" + SEEDS_CAPTION + "\n" + "\n".join(seeds) if seeds else "")
    )


SEEDS_CAPTION = (
    "Training seeds: each learned entry's shipped model (seed 0) and its replicas trained with "
    "other seeds, per suite the mean score over seeds, its range (min-max) and every seed's "
    f"score; a 95 % Student-t interval of the mean only with {MIN_SEEDS_FOR_INTERVAL} seeds or "
    "more. Replicas are never ranked."
)


def _mean_cell(found: dict) -> str:
    """Mean, range and every seed's score (and a t-interval with enough seeds)."""
    interval = ""
    if found["ci95"]:
        cut = " cut to [0, 1]" if found["cut"] else ""
        interval = f", t-interval [{fmt(found['ci95'][0])}, {fmt(found['ci95'][1])}]{cut}"
    scores = ", ".join(fmt(v) for v in found["scores"])
    return f"{fmt(found['mean'])} ({fmt(found['min'])}-{fmt(found['max'])}{interval}; {scores})"


def seed_table(rows: list[dict], suites: list[str]) -> list[str]:
    """The training-seed rows as a markdown table (empty without replicas)."""
    if not rows:
        return []
    lines = [
        markdown_row(["isolator", "seeds", "worst score", *suites]),
        "|" + "---|" * (3 + len(suites)),
    ]
    for r in rows:
        cells = [r["isolator"], ", ".join(map(str, r["seeds"])), _mean_cell(r["worst"])]
        cells += [_mean_cell(r["suites"][s]) for s in suites]
        lines.append(markdown_row(cells))
    return lines


def write_board(
    per_suite: dict[str, dict],
    out_dir: str | Path,
    pages: dict[str, str],
    episodes: dict[str, Sequence[Episode]] | None = None,
    stages: dict | None = None,
) -> list[Path]:
    """``leaderboard.md`` and ``leaderboard.html`` of the board, linking each suite's page
    (``pages[suite]``: its folder relative to ``out_dir``), and ``board.json`` (intervals and
    rank groups on each suite's resolved ``episodes``, where given; the run's ``stages``, see
    :func:`stages_of_run`)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = board_rows(per_suite, episodes)
    suites = list(per_suite)
    deadlines = {s: r["suite"]["deadline_s"] for s, r in per_suite.items()}
    heads = [*BOARD_HEADS, *(f"{s} score" for s in suites), FALSE_ALARM_HEAD, *ABOUT_HEADS]
    html_heads = [*heads[: -len(ABOUT_HEADS)], *HTML_ABOUT_HEADS]
    cards = _copy_cards(rows, out)
    bounds = {}
    for name in REFERENCES:
        found = [usable_bound(per_suite[s], name) for s in suites]
        if all(found):
            bounds[name] = [b["metrics"]["score"] for b in found]
    beaten = {
        s: len({k for v in beaten_episodes(per_suite[s]).values() for k in v}) for s in suites
    }
    confident = {s: len(confidently_beaten(per_suite[s])) for s in suites}
    has_curves, curves = _curves(rows, out)
    cost = cost_figure(rows)
    if cost is not None:
        (out / "cost.png").write_bytes(render(cost, "png"))
        curves = html_page.svg_figure("cost", render(cost, "svg"), COST_CAPTION) + curves
    by_suite = None
    if episodes:
        intervals = suite_intervals(per_suite, episodes)
        references = {n: dict(zip(suites, v, strict=True)) for n, v in bounds.items()}
        by_suite = suite_scores_figure(intervals, [r["isolator"] for r in rows], references)
    if by_suite is not None:
        (out / "suite_scores.png").write_bytes(render(by_suite, "png"))
        figure = html_page.svg_figure("suite_scores", render(by_suite, "svg"), SUITES_CAPTION)
        curves = figure + curves
    timed, marked = cost_note(rows)
    for r in rows:
        r["cost_mark"] = SHIPPED_MARK if marked and r["cost_timed"] == "shipped" else ""
    frontier = {s: frontier_distance(per_suite[s]) for s in suites}
    above = {s: above_frontier(per_suite[s], episodes[s]) for s in suites} if episodes else {}
    notes = [timed, *_limit_notes(beaten, confident)]
    notes += frontier_notes(frontier, above if episodes else None)
    seeds = seed_rows(per_suite)
    run = run_line(per_suite)
    md = _board_markdown(rows, suites, heads, deadlines, bounds, pages, notes, cards, run)
    if seeds:
        md += "\n" + SEEDS_CAPTION + "\n\n" + "\n".join(seed_table(seeds, suites)) + "\n"
    md += "\n" + "\n".join(description_lines(rows)) + "\n"
    if by_suite is not None:
        md += f"\n{SUITES_CAPTION}\n\n![scores by suite](suite_scores.png)\n"
    if cost is not None:
        md += f"\n{COST_CAPTION}\n\n![score against cost](cost.png)\n"
    if has_curves:
        md += f"\n{CURVES_CAPTION}\n\n![learning curves](learning_curves.png)\n"
    (out / "leaderboard.md").write_text(md)
    page = _board_html(
        rows,
        suites,
        html_heads,
        bounds,
        pages,
        _descriptions_html(rows) + curves + _seeds_html(seeds, suites),
        notes,
        {k: v.removesuffix(".md") + ".html" for k, v in cards.items()},
        run,
    )
    (out / "leaderboard.html").write_text(page)
    board = {
        "rule": BOARD_RULE,
        "suites": {s: {"deadline_s": deadlines[s], "page": pages[s]} for s in suites},
        "rows": rows,
        "limits": {name: dict(zip(suites, scores, strict=True)) for name, scores in bounds.items()},
        "limit_beaten_episodes": beaten,
        "frontier": frontier,
        "above_frontier": above,
        "training_seeds": seeds,
        "limit_beaten_confidently": confident,
        "stages": stages or {},
    }
    (out / "board.json").write_text(json.dumps(board, indent=1))
    return [out / "leaderboard.md", out / "leaderboard.html", out / "board.json"]


def _curves(rows: list[dict], out: Path) -> tuple[bool, str]:
    """The RL agents' learning curves beside the board (png) and for its page (svg): whether
    there are any, and the page's figure."""
    figure = learning_curve_figure(learning_curves([r["isolator"] for r in rows]))
    if figure is None:
        return False, ""
    (out / "learning_curves.png").write_bytes(render(figure, "png"))
    return True, html_page.svg_figure("learning_curves", render(figure, "svg"), CURVES_CAPTION)


#: Where an entry's record (and so its timing) comes from the shipped run.
SHIPPED_ORIGINS = ("shipped", "recorded")
#: The mark of a cost timed in the shipped run on a board whose other costs were timed here.
SHIPPED_MARK = "*"


def cost_note(rows: list[dict]) -> tuple[str, bool]:
    """The sentence on where the board's costs were timed, and whether the cells carry
    :data:`SHIPPED_MARK` (only where they were timed in different runs)."""
    timed = {r.get("cost_timed") for r in rows if r.get("us_per_engine_step") is not None}
    if timed == {"shipped"}:
        return "Every cost was timed in the shipped run (its machine in the line above).", False
    if timed <= {"this run"}:
        return "Every cost was timed in this run.", False
    return (
        f"Costs marked {SHIPPED_MARK} were timed in the shipped run, the others in this run "
        "(other machines or loads: compare within one kind).",
        True,
    )


#: The board's columns before the per-suite scores.
BOARD_HEADS = ("rank", "group", "entry", "family", "worst score", "95 % CI")
#: The board's false-alarm column: fault-free episodes of every suite pooled.
FALSE_ALARM_HEAD = "false alarms / fault-free episodes [95 % CI]"
#: The board's columns after the scores: what an entry costs and where it is described.
ABOUT_HEADS = ("us / engine-step", "parameters", "training episodes", "training s", "card or code")
#: The page's: the rest is behind a click (:func:`_descriptions_html`), so the table fits.
HTML_ABOUT_HEADS = ("us / engine-step", "card")


def _copy_cards(rows: list[dict], out: Path) -> dict[str, str]:
    """Copy each entry's model card into ``out/cards``, as it is (``.md``) and as a page
    (``.html``, the text preformatted); per entry, the Markdown copy's path relative to
    ``out``."""
    cards = {}
    for row in rows:
        source = row["about"].get("card")
        if source and Path(source).is_file():
            target = out / "cards" / f"{row['isolator'].replace(':', '_').replace('/', '_')}.md"
            target.parent.mkdir(exist_ok=True)
            text = Path(source).read_text()
            target.write_text(text)
            card_page = html_page.page(
                f"model card: {row['name']}", f"<pre>{html_text(text)}</pre>"
            )
            target.with_suffix(".html").write_text(card_page)
            cards[row["isolator"]] = target.relative_to(out).as_posix()
    return cards


def suite_intervals(
    per_suite: dict[str, dict], episodes: dict[str, Sequence[Episode]]
) -> dict[str, dict[str, tuple[float, float, float]]]:
    """Per suite, each ``ok`` entry's (replicas aside) score and its 95 % bootstrap interval
    (exact on a designed suite) on the suite's resolved ``episodes``."""
    found = {}
    for suite, results in per_suite.items():
        names = [
            n
            for n, e in results["isolators"].items()
            if e.get("status") == "ok" and replica_of(n) is None
        ]
        ranked = suite_ranking(results, names, episodes[suite])["entries"] if names else {}
        found[suite] = {n: (r["score"], *r["ci95"]) for n, r in ranked.items()}
    return found


def run_line(per_suite: dict[str, dict]) -> str:
    """What ran the board: fdigym's version, the commit and the machine of its suites'
    results (each distinct one named)."""
    seen = []
    for results in per_suite.values():
        text = run_description(results)
        if text not in seen:
            seen.append(text)
    return "Made with " + "; ".join(seen) + "."


def description_lines(rows: list[dict]) -> list[str]:
    """The Markdown list of what each entry is (its one-line description)."""
    lines = ["What each entry is:", ""]
    for r in rows:
        text = r["about"].get("description") or "(no description)"
        lines.append(f"- **{markdown_text(_shown(r))}**: {markdown_text(text)}")
    return lines


def _descriptions_html(rows: list[dict]) -> str:
    """What each entry is, behind a click: its description, code, size and training."""
    items = []
    for r in rows:
        about = r["about"]
        facts = [f"code <code>{html_text(about.get('code', ''))}</code>"]
        for key, head in zip(_ABOUT_KEYS, ABOUT_HEADS[1:4], strict=True):
            if about.get(key) is not None:
                facts.append(f"{html_text(head)} {html_text(fmt(about[key], 0))}")
        text = html_text(about.get("description") or "(no description)")
        items.append(f"<li><b>{html_text(_shown(r))}</b>: {text} ({'; '.join(facts)})</li>")
    return (
        "<details><summary>What each entry is (description, code, parameters, training)"
        f"</summary><ul>{''.join(items)}</ul></details>"
    )


def _about_cells(row: dict) -> list[str]:
    """The cost and size cells of an entry (:data:`ABOUT_HEADS` but the last), the cost with
    its ``cost_mark`` (:func:`cost_note`)."""
    about = row["about"]
    return [
        fmt(row["us_per_engine_step"], 1) + row.get("cost_mark", ""),
        fmt(about.get("parameters")),
        fmt(about.get("training_episodes")),
        fmt(about.get("training_seconds"), 0),
    ]


_ABOUT_KEYS = ("parameters", "training_episodes", "training_seconds")


def _number(value: object) -> float | None:
    return float(value) if isinstance(value, (int, float)) else None


def _limit_notes(beaten: dict[str, int], confident: dict[str, int]) -> list[str]:
    """What the limits know, and where entries beat ``limit``."""
    notes = [f"{name}: {text}." for name, text in REFERENCE_TEXT.items()]
    if any(confident.values()):
        notes.append(
            "limit is NOT a bound: entries isolate episodes it gets wrong at posterior odds of "
            f"{TIE_ODDS:g} to 1 or more ("
            + ", ".join(f"{s} {n}" for s, n in confident.items() if n)
            + ")."
        )
    elif any(beaten.values()):
        notes.append(
            "Entries are right on "
            + ", ".join(f"{n} {s}" for s, n in beaten.items() if n)
            + " episode(s) that limit gets wrong, all near ties (its posterior odds below "
            f"{TIE_ODDS:g} to 1): chance, not a better model."
        )
    else:
        notes.append("No entry is right on an episode that limit gets wrong.")
    return notes


def frontier_notes(
    frontier: dict[str, dict | None], above: dict[str, dict[str, list[float]]] | None = None
) -> list[str]:
    """The sentences on each suite's best entry and its distance to :data:`FRONTIER`, and on
    the entries scoring above it beyond chance (``above``, :func:`above_frontier` per suite,
    where resolved)."""
    parts = [
        f"{suite} {f['entry']} {f['score']:.3f} against {f['frontier']:.3f} ({f['distance']:+.3f})"
        for suite, f in frontier.items()
        if f is not None
    ]
    if not parts:
        return []
    return [
        f"Distance to the frontier ({FRONTIER}), best entry per suite: " + "; ".join(parts) + "."
    ]


def _seeds_html(rows: list[dict], suites: list[str]) -> str:
    if not rows:
        return ""
    head = "".join(
        f"<th>{html_text(h)}</th>" for h in ["isolator", "seeds", "worst score", *suites]
    )
    body = "".join(
        "<tr>"
        + "".join(
            f"<td>{html_text(c)}</td>"
            for c in [
                r["isolator"],
                ", ".join(map(str, r["seeds"])),
                _mean_cell(r["worst"]),
                *(_mean_cell(r["suites"][s]) for s in suites),
            ]
        )
        + "</tr>"
        for r in rows
    )
    return (
        f"<p>{html_text(SEEDS_CAPTION)}</p><table><thead><tr>{head}</tr></thead>"
        f"<tbody>{body}</tbody></table>"
    )


def _board_score(row: dict, suite: str) -> str:
    return fmt(row["scores"][suite]) if row["scores"][suite] is not None else "failed"


def _board_markdown(
    rows: list[dict],
    suites: list[str],
    heads: list[str],
    deadlines: dict[str, float],
    bounds: dict[str, list[float]],
    pages: dict[str, str],
    notes: list[str],
    cards: dict[str, str],
    run: str,
) -> str:
    md = [
        "# fdigym board",
        "",
        markdown_text(run),
        "",
        BOARD_RULE,
        "",
        "Score: balanced accuracy with a correct declaration counted only within the "
        "suite's deadline of onset ("
        + ", ".join(f"{s}: {d:g} s" for s, d in deadlines.items())
        + ").",
        "",
        markdown_row(heads),
        "|" + "---|" * len(heads),
    ]
    for r in rows:
        cells = [str(r["rank"]), fmt(r["group"]), _shown(r), r["about"]["family"]]
        cells += [fmt(r["worst"]), fmt(r["worst_ci95"]), *(_board_score(r, s) for s in suites)]
        cells.append(false_alarm_cell(r["false_alarms"]))
        card = cards.get(r["isolator"])
        cells += [
            *_about_cells(r),
            f"[card]({card})" if card else f"`{r['about'].get('code', '')}`",
        ]
        md.append(markdown_row(cells))
    for name, scores in bounds.items():
        cells = ["reference", "", f"{name} (not ranked)", "", fmt(min(scores)), ""]
        cells += [fmt(v) for v in scores] + [""] * (1 + len(ABOUT_HEADS))
        md.append(markdown_row(cells))
    tail = resolution_line([{**r, "status": "ok"} for r in rows if r["group"] is not None])
    if tail:
        md += ["", markdown_text(tail)]
    md += ["", *(markdown_text(n) for n in notes)]
    md += ["", "Per-suite pages: " + ", ".join(f"[{s}]({pages[s]}/leaderboard.md)" for s in suites)]
    return "\n".join(md) + "\n"


def _board_html(
    rows: list[dict],
    suites: list[str],
    heads: list[str],
    bounds: dict[str, list[float]],
    pages: dict[str, str],
    curves: str,
    notes: list[str],
    cards: dict[str, str],
    run: str,
) -> str:
    table_rows = []
    for r in rows:
        cells = [
            html_page.cell(str(r["rank"]), r["rank"], True),
            html_page.cell(fmt(r["group"])),
            html_page.cell(_shown(r)),
            html_page.cell(r["about"]["family"]),
            html_page.cell(fmt(r["worst"]), r["worst"], True),
            html_page.cell(fmt(r["worst_ci95"]), lower_end(r["worst_ci95"]), True),
        ]
        cells += [html_page.cell(_board_score(r, s), r["scores"][s], True) for s in suites]
        rate = r["false_alarms"]["value"] if r["false_alarms"] else None
        cells.append(html_page.cell(false_alarm_cell(r["false_alarms"]), rate, True))
        cost = _about_cells(r)[0]
        cells.append(html_page.cell(cost, _number(r["us_per_engine_step"]), True))
        card = cards.get(r["isolator"])
        cells.append(f"<td><a href='{html_text(card)}'>card</a></td>" if card else "<td></td>")
        table_rows.append("<tr>" + "".join(cells) + "</tr>")
    foot = []
    for name, scores in bounds.items():
        values = "".join(f"<td>{fmt(v)}</td>" for v in scores)
        foot.append(
            f"<tr><td>reference</td><td></td><td>{html_text(name)} (not ranked)</td><td></td>"
            f"<td>{fmt(min(scores))}</td><td></td>{values}"
            + "<td></td>" * (1 + len(HTML_ABOUT_HEADS))
            + "</tr>"
        )
    links = " ".join(
        f"<a href='{html_text(pages[s])}/leaderboard.html'>{html_text(s)}</a>" for s in suites
    )
    return html_page.page(
        "fdigym board",
        f"<p>{html_text(run)}</p>"
        f"<p><b>{html_text(BOARD_RULE)}</b> Click a column's header to sort by it.</p>"
        + html_page.sortable_table("board", heads, table_rows, foot)
        + "".join(f"<p>{html_text(n)}</p>" for n in notes)
        + f"<p>Per-suite pages: {links}</p>"
        + curves,
    )


def stages_of_run(
    per_suite: dict[str, dict], run_s: float, report_s: dict[str, float], workers: int
) -> dict:
    """Where a run's time went: the run's wall seconds (every suite's tasks share the
    workers), and per suite its report's seconds, the limits' and each entry computed in this
    run (wall, of which calibration, and how its calibrations were found: shipped, cached,
    computed; entries run together, ``run_with``, each count their share of the task's worker
    time, ``worker_s``); entries read from shipped results are counted, with their check's
    episodes."""
    suites = {}
    for suite, results in per_suite.items():
        entries = {
            name: {
                "wall_s": e["timings"]["wall_s"],
                "run_with": e["timings"].get("run_with", []),
                "worker_s": e["timings"]["wall_s"] / (1 + len(e["timings"].get("run_with", []))),
                "calibration_s": e["timings"].get("calibration_s"),
                "calibrations": e["timings"].get("calibrations", {}),
                "us_per_engine_step": e["metrics"]["us_per_engine_step"],
            }
            for name, e in results["isolators"].items()
            if e.get("origin") == "computed" and e.get("status") == "ok"
        }
        limits = results.get("bounds", {}).get(LIMIT, {})
        suites[suite] = {
            "report_s": report_s[suite],
            "limits_s": limits.get("timings", {}).get("wall_s")
            if limits.get("origin") == "computed"
            else None,
            "entries": entries,
            "shipped": sum(e.get("origin") == "shipped" for e in results["isolators"].values()),
        }
    return {"workers": workers, "run_s": run_s, "suites": suites}


def stages_text(stages: dict) -> str:
    """The terminal summary of :func:`stages_of_run`: a line per suite, the slowest entries."""
    lines = [f"time by stage: run {stages['run_s']:.0f} s on {stages['workers']} worker(s)"]
    total: dict[str, float] = {}
    for suite, stage in stages["suites"].items():
        entries = stage["entries"]
        compute = sum(e.get("worker_s", e["wall_s"]) for e in entries.values())
        calibration = sum(e["calibration_s"] or 0.0 for e in entries.values())
        found = sum((Counter(e["calibrations"]) for e in entries.values()), Counter())
        limits = stage.get("limits_s")
        lines.append(
            f"  {suite}: {len(entries)} entries computed in {compute:.0f} s of worker time, of "
            f"which calibration {calibration:.0f} s"
            + (f" [{', '.join(f'{n} {k}' for k, n in sorted(found.items()))}]" if found else "")
            + (f"; {stage['shipped']} shipped and checked" if stage.get("shipped") else "")
            + (f"; limits {limits:.0f} s" if limits is not None else "")
            + f"; report {stage['report_s']:.0f} s"
        )
        for name, e in entries.items():
            total[name] = total.get(name, 0.0) + e.get("worker_s", e["wall_s"])
    slowest = sorted(total.items(), key=lambda item: -item[1])[:5]
    if slowest:
        lines.append(
            "  slowest entries (all suites; entries run together by their share): "
            + ", ".join(f"{name} {wall:.0f} s" for name, wall in slowest)
        )
    return "\n".join(lines)
