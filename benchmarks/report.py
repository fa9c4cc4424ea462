"""Leaderboard reports from ``results.json``: the terminal table, ``leaderboard.md``, a
self-contained ``leaderboard.html`` (images embedded, no external requests) and the plots.

Ranking rule of a suite: ``score`` (balanced accuracy at the suite's deadline, higher first),
then balanced accuracy without a deadline, then median delay of correct isolations (shorter
first; none counts as infinitely long), then name. The board over several suites ranks by the
worst of an entry's per-suite scores (:func:`board_rows`).
"""

from __future__ import annotations

import html
import io
import json
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from fdigym.benchmarks import html_page
from fdigym.benchmarks.genie import episode_snr
from fdigym.envs.ge21 import COMPONENTS, dc_gain_op9
from fdigym.envs.ge21_env import EnvConfig
from fdigym.metrics import CLASSES

RANKING_RULE = (
    "Ranked by score: balanced accuracy over the 7 classes (none and the six components) with "
    "a correct declaration counted only within the suite's deadline of onset, higher first; "
    "ties broken by balanced accuracy without a deadline, then by the median delay of correct "
    "isolations, shorter first."
)
BOARD_RULE = (
    "Ranked by the worst of the entry's per-suite scores (robustness first), higher first; "
    "ties broken by the mean of its per-suite scores."
)
COLUMNS = (
    ("rank", "rank"),
    ("isolator", "isolator"),
    ("score", "score"),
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


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def _number(value: Any) -> float:
    """A metric for sorting: missing or NaN sorts as 0."""
    return float(value) if value is not None and np.isfinite(value) else 0.0


def leaderboard_rows(results: dict) -> list[dict]:
    """One row per isolator, ranked; failed isolators last with their error."""
    ok, failed = [], []
    for spec, entry in results["isolators"].items():
        if entry.get("status") != "ok":
            failed.append({"isolator": spec, "status": "failed", "error": entry.get("error")})
            continue
        m = entry["metrics"]
        row = {k: m.get(k) for k, _ in COLUMNS if k in m}
        row.update(isolator=spec, status="ok", a8_recall=m["recall"].get("A8"))
        ok.append(row)
    ok.sort(
        key=lambda r: (
            -_number(r.get("score")),
            -_number(r["balanced_accuracy"]),
            r["median_delay_s"] if r["median_delay_s"] is not None else np.inf,
            r["isolator"],
        )
    )
    for k, row in enumerate(ok, start=1):
        row["rank"] = k
    return ok + failed


def leaderboard_text(results: dict) -> str:
    """The leaderboard as a plain-text table for the terminal."""
    rows = leaderboard_rows(results)
    keys = [
        "rank",
        "isolator",
        "score",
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
        "isolator",
        "score",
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
            _fmt(r.get(k))
            if r["status"] == "ok"
            else (r["isolator"] if k == "isolator" else ("FAILED" if k == "rank" else ""))
            for k in keys
        ]
        for r in rows
    ]
    widths = [max(len(row[i]) for row in table) for i in range(len(heads))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) for row in table]
    lines.insert(1, "  ".join("-" * w for w in widths))
    suite = results["suite"]
    lines.insert(
        0,
        f"suite {suite['name']} ({suite['episodes']} episodes, deadline "
        f"{suite.get('deadline_s', 5.0):g} s); {RANKING_RULE}",
    )
    for r in rows:
        if r["status"] != "ok":
            lines.append(f"FAILED {r['isolator']}: {r['error']}")
    line = genie_line(results)
    if line:
        lines.append(line)
    return "\n".join(lines)


def genie_line(results: dict) -> str | None:
    """One sentence on the suite's genie bound (not ranked), or None without one."""
    genie = results.get("bounds", {}).get("genie")
    if not genie:
        return None
    m = genie["metrics"]
    return (
        f"bound (not ranked): genie, the GLR that knows the fault's time profile, score "
        f"{_fmt(m['score'])}, balanced accuracy {_fmt(m['balanced_accuracy'])}"
    )


def _figure(width: float, height: float) -> tuple[Figure, FigureCanvasAgg]:
    fig = Figure(figsize=(width, height), dpi=90)
    return fig, FigureCanvasAgg(fig)


def _render(fig: Figure, fmt: str) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format=fmt, bbox_inches="tight")
    return buffer.getvalue()


def lorden_bound(
    env_kwargs: dict, magnitudes: dict[str, float], hours: np.ndarray, isolation: bool = False
) -> dict:
    """Quickest-detection lower bound on the delay, per component, against false alarms/hour.

    Page's CUSUM with threshold ``h`` has mean time to false alarm at least ``e^h`` samples and
    delay about ``h / KL`` samples (Lorden: no test does better to first order), with
    ``KL = 0.5 d' S^-1 d`` for the steady-state shift ``d`` of the sensed outputs caused by a
    bias of the given magnitude (actuators through the OP9 DC gain) in the white sensor noise
    ``S``. With ``isolation``, ``d`` is the part of that shift the nearest rival component
    cannot explain with any amplitude (the smallest divergence between the true hypothesis
    and its rivals): the bound on isolating, not only detecting. Process noise would only
    lengthen the delays, so these stay lower bounds; no rule declares within one sample, so
    the delays are floored at the sample time. Returns ``{component: delays_s}`` for
    false-alarm rates ``3600 / hours`` per hour; empty when the suite is noise free (the bound
    is then one sample).
    """
    config = EnvConfig.from_kwargs(**env_kwargs)
    sigma = np.asarray(config.noise.sensor)
    if not np.all(sigma > 0):
        return {}
    gain = dc_gain_op9()
    directions = np.hstack([gain, np.eye(3)]) / sigma[:, None]  # whitened unit-fault shifts
    h = np.log(hours * 3600.0 / config.dt)
    out = {}
    for k, component in enumerate(COMPONENTS):
        b = magnitudes.get(component)
        if not b:
            continue
        d = directions[:, k] * b
        if isolation:
            rivals = []
            for j in range(len(COMPONENTS)):
                if j != k:
                    r = directions[:, j]
                    rivals.append(d - r * (r @ d) / (r @ r))
            d = min(rivals, key=lambda r: float(r @ r))
        kl = 0.5 * float(d @ d)
        out[component] = (
            np.maximum(config.dt * h / kl, config.dt) if kl > 0 else np.full_like(h, np.inf)
        )
    return out


def _small_magnitudes(suite_episodes: list[dict] | None) -> dict[str, float]:
    """Per component, the 10th percentile of the suite's fault sizes: the noise-limited end,
    where the delay against the quickest-detection bound is the question."""
    sizes: dict[str, list[float]] = {}
    for episode in suite_episodes or []:
        for f in episode.get("options", {}).get("faults") or []:
            if "magnitude" in f:
                sizes.setdefault(f["component"], []).append(abs(f["magnitude"]))
    return {c: float(np.percentile(v, 10)) for c, v in sizes.items()}


#: What to read from each figure (the reports' captions).
CAPTIONS = {
    "confusion": "Confusion matrices in rank order. Rows: the true class (none, then the six "
    "components); columns: what the isolator declared; a declaration before onset sits in "
    "the none row. The darker the diagonal, the better; off-diagonal cells show which "
    "component is taken for which.",
    "recall": "Recall per class: the share of each class's episodes isolated correctly (none: "
    "fault-free episodes never declared). Look for the class an entry cannot see.",
    "delays": "Delay of correct isolations (declaration minus onset), in rank order; boxes: "
    "quartiles, whiskers: 1.5 interquartile ranges.",
    "false_alarms_vs_delay": "Each entry's median delay against its false alarms per hour of "
    "fault-free operation, beside the lower bounds at the suite's small faults (dashed: "
    "detection, dotted: isolation): no entry can sit left of its component's bound at its "
    "false-alarm rate.",
    "ba_vs_deadline": "Balanced accuracy counting only declarations within the deadline after "
    "onset, against the deadline; black dashes: the genie bound; the vertical line is the "
    "suite's deadline, where the score is read.",
    "recall_vs_snr": "Recall against the episode's isolation SNR (its true component's "
    "distance from the nearest rival, in noise standard deviations, within the deadline); "
    "the genie shows what was possible at each SNR.",
}


def make_plots(
    results: dict, suite_episodes: list[dict] | None = None, fmt: str = "png"
) -> dict[str, bytes]:
    """Plots (``fmt``: png or svg), entries in rank order: confusion matrices, recall per
    class, delays, false alarms against delay, balanced accuracy against deadline, recall
    against SNR; keys are ``<figure>.<fmt>`` (see :data:`CAPTIONS`)."""
    ok = {s: e for s, e in results["isolators"].items() if e.get("status") == "ok"}
    plots: dict[str, bytes] = {}
    if not ok:
        return plots
    names = [r["isolator"] for r in leaderboard_rows(results) if r["status"] == "ok"]
    styles = entry_styles(names)
    cols = min(3, len(names))
    rows = int(np.ceil(len(names) / cols))
    fig, _ = _figure(4.2 * cols, 3.8 * rows)
    for k, spec in enumerate(names):
        ax = fig.add_subplot(rows, cols, k + 1)
        confusion = np.asarray(ok[spec]["metrics"]["confusion"], dtype=float)
        share = confusion / np.maximum(confusion.sum(axis=1, keepdims=True), 1)
        ax.imshow(share, vmin=0, vmax=1, cmap="Blues")
        for i in range(7):
            for j in range(7):
                if confusion[i, j]:
                    ax.text(
                        j,
                        i,
                        int(confusion[i, j]),
                        ha="center",
                        va="center",
                        fontsize=6,
                        color="white" if share[i, j] > 0.5 else "black",
                    )
        ax.set_xticks(range(7), CLASSES, rotation=60, fontsize=7)
        ax.set_yticks(range(7), CLASSES, fontsize=7)
        ax.set_title(spec, fontsize=9)
        ax.set_xlabel("declared", fontsize=8)
        ax.set_ylabel("true", fontsize=8)
    fig.tight_layout()
    plots[f"confusion.{fmt}"] = _render(fig, fmt)

    fig, _ = _figure(9, 3.6)
    ax = fig.add_subplot(1, 1, 1)
    width = 0.8 / len(names)
    for k, spec in enumerate(names):
        recall = ok[spec]["metrics"]["recall"]
        values = [recall.get(c) if recall.get(c) is not None else 0.0 for c in CLASSES]
        ax.bar(
            np.arange(7) + (k - (len(names) - 1) / 2) * width,
            values,
            width,
            label=spec.lstrip("_"),
            color=styles[spec]["color"],
            hatch=("", "//", "..", "xx")[(k // 20) % 4],
        )
    ax.set_xticks(range(7), CLASSES)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("recall")
    if ax.get_legend_handles_labels()[0]:  # beside the bars, never over them
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    plots[f"recall.{fmt}"] = _render(fig, fmt)

    fig, _ = _figure(9, 3.6)
    ax = fig.add_subplot(1, 1, 1)
    delays = [
        [
            d
            for o, d in zip(ok[s]["episodes"]["outcome"], ok[s]["episodes"]["delay"], strict=True)
            if o == "correct" and d is not None
        ]
        or [np.nan]
        for s in names
    ]
    ax.boxplot(delays, showfliers=False)
    ax.set_xticks(range(1, len(names) + 1), names, rotation=20, fontsize=8)
    ax.set_ylabel("delay of correct isolations [s]")
    fig.tight_layout()
    plots[f"delays.{fmt}"] = _render(fig, fmt)

    fig, _ = _figure(7, 4.5)
    ax = fig.add_subplot(1, 1, 1)
    hours = np.logspace(-3, 3, 60)
    bound = lorden_bound(
        results["suite"]["env"]["kwargs"], _small_magnitudes(suite_episodes), hours
    )
    isolation = lorden_bound(
        results["suite"]["env"]["kwargs"], _small_magnitudes(suite_episodes), hours, isolation=True
    )
    for k, (component, delay) in enumerate(bound.items()):
        colour = f"C{k}"
        ax.plot(delay, 1.0 / hours, lw=0.8, ls="--", color=colour, label=f"detect {component}")
        if component in isolation:
            ax.plot(
                isolation[component],
                1.0 / hours,
                lw=0.8,
                ls=":",
                color=colour,
                label=f"isolate {component}",
            )
    for spec in names:
        m = ok[spec]["metrics"]
        rate = m["false_alarms_per_hour"]
        if m["median_delay_s"] is not None and rate is not None:
            style = styles[spec]
            ax.scatter(
                [m["median_delay_s"]],
                [max(rate, 1e-3)],
                s=40,
                label=spec.lstrip("_"),
                zorder=3,
                color=style["color"],
                marker=style["marker"],
            )
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("median detection delay [s]")
    ax.set_ylabel("false alarms per hour (0 drawn at 1e-3)")
    title = (
        "Lorden bounds (dashed: detect, dotted: isolate) at the suite's small faults"
        if bound
        else ("noise-free suite: the quickest-detection bound is zero")
    )
    ax.set_title(title, fontsize=9)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    plots[f"false_alarms_vs_delay.{fmt}"] = _render(fig, fmt)
    genie = results.get("bounds", {}).get("genie")

    fig, _ = _figure(8, 4.5)
    ax = fig.add_subplot(1, 1, 1)
    for spec in names:
        curve = np.array(ok[spec]["metrics"].get("ba_vs_deadline") or [[np.nan, np.nan]])
        ax.plot(curve[:, 0], curve[:, 1], label=spec, **styles[spec])
    if genie:
        curve = np.array(genie["metrics"]["ba_vs_deadline"])
        ax.plot(curve[:, 0], curve[:, 1], color="black", lw=2.0, ls="--", label="genie (bound)")
    deadline = results["suite"].get("deadline_s")
    if deadline:
        ax.axvline(deadline, color="grey", lw=0.8, ls=":")
    _curve_axes(ax, "deadline after onset [s]", "balanced accuracy within the deadline")
    plots[f"ba_vs_deadline.{fmt}"] = _render(fig, fmt)

    if genie:
        snr = episode_snr(genie["episodes"])
        faulty = np.isfinite(snr)
        if faulty.sum() >= 10:
            edges = np.unique(np.quantile(snr[faulty], np.linspace(0, 1, 9)))
            centres = np.sqrt(edges[:-1] * np.maximum(edges[1:], 1e-12))
            fig, _ = _figure(8, 4.5)
            ax = fig.add_subplot(1, 1, 1)
            for spec in [*names, "genie"]:
                episodes = genie["episodes"] if spec == "genie" else ok[spec]["episodes"]
                if len(episodes["outcome"]) != len(snr):
                    continue
                correct = np.array(episodes["outcome"]) == "correct"
                bins = np.clip(np.digitize(snr, edges[1:-1]), 0, len(centres) - 1)
                recall = [
                    correct[faulty & (bins == b)].mean() if np.any(faulty & (bins == b)) else np.nan
                    for b in range(len(centres))
                ]
                style = (
                    {"color": "black", "lw": 2.0, "ls": "--"} if spec == "genie" else styles[spec]
                )
                ax.plot(
                    centres, recall, label=spec if spec != "genie" else "genie (bound)", **style
                )
            _curve_axes(
                ax,
                "isolation SNR of the episode (true component against nearest rival)",
                "recall (correct isolations)",
            )
            plots[f"recall_vs_snr.{fmt}"] = _render(fig, fmt)
    return plots


def _curve_axes(ax: Any, xlabel: str, ylabel: str) -> None:
    """A rate (0-1) against a log-scaled abscissa, legend top left."""
    ax.set_xscale("log")
    ax.set_ylim(0, 1.02)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=6, ncol=2, loc="upper left")
    ax.figure.tight_layout()


#: Line styles and markers, combined so that 20+ entries stay distinct.
_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*", "<", ">")
_DASHES = ("-", "--", "-.", ":")


def entry_styles(names: list[str]) -> dict[str, dict]:
    """A colour, marker and dash per entry (tab20 colours, ten markers, four dashes)."""
    from matplotlib import colormaps

    colours = colormaps["tab20"].colors
    return {
        n: {
            "color": colours[k % 20],
            "marker": _MARKERS[k % len(_MARKERS)],
            "ls": _DASHES[(k // 10) % len(_DASHES)],
            "lw": 1.0,
            "ms": 3,
        }
        for k, n in enumerate(names)
    }


def _markdown_table(rows: list[dict]) -> str:
    heads = [h for _, h in COLUMNS]
    lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    for r in rows:
        if r["status"] == "ok":
            lines.append("| " + " | ".join(_fmt(r.get(k)) for k, _ in COLUMNS) + " |")
        else:
            lines.append(f"| failed | {r['isolator']} | {r['error']} |" + " |" * (len(heads) - 3))
    return "\n".join(lines)


def write_report(
    results: dict, out_dir: str | Path, suite_episodes: list[dict] | None = None
) -> list[Path]:
    """Write ``leaderboard.md``, ``leaderboard.html`` and the plots into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = leaderboard_rows(results)
    plots = make_plots(results, suite_episodes)
    written = []
    for name, data in plots.items():
        (out / name).write_bytes(data)
        written.append(out / name)
    suite = results["suite"]
    intro = (
        f"Suite **{suite['name']}**: {suite['episodes']} episodes, env "
        f"`{suite['env']['id']}` with kwargs `{suite['env']['kwargs']}`. fdigym "
        f"{results['fdigym_version']}, commit {results.get('commit') or 'unknown'}, "
        f"machine {results['machine']['cpu']} ({results['machine']['cores']} cores)."
    )
    md = ["# fdigym leaderboard", "", intro, "", RANKING_RULE, "", _markdown_table(rows), ""]
    line = genie_line(results)
    if line:
        md += [line[0].upper() + line[1:] + ".", ""]
    md += ["Rates are per episode; 95 % Wilson intervals and counts are in `results.json`.", ""]
    md += [f"![{n}]({n})" for n in plots]
    (out / "leaderboard.md").write_text("\n".join(md) + "\n")
    written.append(out / "leaderboard.md")
    svgs = make_plots(results, suite_episodes, fmt="svg")
    body = [
        f"<p>{html.escape(intro.replace('**', '').replace('`', ''))}</p>",
        f"<p><b>{html.escape(RANKING_RULE)}</b> Click a column's header to sort by it.</p>",
        _html_table(rows, genie_line(results)),
    ]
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
    numeric = {k for k, _ in COLUMNS} - {"isolator"}
    body, foot = [], []
    for r in rows:
        if r["status"] != "ok":
            error = html.escape(str(r["error"]))
            foot.append(
                f"<tr><td>failed</td><td>{html.escape(r['isolator'])}</td>"
                f"<td colspan='{len(COLUMNS) - 2}'>{error}</td></tr>"
            )
            continue
        cells = [
            html_page.cell(_fmt(r.get(k)), _finite(r.get(k)), k in numeric) for k, _ in COLUMNS
        ]
        body.append("<tr>" + "".join(cells) + "</tr>")
    if bound:
        foot.append(f"<tr><td colspan='{len(COLUMNS)}'>{html.escape(bound)}</td></tr>")
    return html_page.sortable_table("leaderboard", [h for _, h in COLUMNS], body, foot)


def _finite(value: Any) -> float | None:
    return float(value) if isinstance(value, (int, float)) and np.isfinite(value) else None


def _entry_details(results: dict, rows: list[dict]) -> str:
    """Per entry, in rank order: its confusion matrix and its recall per class."""
    parts = ["<h2>Entries</h2>"]
    for r in rows:
        if r["status"] != "ok":
            continue
        m = results["isolators"][r["isolator"]]["metrics"]
        head = "".join(f"<th>{html.escape(c)}</th>" for c in ("true \\ declared", *CLASSES))
        grid = "".join(
            "<tr><th>"
            + html.escape(c)
            + "</th>"
            + "".join(f"<td>{v}</td>" for v in m["confusion"][i])
            + "</tr>"
            for i, c in enumerate(CLASSES)
        )
        recall = "".join(f"<td>{html.escape(_fmt(m['recall'].get(c)))}</td>" for c in CLASSES)
        parts.append(
            f"<details><summary>{r['rank']}. {html.escape(r['isolator'])}: score "
            f"{_fmt(m.get('score'))}, balanced accuracy {_fmt(m['balanced_accuracy'])}</summary>"
            f"<table><tr>{head}</tr>{grid}</table><table><tr><th>recall</th>"
            + "".join(f"<th>{html.escape(c)}</th>" for c in CLASSES)
            + f"</tr><tr><th></th>{recall}</tr></table></details>"
        )
    return "".join(parts)


def board_rows(per_suite: dict[str, dict]) -> list[dict]:
    """The board over several suites' results: per entry its ``score`` on each suite and the
    worst of them (a suite where the entry failed counts as 0), ranked by that worst score."""
    names: list[str] = []
    for results in per_suite.values():
        names += [n for n in results["isolators"] if n not in names]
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
        values = [_number(v) for v in scores.values()]
        rows.append(
            {
                "isolator": name,
                "scores": scores,
                "worst": min(values),
                "mean": float(np.mean(values)),
                "failed": failed,
            }
        )
    rows.sort(key=lambda r: (-r["worst"], -r["mean"], r["isolator"]))
    for k, row in enumerate(rows, start=1):
        row["rank"] = k
    return rows


def board_text(per_suite: dict[str, dict]) -> str:
    """The board as a plain-text table for the terminal."""
    suites = list(per_suite)
    heads = ["#", "isolator", "worst", *suites]
    table = [heads] + [
        [
            str(r["rank"]),
            r["isolator"],
            _fmt(r["worst"]),
            *(_fmt(r["scores"][s]) if r["scores"][s] is not None else "FAILED" for s in suites),
        ]
        for r in board_rows(per_suite)
    ]
    widths = [max(len(row[i]) for row in table) for i in range(len(heads))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) for row in table]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return f"board of {len(suites)} suites (score per suite); {BOARD_RULE}\n" + "\n".join(lines)


def write_board(
    per_suite: dict[str, dict], out_dir: str | Path, pages: dict[str, str]
) -> list[Path]:
    """``leaderboard.md`` and ``leaderboard.html`` of the board, linking each suite's page
    (``pages[suite]``: its folder relative to ``out_dir``), and ``board.json``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = board_rows(per_suite)
    suites = list(per_suite)
    deadlines = {s: r["suite"].get("deadline_s", 5.0) for s, r in per_suite.items()}
    heads = ["rank", "isolator", "worst score", *(f"{s} score" for s in suites)]
    md = [
        "# fdigym board",
        "",
        BOARD_RULE,
        "",
        "Score: balanced accuracy with a correct declaration counted only within the "
        "suite's deadline of onset ("
        + ", ".join(f"{s}: {d:g} s" for s, d in deadlines.items())
        + ").",
        "",
        "| " + " | ".join(heads) + " |",
        "|" + "---|" * len(heads),
    ]
    for r in rows:
        cells = [str(r["rank"]), r["isolator"], _fmt(r["worst"])]
        cells += [_fmt(r["scores"][s]) if r["scores"][s] is not None else "failed" for s in suites]
        md.append("| " + " | ".join(cells) + " |")
    genie = [per_suite[s].get("bounds", {}).get("genie") for s in suites]
    if all(genie):
        scores = [g["metrics"]["score"] for g in genie]
        md.append(
            "| bound | genie (not ranked) | "
            + _fmt(min(scores))
            + " | "
            + " | ".join(_fmt(v) for v in scores)
            + " |"
        )
    md += ["", "Per-suite pages: " + ", ".join(f"[{s}]({pages[s]}/leaderboard.md)" for s in suites)]
    (out / "leaderboard.md").write_text("\n".join(md) + "\n")
    table_rows = []
    for r in rows:
        cells = [
            html_page.cell(str(r["rank"]), r["rank"], True),
            html_page.cell(r["isolator"]),
            html_page.cell(_fmt(r["worst"]), r["worst"], True),
        ]
        cells += [
            html_page.cell(
                _fmt(r["scores"][s]) if r["scores"][s] is not None else "failed",
                r["scores"][s],
                True,
            )
            for s in suites
        ]
        table_rows.append("<tr>" + "".join(cells) + "</tr>")
    foot = []
    if all(genie):
        values = "".join(f"<td>{_fmt(v)}</td>" for v in scores)
        foot.append(
            f"<tr><td>bound</td><td>genie (not ranked)</td><td>{_fmt(min(scores))}</td>"
            f"{values}</tr>"
        )
    links = " ".join(
        f"<a href='{html.escape(pages[s])}/leaderboard.html'>{html.escape(s)}</a>" for s in suites
    )
    page = html_page.page(
        "fdigym board",
        f"<p><b>{html.escape(BOARD_RULE)}</b> Click a column's header to sort by it.</p>"
        + html_page.sortable_table("board", heads, table_rows, foot)
        + f"<p>Per-suite pages: {links}</p>",
    )
    (out / "leaderboard.html").write_text(page)
    board = {
        "rule": BOARD_RULE,
        "suites": {s: {"deadline_s": deadlines[s], "page": pages[s]} for s in suites},
        "rows": rows,
    }
    (out / "board.json").write_text(json.dumps(board, indent=1))
    return [out / "leaderboard.md", out / "leaderboard.html", out / "board.json"]
