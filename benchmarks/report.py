"""Leaderboard reports from ``results.json``: the terminal table, ``leaderboard.md``, a
self-contained ``leaderboard.html`` (images embedded, no external requests) and the plots.

Ranking rule of a suite: ``score`` (balanced accuracy at the suite's deadline, higher first),
then balanced accuracy without a deadline, then median delay of correct isolations (shorter
first; none counts as infinitely long), then name. The board over several suites ranks by the
worst of an entry's per-suite scores (:mod:`fdigym.benchmarks.board`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fdigym.benchmarks import html_page
from fdigym.benchmarks.cases import case_html, case_markdown, case_table
from fdigym.benchmarks.cells import (
    html_text,
    markdown_row,
    markdown_text,
    plain,
    terminal_table,
)
from fdigym.benchmarks.plots import CAPTIONS, make_plots
from fdigym.benchmarks.ranking import GROUP_RULE, suite_ranking
from fdigym.benchmarks.references import REFERENCE_TEXT, REFERENCES
from fdigym.benchmarks.scoring import usable_bound
from fdigym.benchmarks.seeds import replica_of
from fdigym.benchmarks.suites import DESIGNED_SUITES
from fdigym.checks import shorten
from fdigym.envs.core import Episode
from fdigym.metrics import CLASSES, within_deadline

RANKING_RULE = (
    "Ranked by score: balanced accuracy over the 7 classes (none and the six components) with "
    "a correct declaration counted only within the suite's deadline of onset, higher first; "
    "ties broken by balanced accuracy without a deadline, then by the median delay of correct "
    "isolations, shorter first."
)
COLUMNS = (
    ("rank", "rank"),
    ("group", "group"),
    ("isolator", "isolator"),
    ("score", "score"),
    ("score_ci95", "score 95 % CI"),
    ("balanced_accuracy", "bal. acc."),
    ("early_false_alarms", "early FA"),
    ("kappa", "kappa"),
    ("isolation_accuracy", "isolation acc."),
    ("a8_recall", "A8 recall"),
    ("false_alarm_rate", "false alarms / fault-free ep."),
    ("false_alarms_per_hour", "FA / h"),
    ("missed_detection_rate", "missed"),
    ("median_delay_s", "median delay s"),
    ("p95_delay_s", "p95 delay s"),
    ("us_per_engine_step", "us / engine-step"),
)


def fmt(value: Any, digits: int = 3) -> str:
    """A cell: ``digits`` decimals, ``-`` for missing or NaN, ``[low, high]`` for an interval."""
    if isinstance(value, (list, tuple)) and len(value) == 2:
        return f"[{fmt(value[0], digits)}, {fmt(value[1], digits)}]"
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def number_or_zero(value: Any) -> float:
    """A metric for sorting: missing or NaN sorts as 0."""
    return float(value) if value is not None and np.isfinite(value) else 0.0


def leaderboard_rows(results: dict, episodes: Sequence[Episode] | None = None) -> list[dict]:
    """One row per isolator, ranked, with its score's interval and rank group on the suite's
    resolved ``episodes`` (:mod:`fdigym.benchmarks.ranking`; without them, none); failed
    isolators last with their error."""
    ok, failed = [], []
    for spec, entry in results["isolators"].items():
        if replica_of(spec) is not None:
            continue  # a training seed's replica is its entry's spread (replicas_line)
        if entry.get("status") != "ok":
            failed.append({"isolator": spec, "status": "failed", "error": entry.get("error")})
            continue
        m = entry["metrics"]
        row = {k: m.get(k) for k, _ in COLUMNS if k in m}
        row.update(isolator=spec, status="ok", a8_recall=m["recall"].get("A8"))
        ok.append(row)
    ok.sort(
        key=lambda r: (
            -number_or_zero(r.get("score")),
            -number_or_zero(r["balanced_accuracy"]),
            r["median_delay_s"] if r["median_delay_s"] is not None else np.inf,
            r["isolator"],
        )
    )
    for k, row in enumerate(ok, start=1):
        row["rank"] = k
    if episodes is not None and ok:
        ranking = suite_ranking(results, [r["isolator"] for r in ok], episodes)
        for row in ok:
            found = ranking["entries"][row["isolator"]]
            row.update(group=found["group"], score_ci95=found["ci95"])
            row["vs_next_ci95"] = found.get("vs_next_ci95")
    return ok + failed


def replicas_line(results: dict) -> str | None:
    """The training-seed replicas' scores on this suite (never ranked: the board's seed table
    gives each entry's spread over seeds)."""
    found = [
        f"{spec} {fmt(entry['metrics']['score'])}"
        for spec, entry in results["isolators"].items()
        if replica_of(spec) is not None and entry.get("status") == "ok"
    ]
    return f"Training-seed replicas (not ranked): {', '.join(found)}." if found else None


def ranked_names(results: dict) -> list[str]:
    """The entries that ran, in rank order."""
    rows = leaderboard_rows(results)
    return [r["isolator"] for r in rows if r["status"] == "ok"]


def resolution_line(rows: list[dict]) -> str | None:
    """What the suite resolves: its rank groups and the median half-width of the paired
    intervals between neighbours."""
    pairs = [r["vs_next_ci95"] for r in rows if r.get("vs_next_ci95")]
    if not pairs:
        return None
    half = float(np.median([(b - a) / 2 for a, b in pairs]))
    groups = len({letter for r in rows if r["status"] == "ok" for letter in r["group"] or ""})
    return (
        f"{groups} rank group(s) among {len(pairs) + 1} entries; score differences between "
        f"neighbours are resolved to about +-{half:.3f} (median half-width of their paired "
        f"95 % intervals). {GROUP_RULE}"
    )


def leaderboard_text(results: dict, episodes: Sequence[Episode] | None = None) -> str:
    """The leaderboard as a plain-text table for the terminal (intervals and rank groups on
    the suite's resolved ``episodes``, where given)."""
    rows = leaderboard_rows(results, episodes)
    keys = [
        "rank",
        "group",
        "isolator",
        "score",
        "score_ci95",
        "balanced_accuracy",
        "a8_recall",
        "false_alarm_rate",
        "early_false_alarms",
        "missed_detection_rate",
        "median_delay_s",
        "us_per_engine_step",
    ]
    heads = [
        "#",
        "grp",
        "isolator",
        "score",
        "95 % CI",
        "bal.acc",
        "A8 rec",
        "FA rate",
        "early FA",
        "missed",
        "delay s",
        "us/st",
    ]
    table = [heads] + [
        [
            fmt(r.get(k))
            if r["status"] == "ok"
            else (r["isolator"] if k == "isolator" else ("FAILED" if k == "rank" else ""))
            for k in keys
        ]
        for r in rows
    ]
    lines = terminal_table(table)
    suite = results["suite"]
    lines.insert(
        0,
        f"suite {plain(suite['name'])} ({suite['episodes']} episodes, deadline "
        f"{suite.get('deadline_s', 5.0):g} s); {RANKING_RULE}",
    )
    for r in rows:
        if r["status"] != "ok":
            lines.append(f"FAILED {plain(r['isolator'])}: {plain(shorten(str(r['error']), 300))}")
    prose = (resolution_line(rows), *limit_lines(results), replicas_line(results))
    for line in (*prose, origin_line(results)):
        if line:
            lines.append(plain(line))
    return "\n".join(lines)


#: What each ``origin`` of an entry means, in the order the reports list them.
ORIGINS = {
    "computed": "computed in this run",
    "kept": "kept from an earlier run into this folder, metrics recomputed from its stored "
    "episodes (equal)",
    "corrected": "read from a file (kept from an earlier run, shipped or recorded), its "
    "stored metrics did not match its stored episodes: shown with the recomputed ones",
    "shipped": "shipped with fdigym (the file its manifest pins), verified by running a "
    "seeded sample of their episodes again (same records), metrics recomputed from their "
    "records",
    "recorded": "recorded with fdigym's seed sweeps (the file its manifest pins), read where "
    "the weights they were made with are the installed ones (same checkpoint digest), metrics "
    "recomputed from their records",
}


def origin_line(results: dict) -> str:
    """Which entries were computed in this run and which were kept (and verified)."""
    groups: dict[str, list[str]] = {}
    for spec, entry in results["isolators"].items():
        groups.setdefault(entry.get("origin", "computed"), []).append(spec)
    parts = [f"{ORIGINS[o]}: {', '.join(groups[o])}" for o in ORIGINS if o in groups]
    samples = {
        (v["seed"], v["sample"], v["episodes"], v["catches_one_changed_episode"])
        for entry in results["isolators"].values()
        if (v := entry.get("verification"))
    }
    checked = [
        f" The shipped entries' sample: {size} of {n} episodes (seed {seed} with the entry's "
        f"and the suite's names), which holds any one changed episode with probability "
        f"{p:.3f}."
        for seed, size, n, p in sorted(samples)
    ]
    if not parts:
        return "No entries."
    return "Entries " + "; ".join(parts) + "." + "".join(checked)


#: Posterior odds of a limit's wrong choice against the true component below which the
#: episode is a near tie: there an isolator may be right by chance, and no model error shows.
TIE_ODDS = 100.0


def limit_lines(results: dict) -> list[str]:
    """Sentences on the suite's limits (not ranked), and on the episodes where entries beat
    ``limit``: near ties, or a limit that does not bound."""
    lines = []
    for name in REFERENCES:
        stored = results.get("bounds", {}).get(name)
        bound = usable_bound(results, name)
        if stored is not None and bound is None:
            lines.append(f"{name} (not ranked) failed: {shorten(str(stored.get('error')), 300)}")
        elif bound is not None:
            m = bound["metrics"]
            lines.append(
                f"{name} (not ranked; {REFERENCE_TEXT[name]}): score {fmt(m['score'])}, "
                f"false-alarm rate {fmt(m['false_alarm_rate'])}"
            )
    above = scored_above_limit(results)
    if above:
        lines.append(f"limit is NOT a bound on this suite: {', '.join(above)} score above it")
    beaten = beaten_episodes(results)
    if beaten:
        episodes = sorted({k for v in beaten.values() for k in v})
        confident = confidently_beaten(results)
        worst = sorted(beaten.items(), key=lambda kv: -len(kv[1]))[:3]
        who = ", ".join(f"{n} {len(v)}" for n, v in worst)
        if confident:
            lines.append(
                f"limit is NOT a bound on this suite: entries isolate {len(confident)} "
                f"episode(s) it gets wrong at posterior odds of {TIE_ODDS:g} to 1 or more "
                f"({who})"
            )
        else:
            lines.append(
                f"entries are right on {len(episodes)} episode(s) that limit gets wrong ({who}), "
                f"all near ties (its posterior odds below {TIE_ODDS:g} to 1): chance, not a "
                "better model"
            )
    return lines


def beaten_episodes(results: dict) -> dict[str, list[int]]:
    """Per entry, the episodes it counts as hits (a fault isolated within the deadline)
    while ``limit`` does not."""
    bound = usable_bound(results, "limit")
    if bound is None:
        return {}
    deadline = float(results["suite"]["deadline_s"])
    missed = ~_hits(bound["episodes"], deadline)
    found = {}
    for spec, entry in results["isolators"].items():
        if entry.get("status") != "ok":
            continue
        hit = _hits(entry["episodes"], deadline)
        if len(hit) == len(missed) and np.any(hit & missed):
            found[spec] = np.flatnonzero(hit & missed).tolist()
    return found


def scored_above_limit(results: dict) -> list[str]:
    """The entries whose suite score exceeds ``limit``'s: there the limit does not bound."""
    bound = usable_bound(results, "limit")
    if bound is None:
        return []
    top = bound["metrics"]["score"]
    return [
        spec
        for spec, entry in results["isolators"].items()
        if entry.get("status") == "ok" and entry["metrics"]["score"] > top + 1e-12
    ]


def confidently_beaten(results: dict) -> list[int]:
    """The episodes of :func:`beaten_episodes` where ``limit`` chose another component at
    posterior odds of :data:`TIE_ODDS` to 1 or more: these would show a limit that is wrong."""
    bound = usable_bound(results, "limit")
    episodes = sorted({k for v in beaten_episodes(results).values() for k in v})
    if bound is None:
        return []
    odds = bound["episodes"]["log_odds"]
    return [k for k in episodes if (odds[k] or 0.0) >= np.log(TIE_ODDS)]


def _hits(columns: dict, deadline: float) -> np.ndarray:
    correct = np.array([o == "correct" for o in columns["outcome"]])
    delay = np.array([np.inf if d is None else d for d in columns["delay"]], dtype=float)
    return correct & within_deadline(delay, deadline)


def _markdown_table(rows: list[dict]) -> str:
    heads = [h for _, h in COLUMNS]
    lines = [markdown_row(heads), "|" + "---|" * len(heads)]
    for r in rows:
        if r["status"] == "ok":
            lines.append(markdown_row([fmt(r.get(k)) for k, _ in COLUMNS]))
        else:
            error = shorten(str(r["error"]), 300)
            lines.append(markdown_row(["failed", r["isolator"], error, *[""] * (len(heads) - 3)]))
    return "\n".join(lines)


def run_description(results: Mapping) -> str:
    """What made a suite's results: fdigym's version, the commit and the machine."""
    machine = results.get("machine") or {}
    return (
        f"fdigym {results.get('fdigym_version', '?')}, commit "
        f"{results.get('commit') or 'unknown'}, machine {machine.get('cpu', 'unknown')} "
        f"({machine.get('cores', '?')} cores)"
    )


def write_report(
    results: dict, out_dir: str | Path, suite_episodes: Sequence[Episode] | None = None
) -> list[Path]:
    """Write ``leaderboard.md``, ``leaderboard.html`` and the plots into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = leaderboard_rows(results, suite_episodes)
    plots = make_plots(results, ranked_names(results), suite_episodes)
    written = []
    for name, data in plots.items():
        (out / name).write_bytes(data)
        written.append(out / name)
    suite = results["suite"]
    intro = (
        f"Suite **{suite['name']}**: {suite['episodes']} episodes, env "
        f"`{suite['env']['id']}` with kwargs `{suite['env']['kwargs']}`. "
        f"{run_description(results)}."
    )
    md = ["# fdigym leaderboard", "", markdown_text(intro), "", RANKING_RULE, ""]
    md += [_markdown_table(rows), ""]
    for line in limit_lines(results):
        md += [markdown_text(line[0].upper() + line[1:] + "."), ""]
    prose = (resolution_line(rows), replicas_line(results), origin_line(results))
    md += [markdown_text(line) for line in prose if line is not None] + [""]
    md += ["Rates are per episode; 95 % Wilson intervals and counts are in `results.json`.", ""]
    designed = suite["name"] in DESIGNED_SUITES and suite_episodes is not None
    if designed:
        ranked = [r["isolator"] for r in rows if r["status"] == "ok"]
        cases = case_table(results, ranked, suite_episodes)
        md += ["## Cases", "", case_markdown(*cases), ""]
    md += [f"![{n}]({n})" for n in plots]
    (out / "leaderboard.md").write_text("\n".join(md) + "\n")
    written.append(out / "leaderboard.md")
    svgs = make_plots(results, ranked_names(results), suite_episodes, fmt="svg")
    body = [
        f"<p>{html_text(intro.replace('**', '').replace('`', ''))}</p>",
        f"<p><b>{html_text(RANKING_RULE)}</b> Click a column's header to sort by it.</p>",
        _html_table(rows, "; ".join(limit_lines(results)) or None),
        f"<p>{html_text(resolution_line(rows) or '')}</p>",
        f"<p>{html_text(replicas_line(results) or '')}</p>",
        f"<p>{html_text(origin_line(results))}</p>",
    ]
    if designed:
        body.append(case_html(*cases))
    body += [
        html_page.svg_figure(name.rsplit(".", 1)[0], data, CAPTIONS[name.rsplit(".", 1)[0]])
        for name, data in svgs.items()
    ]
    body.append(_entry_details(results, rows))
    page = html_page.page(f"fdigym leaderboard: {suite['name']}", "".join(body))
    (out / "leaderboard.html").write_text(page)
    written.append(out / "leaderboard.html")
    return written


def _html_table(rows: list[dict], bound: str | None) -> str:
    """The suite's leaderboard as a sortable table; failures and the bound stay below."""
    numeric = {k for k, _ in COLUMNS} - {"isolator", "group"}
    body, foot = [], []
    for r in rows:
        if r["status"] != "ok":
            error = html_text(shorten(str(r["error"]), 2000))
            foot.append(
                f"<tr><td>failed</td><td>{html_text(r['isolator'])}</td>"
                f"<td colspan='{len(COLUMNS) - 2}'>{error}</td></tr>"
            )
            continue
        cells = [
            html_page.cell(fmt(r.get(k)), _finite(lower_end(r.get(k))), k in numeric)
            for k, _ in COLUMNS
        ]
        body.append("<tr>" + "".join(cells) + "</tr>")
    if bound:
        foot.append(f"<tr><td colspan='{len(COLUMNS)}'>{html_text(bound)}</td></tr>")
    return html_page.sortable_table("leaderboard", [h for _, h in COLUMNS], body, foot)


def lower_end(value: Any) -> Any:
    """An interval sorts by its lower end."""
    return value[0] if isinstance(value, (list, tuple)) and value else value


def _finite(value: Any) -> float | None:
    return float(value) if isinstance(value, (int, float)) and np.isfinite(value) else None


def _entry_details(results: dict, rows: list[dict]) -> str:
    """Per entry, in rank order: its confusion matrix and its recall per class."""
    parts = ["<h2>Entries</h2>"]
    for r in rows:
        if r["status"] != "ok":
            continue
        m = results["isolators"][r["isolator"]]["metrics"]
        head = "".join(f"<th>{html_text(c)}</th>" for c in ("true \\ declared", *CLASSES))
        grid = "".join(
            "<tr><th>"
            + html_text(c)
            + "</th>"
            + "".join(f"<td>{v}</td>" for v in m["confusion"][i])
            + "</tr>"
            for i, c in enumerate(CLASSES)
        )
        recall = "".join(f"<td>{html_text(fmt(m['recall'].get(c)))}</td>" for c in CLASSES)
        parts.append(
            f"<details><summary>{r['rank']}. {html_text(r['isolator'])}: score "
            f"{fmt(m.get('score'))}, balanced accuracy {fmt(m['balanced_accuracy'])}</summary>"
            f"<table><tr>{head}</tr>{grid}</table><table><tr><th>recall</th>"
            + "".join(f"<th>{html_text(c)}</th>" for c in CLASSES)
            + f"</tr><tr><th></th>{recall}</tr></table></details>"
        )
    return "".join(parts)
