"""Leaderboard reports from ``results.json``: the terminal table, ``leaderboard.md``, a
self-contained ``leaderboard.html`` (images embedded, no external requests) and the plots.

Ranking rule of a suite: ``score`` (balanced accuracy at the suite's deadline, higher first),
then balanced accuracy without a deadline, then median delay of correct isolations (shorter
first; none counts as infinitely long), then name. The board over several suites ranks by the
worst of an entry's per-suite scores (:func:`board_rows`).
"""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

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
    ("rank", "rank"), ("isolator", "isolator"), ("score", "score"),
    ("balanced_accuracy", "bal. acc."), ("early_false_alarms", "early FA"),
    ("kappa", "kappa"), ("isolation_accuracy", "isolation acc."), ("a8_recall", "A8 recall"),
    ("false_alarm_rate", "false alarms / fault-free ep."), ("false_alarms_per_hour", "FA / h"),
    ("missed_detection_rate", "missed"), ("median_delay_s", "median delay s"),
    ("p95_delay_s", "p95 delay s"), ("us_per_engine_step", "us / engine-step"),
)  # fmt: skip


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
    ok.sort(key=lambda r: (-_number(r.get("score")), -_number(r["balanced_accuracy"]),
                           r["median_delay_s"] if r["median_delay_s"] is not None else np.inf,
                           r["isolator"]))  # fmt: skip
    for k, row in enumerate(ok, start=1):
        row["rank"] = k
    return ok + failed


def leaderboard_text(results: dict) -> str:
    """The leaderboard as a plain-text table for the terminal."""
    rows = leaderboard_rows(results)
    keys = ["rank", "isolator", "score", "balanced_accuracy", "a8_recall", "false_alarm_rate",
            "early_false_alarms", "missed_detection_rate", "median_delay_s",
            "us_per_engine_step"]  # fmt: skip
    heads = ["#", "isolator", "score", "bal.acc", "A8 rec", "FA rate", "early FA", "missed",
             "delay s", "us/st"]  # fmt: skip
    table = [heads] + [[_fmt(r.get(k)) if r["status"] == "ok" else
                        (r["isolator"] if k == "isolator" else ("FAILED" if k == "rank" else ""))
                        for k in keys] for r in rows]  # fmt: skip
    widths = [max(len(row[i]) for row in table) for i in range(len(heads))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) for row in table]
    lines.insert(1, "  ".join("-" * w for w in widths))
    suite = results["suite"]
    lines.insert(0, f"suite {suite['name']} ({suite['episodes']} episodes, deadline "
                    f"{suite.get('deadline_s', 5.0):g} s); {RANKING_RULE}")  # fmt: skip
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


def _png(fig: Figure) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", bbox_inches="tight")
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


def make_plots(results: dict, suite_episodes: list[dict] | None = None) -> dict[str, bytes]:
    """PNG plots: confusion matrices, recall per class, delays, false alarms against delay."""
    ok = {s: e for s, e in results["isolators"].items() if e.get("status") == "ok"}
    plots: dict[str, bytes] = {}
    if not ok:
        return plots
    names = list(ok)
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
                    ax.text(j, i, int(confusion[i, j]), ha="center", va="center", fontsize=6,
                            color="white" if share[i, j] > 0.5 else "black")  # fmt: skip
        ax.set_xticks(range(7), CLASSES, rotation=60, fontsize=7)
        ax.set_yticks(range(7), CLASSES, fontsize=7)
        ax.set_title(spec, fontsize=9)
        ax.set_xlabel("declared", fontsize=8)
        ax.set_ylabel("true", fontsize=8)
    fig.tight_layout()
    plots["confusion.png"] = _png(fig)

    fig, _ = _figure(9, 3.6)
    ax = fig.add_subplot(1, 1, 1)
    width = 0.8 / len(names)
    for k, spec in enumerate(names):
        recall = ok[spec]["metrics"]["recall"]
        values = [recall.get(c) if recall.get(c) is not None else 0.0 for c in CLASSES]
        ax.bar(
            np.arange(7) + (k - (len(names) - 1) / 2) * width, values, width, label=spec.lstrip("_")
        )
    ax.set_xticks(range(7), CLASSES)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("recall")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, ncol=min(len(names), 4), loc="lower right")
    fig.tight_layout()
    plots["recall.png"] = _png(fig)

    fig, _ = _figure(9, 3.6)
    ax = fig.add_subplot(1, 1, 1)
    delays = [[e["delay"] for e in ok[s]["episodes"] if e["outcome"] == "correct"
               and e["delay"] is not None] or [np.nan] for s in names]  # fmt: skip
    ax.boxplot(delays, showfliers=False)
    ax.set_xticks(range(1, len(names) + 1), names, rotation=20, fontsize=8)
    ax.set_ylabel("delay of correct isolations [s]")
    fig.tight_layout()
    plots["delays.png"] = _png(fig)

    fig, _ = _figure(7, 4.5)
    ax = fig.add_subplot(1, 1, 1)
    hours = np.logspace(-3, 3, 60)
    bound = lorden_bound(results["suite"]["env"]["kwargs"], _small_magnitudes(suite_episodes),
                         hours)  # fmt: skip
    isolation = lorden_bound(results["suite"]["env"]["kwargs"],
                             _small_magnitudes(suite_episodes), hours, isolation=True)  # fmt: skip
    for k, (component, delay) in enumerate(bound.items()):
        colour = f"C{k}"
        ax.plot(delay, 1.0 / hours, lw=0.8, ls="--", color=colour, label=f"detect {component}")
        if component in isolation:
            ax.plot(isolation[component], 1.0 / hours, lw=0.8, ls=":", color=colour,
                    label=f"isolate {component}")  # fmt: skip
    for spec in names:
        m = ok[spec]["metrics"]
        rate = m["false_alarms_per_hour"]
        if m["median_delay_s"] is not None and rate is not None:
            ax.scatter(
                [m["median_delay_s"]], [max(rate, 1e-3)], s=40, label=spec.lstrip("_"), zorder=3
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
    plots["false_alarms_vs_delay.png"] = _png(fig)
    genie = results.get("bounds", {}).get("genie")
    styles = entry_styles(names)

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
    ax.set_xscale("log")
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("deadline after onset [s]")
    ax.set_ylabel("balanced accuracy within the deadline")
    ax.legend(fontsize=6, ncol=2, loc="upper left")
    fig.tight_layout()
    plots["ba_vs_deadline.png"] = _png(fig)

    if genie:
        snr = np.array([np.nan if e["snr"] is None else e["snr"] for e in genie["episodes"]])
        faulty = np.isfinite(snr)
        if faulty.sum() >= 10:
            edges = np.unique(np.quantile(snr[faulty], np.linspace(0, 1, 9)))
            centres = np.sqrt(edges[:-1] * np.maximum(edges[1:], 1e-12))
            fig, _ = _figure(8, 4.5)
            ax = fig.add_subplot(1, 1, 1)
            for spec in [*names, "genie"]:
                episodes = genie["episodes"] if spec == "genie" else ok[spec]["episodes"]
                if len(episodes) != len(snr):
                    continue
                correct = np.array([e["outcome"] == "correct" for e in episodes])
                bins = np.clip(np.digitize(snr, edges[1:-1]), 0, len(centres) - 1)
                recall = [correct[faulty & (bins == b)].mean() if np.any(faulty & (bins == b))
                          else np.nan for b in range(len(centres))]  # fmt: skip
                style = ({"color": "black", "lw": 2.0, "ls": "--"} if spec == "genie"
                         else styles[spec])  # fmt: skip
                ax.plot(centres, recall, label=spec if spec != "genie" else "genie (bound)",
                        **style)  # fmt: skip
            ax.set_xscale("log")
            ax.set_ylim(0, 1.02)
            ax.set_xlabel("isolation SNR of the episode (true component against nearest rival)")
            ax.set_ylabel("recall (correct isolations)")
            ax.legend(fontsize=6, ncol=2, loc="upper left")
            fig.tight_layout()
            plots["recall_vs_snr.png"] = _png(fig)
    return plots


#: Line styles and markers, combined so that 20+ entries stay distinct.
_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*", "<", ">")
_DASHES = ("-", "--", "-.", ":")


def entry_styles(names: list[str]) -> dict[str, dict]:
    """A colour, marker and dash per entry (tab20 colours, ten markers, four dashes)."""
    from matplotlib import colormaps

    colours = colormaps["tab20"].colors
    return {n: {"color": colours[k % 20], "marker": _MARKERS[k % len(_MARKERS)],
                "ls": _DASHES[(k // 10) % len(_DASHES)], "lw": 1.0, "ms": 3}
            for k, n in enumerate(names)}  # fmt: skip


def _markdown_table(rows: list[dict]) -> str:
    heads = [h for _, h in COLUMNS]
    lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    for r in rows:
        if r["status"] == "ok":
            lines.append("| " + " | ".join(_fmt(r.get(k)) for k, _ in COLUMNS) + " |")
        else:
            lines.append(f"| failed | {r['isolator']} | {r['error']} |" + " |" * (len(heads) - 3))
    return "\n".join(lines)


def write_report(results: dict, out_dir: str | Path, suite_episodes: list[dict] | None = None
                 ) -> list[Path]:  # fmt: skip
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
    cells = "".join(f"<th>{html.escape(h)}</th>" for _, h in COLUMNS)
    body = []
    for r in rows:
        if r["status"] == "ok":
            body.append("<tr>" + "".join(f"<td>{html.escape(_fmt(r.get(k)))}</td>"
                                         for k, _ in COLUMNS) + "</tr>")  # fmt: skip
        else:
            body.append(
                f"<tr><td>failed</td><td>{html.escape(r['isolator'])}</td>"
                f"<td colspan='{len(COLUMNS) - 2}'>{html.escape(str(r['error']))}</td></tr>"
            )
    images = "".join(
        f"<figure><img alt='{html.escape(n)}' src='data:image/png;base64,"
        f"{base64.b64encode(d).decode()}'/><figcaption>{html.escape(n)}</figcaption></figure>"
        for n, d in plots.items()
    )  # fmt: skip
    page = (
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>fdigym leaderboard"
        "</title><style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}"
        "td,th{border:1px solid #bbb;padding:3px 6px;font-size:13px}img{max-width:100%}"
        "</style></head><body><h1>fdigym leaderboard</h1>"
        f"<p>{html.escape(intro.replace('**', '').replace('`', ''))}</p>"
        f"<p><b>{html.escape(RANKING_RULE)}</b></p><table><tr>{cells}</tr>{''.join(body)}"
        f"</table><p>{html.escape(genie_line(results) or '')}</p>{images}</body></html>"
    )
    (out / "leaderboard.html").write_text(page)
    written.append(out / "leaderboard.html")
    return written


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
        rows.append({"isolator": name, "scores": scores, "worst": min(values),
                     "mean": float(np.mean(values)), "failed": failed})  # fmt: skip
    rows.sort(key=lambda r: (-r["worst"], -r["mean"], r["isolator"]))
    for k, row in enumerate(rows, start=1):
        row["rank"] = k
    return rows


def board_text(per_suite: dict[str, dict]) -> str:
    """The board as a plain-text table for the terminal."""
    suites = list(per_suite)
    heads = ["#", "isolator", "worst", *suites]
    table = [heads] + [[str(r["rank"]), r["isolator"], _fmt(r["worst"]),
                        *(_fmt(r["scores"][s]) if r["scores"][s] is not None else "FAILED"
                          for s in suites)] for r in board_rows(per_suite)]  # fmt: skip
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
    md = ["# fdigym board", "", BOARD_RULE, "",
          "Score: balanced accuracy with a correct declaration counted only within the "
          "suite's deadline of onset (" + ", ".join(f"{s}: {d:g} s" for s, d in
                                                     deadlines.items()) + ").", "",
          "| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]  # fmt: skip
    for r in rows:
        cells = [str(r["rank"]), r["isolator"], _fmt(r["worst"])]
        cells += [_fmt(r["scores"][s]) if r["scores"][s] is not None else "failed" for s in suites]
        md.append("| " + " | ".join(cells) + " |")
    genie = [per_suite[s].get("bounds", {}).get("genie") for s in suites]
    if all(genie):
        scores = [g["metrics"]["score"] for g in genie]
        md.append("| bound | genie (not ranked) | " + _fmt(min(scores)) + " | "
                  + " | ".join(_fmt(v) for v in scores) + " |")  # fmt: skip
    md += ["", "Per-suite pages: " + ", ".join(f"[{s}]({pages[s]}/leaderboard.md)" for s in suites)]
    (out / "leaderboard.md").write_text("\n".join(md) + "\n")
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in (
            str(r["rank"]), r["isolator"], _fmt(r["worst"]),
            *(_fmt(r["scores"][s]) if r["scores"][s] is not None else "failed" for s in suites)))
        + "</tr>" for r in rows
    )  # fmt: skip
    links = " ".join(
        f"<a href='{html.escape(pages[s])}/leaderboard.html'>{html.escape(s)}</a>" for s in suites
    )
    page = (
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>fdigym board"
        "</title><style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}"
        "td,th{border:1px solid #bbb;padding:3px 6px;font-size:13px}</style></head><body>"
        f"<h1>fdigym board</h1><p><b>{html.escape(BOARD_RULE)}</b></p><table><tr>"
        + "".join(f"<th>{html.escape(h)}</th>" for h in heads)
        + f"</tr>{body}</table><p>Per-suite pages: {links}</p></body></html>"
    )
    (out / "leaderboard.html").write_text(page)
    board = {"rule": BOARD_RULE, "suites": {s: {"deadline_s": deadlines[s], "page": pages[s]}
                                           for s in suites}, "rows": rows}  # fmt: skip
    (out / "board.json").write_text(json.dumps(board, indent=1))
    return [out / "leaderboard.md", out / "leaderboard.html", out / "board.json"]
