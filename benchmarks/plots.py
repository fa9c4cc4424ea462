"""The figures of a suite's report, one function per figure, entries in rank order, and the
quickest-detection (Lorden) bounds drawn beside the entries."""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from fdigym.benchmarks.causal_limit import CAUSAL_LIMITS
from fdigym.benchmarks.cells import plain
from fdigym.benchmarks.limit import LIMIT
from fdigym.benchmarks.scoring import usable_bound
from fdigym.benchmarks.snr import episode_snr
from fdigym.envs.core import Episode
from fdigym.envs.ge21 import COMPONENTS, dc_gain_op9
from fdigym.envs.ge21_env import EnvConfig
from fdigym.envs.task import Task
from fdigym.isolation import Family
from fdigym.metrics import CLASSES


def new_figure(width: float, height: float) -> tuple[Figure, FigureCanvasAgg]:
    """A figure of the reports' size and resolution, with its canvas."""
    fig = Figure(figsize=(width, height), dpi=90)
    return fig, FigureCanvasAgg(fig)


def family_of(entry: dict) -> str:
    """An entry's family (:class:`~fdigym.isolation.Family`) as its run recorded it."""
    return (entry.get("about") or {}).get("family", Family.UNSTATED.value)


def family_axes(
    ok: dict[str, dict], names: list[str], panel_width: float, height: float
) -> tuple[Figure, list[tuple[str, list[str], Any]]]:
    """A figure of small multiples: one panel per family among ``names`` (in
    :class:`~fdigym.isolation.Family` order, entries in rank order within it), sharing the
    vertical axis: the figure and ``(family, entries, axes)`` per panel."""
    members: dict[str, list[str]] = {}
    for name in names:
        members.setdefault(family_of(ok[name]), []).append(name)
    families = [f.value for f in Family if f.value in members]
    fig, _ = new_figure(panel_width * len(families), height)
    axes = fig.subplots(1, len(families), sharey=True, squeeze=False)[0]
    return fig, [(f, members[f], ax) for f, ax in zip(families, axes, strict=True)]


def render(fig: Figure, fmt: str) -> bytes:
    """A figure as ``fmt`` (png or svg) bytes."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format=fmt, bbox_inches="tight")
    return buffer.getvalue()


def lorden_bound(
    config: EnvConfig, magnitudes: dict[str, float], hours: np.ndarray, isolation: bool = False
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


def _small_magnitudes(suite_episodes: Sequence[Episode] | None) -> dict[str, float]:
    """Per component, the 10th percentile of the suite's fault sizes: the noise-limited end,
    where the delay against the quickest-detection bound is the question."""
    sizes: dict[str, list[float]] = {}
    for episode in suite_episodes or []:
        for f in episode.faults:
            if f.magnitude is not None:
                sizes.setdefault(f.component, []).append(abs(f.magnitude))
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
    "onset, against the deadline; the vertical line is the suite's deadline, where the score "
    "is read, and where limit decides (the star); the causal references' curves dashed "
    "(causal-limit) and dotted (causal-limit@profile).",
    "recall_vs_snr": "Recall against the episode's isolation SNR (its true component's "
    "distance from the nearest rival, in noise standard deviations, within the deadline); "
    "black dashes: the limit, what was possible at each SNR.",
}


def make_plots(
    results: dict,
    names: list[str],
    suite_episodes: Sequence[Episode] | None = None,
    fmt: str = "png",
) -> dict[str, bytes]:
    """Plots (``fmt``: png or svg) of the entries ``names`` in that order (rank order):
    confusion matrices, recall per class, delays, false alarms against delay, balanced
    accuracy against deadline, recall against SNR; keys are ``<figure>.<fmt>`` (see
    :data:`CAPTIONS`)."""
    ok = {s: e for s, e in results["isolators"].items() if e.get("status") == "ok"}
    names = [n for n in names if n in ok]
    if not names:
        return {}
    styles = entry_styles(names)
    figures = {
        "confusion": confusion_figure(ok, names),
        "recall": recall_figure(ok, names),
        "delays": delay_figure(ok, names),
        "false_alarms_vs_delay": false_alarm_figure(results, ok, names, styles, suite_episodes),
        "ba_vs_deadline": deadline_figure(results, ok, names),
        "recall_vs_snr": snr_figure(results, ok, names),
    }
    return {f"{name}.{fmt}": render(fig, fmt) for name, fig in figures.items() if fig is not None}


def confusion_figure(ok: dict[str, dict], names: list[str]) -> Figure:
    """Confusion matrices, one panel per entry, counts written in the cells."""
    cols = min(3, len(names))
    rows = int(np.ceil(len(names) / cols))
    fig, _ = new_figure(4.2 * cols, 3.8 * rows)
    for k, spec in enumerate(names):
        ax = fig.add_subplot(rows, cols, k + 1)
        confusion = np.asarray(ok[spec]["metrics"]["confusion"], dtype=float)
        share = confusion / np.maximum(confusion.sum(axis=1, keepdims=True), 1)
        ax.imshow(share, vmin=0, vmax=1, cmap="Blues")
        for i, j in zip(*np.nonzero(confusion), strict=True):
            colour = "white" if share[i, j] > 0.5 else "black"
            ax.text(j, i, int(confusion[i, j]), ha="center", va="center", fontsize=6, color=colour)
        ax.set_xticks(range(7), CLASSES, rotation=60, fontsize=7)
        ax.set_yticks(range(7), CLASSES, fontsize=7)
        ax.set_title(plain(spec), fontsize=9)
        ax.set_xlabel("declared", fontsize=8)
        ax.set_ylabel("true", fontsize=8)
    fig.tight_layout()
    return fig


def recall_figure(ok: dict[str, dict], names: list[str]) -> Figure:
    """Recall per class, bars grouped by class, a panel per family."""
    fig, panels = family_axes(ok, names, 4.5, 3.6)
    for family, members, ax in panels:
        styles = entry_styles(members)
        width = 0.8 / len(members)
        for k, spec in enumerate(members):
            recall = ok[spec]["metrics"]["recall"]
            values = [recall.get(c) if recall.get(c) is not None else 0.0 for c in CLASSES]
            ax.bar(
                np.arange(7) + (k - (len(members) - 1) / 2) * width,
                values,
                width,
                label=plain(spec).lstrip("_"),
                color=styles[spec]["color"],
            )
        ax.set_xticks(range(7), CLASSES, rotation=60, fontsize=7)
        ax.set_ylim(0, 1.05)
        ax.set_title(family, fontsize=9)
        ax.legend(fontsize=6, loc="lower left")
    panels[0][2].set_ylabel("recall")
    fig.tight_layout()
    return fig


def delay_figure(ok: dict[str, dict], names: list[str]) -> Figure:
    """Box plots of the delays of correct isolations."""
    fig, _ = new_figure(9, 3.6)
    ax = fig.add_subplot(1, 1, 1)
    delays = []
    for s in names:
        episodes = ok[s]["episodes"]
        pairs = zip(episodes["outcome"], episodes["delay"], strict=True)
        delays.append([d for o, d in pairs if o == "correct" and d is not None] or [np.nan])
    ax.boxplot(delays, showfliers=False)
    ax.set_xticks(range(1, len(names) + 1), names, rotation=20, fontsize=8)
    ax.set_ylabel("delay of correct isolations [s]")
    fig.tight_layout()
    return fig


def false_alarm_figure(
    results: dict,
    ok: dict[str, dict],
    names: list[str],
    styles: dict[str, dict],
    suite_episodes: Sequence[Episode] | None,
) -> Figure:
    """Median delay against false alarms per hour, beside the Lorden bounds."""
    fig, _ = new_figure(7, 4.5)
    ax = fig.add_subplot(1, 1, 1)
    hours = np.logspace(-3, 3, 60)
    config = Task(results["suite"]["env"]["kwargs"]).config
    small = _small_magnitudes(suite_episodes)
    bound = lorden_bound(config, small, hours)
    isolation = lorden_bound(config, small, hours, isolation=True)
    for k, (component, delay) in enumerate(bound.items()):
        ax.plot(delay, 1.0 / hours, lw=0.8, ls="--", color=f"C{k}", label=f"detect {component}")
        if component in isolation:
            ax.plot(
                isolation[component],
                1.0 / hours,
                lw=0.8,
                ls=":",
                color=f"C{k}",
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
                label=plain(spec).lstrip("_"),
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
    return fig


def deadline_figure(results: dict, ok: dict[str, dict], names: list[str]) -> Figure:
    """Balanced accuracy within a deadline against the deadline, a panel per family, with
    the limits at the suite's deadline (where they decide) in each."""
    fig, panels = family_axes(ok, names, 4.5, 4.0)
    deadline = results["suite"]["deadline_s"]
    for family, members, ax in panels:
        styles = entry_styles(members)
        for spec in members:
            curve = np.array(ok[spec]["metrics"].get("ba_vs_deadline") or [[np.nan, np.nan]])
            ax.plot(curve[:, 0], curve[:, 1], label=plain(spec), **styles[spec])
        if deadline:
            ax.axvline(deadline, color="grey", lw=0.8, ls=":")
            bound = usable_bound(results, LIMIT)
            if bound:
                score = bound["metrics"]["score"]
                ax.plot([deadline], [score], marker="*", ms=12, color="black", ls="", label=LIMIT)
        for name, style in zip(CAUSAL_LIMITS, ("--", ":"), strict=True):
            bound = usable_bound(results, name)
            curve = (bound or {}).get("metrics", {}).get("ba_vs_deadline")
            if curve:
                curve = np.array(curve)
                ax.plot(curve[:, 0], curve[:, 1], color="black", ls=style, lw=1.2, label=name)
        ax.set_title(family, fontsize=9)
        curve_axes(ax, "deadline after onset [s]", "balanced accuracy within the deadline")
    return fig


def snr_figure(results: dict, ok: dict[str, dict], names: list[str]) -> Figure | None:
    """Recall against the episode's isolation SNR in octiles, a panel per family, with the
    limit's in each; None without the limit or with fewer than 10 faulty episodes."""
    limit = usable_bound(results, "limit")
    if not limit:
        return None
    snr = episode_snr(limit["episodes"])
    faulty = np.isfinite(snr)
    if faulty.sum() < 10:
        return None
    edges = np.unique(np.quantile(snr[faulty], np.linspace(0, 1, 9)))
    centres = np.sqrt(edges[:-1] * np.maximum(edges[1:], 1e-12))
    bins = np.clip(np.digitize(snr, edges[1:-1]), 0, len(centres) - 1)
    fig, panels = family_axes(ok, names, 4.5, 4.0)
    limit_style = {"color": "black", "lw": 2.0, "ls": "--"}
    for family, members, ax in panels:
        styles = {**entry_styles(members), "limit": limit_style}
        for spec in [*members, "limit"]:
            episodes = limit["episodes"] if spec == "limit" else ok[spec]["episodes"]
            if len(episodes["outcome"]) != len(snr):
                continue
            correct = np.array(episodes["outcome"]) == "correct"
            recall = [
                correct[faulty & (bins == b)].mean() if np.any(faulty & (bins == b)) else np.nan
                for b in range(len(centres))
            ]
            ax.plot(centres, recall, label=plain(spec), **styles[spec])
        ax.set_title(family, fontsize=9)
        curve_axes(
            ax,
            "isolation SNR (true component against nearest rival)",
            "recall (correct isolations)",
        )
    return fig


def curve_axes(ax: Any, xlabel: str, ylabel: str) -> None:
    """A rate (0-1) against a log-scaled abscissa, legend top left."""
    ax.set_xscale("log")
    ax.set_ylim(0, 1.02)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=6, ncol=2, loc="upper left")
    ax.figure.tight_layout()


#: Line styles and markers, combined so that 20+ entries stay distinct.
_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*", "<", ">")
_DASHES = ("-", "--", "-.", ":")


def entry_styles(names: list[str]) -> dict[str, dict]:
    """A colour, marker and dash per entry (tab10 colours for up to ten entries, as in a
    family's panel; else tab20; ten markers, four dashes)."""
    from matplotlib import colormaps

    colours = colormaps["tab10" if len(names) <= 10 else "tab20"].colors
    return {
        n: {
            "color": colours[k % len(colours)],
            "marker": _MARKERS[k % len(_MARKERS)],
            "ls": _DASHES[(k // 10) % len(_DASHES)],
            "lw": 1.0,
            "ms": 3,
        }
        for k, n in enumerate(names)
    }


#: Colours of the families on the board's figures.
FAMILY_COLORS = {
    Family.MODEL_BASED.value: "tab:blue",
    Family.LEARNED.value: "tab:orange",
    Family.RL.value: "tab:green",
    Family.UNSTATED.value: "tab:grey",
}


def cost_figure(rows: Sequence[dict]) -> Figure | None:
    """Each entry's worst per-suite score against its cost per engine-step (log scale),
    coloured by family, labelled by name; None without an entry that has both."""
    points = [
        r
        for r in rows
        if isinstance(r.get("us_per_engine_step"), (int, float))
        and r["us_per_engine_step"] > 0
        and isinstance(r.get("worst"), (int, float))
    ]
    if not points:
        return None
    fig, _ = new_figure(7.5, 4.2)
    ax = fig.subplots()
    for family, color in FAMILY_COLORS.items():
        members = [r for r in points if r["about"]["family"] == family]
        if members:
            ax.scatter(
                [r["us_per_engine_step"] for r in members],
                [r["worst"] for r in members],
                color=color,
                label=family,
                s=22,
            )
    for r in points:
        ax.annotate(
            plain(r["name"]),
            (r["us_per_engine_step"], r["worst"]),
            fontsize=6,
            xytext=(3, 2),
            textcoords="offset points",
        )
    ax.set_xscale("log")
    ax.set_xlabel("cost [us per engine-step]")
    ax.set_ylabel("worst per-suite score")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def suite_scores_figure(
    scores: dict[str, dict[str, tuple[float, float, float]]],
    order: Sequence[str],
    references: dict[str, dict[str, float]],
) -> Figure | None:
    """Small multiples, a panel per suite: each entry's score with its 95 % interval
    (``scores[suite][entry] = (score, low, high)``), entries in board ``order`` top down, and
    the references' scores (``references[name][suite]``) as vertical lines."""
    if not scores or not order:
        return None
    suites = list(scores)
    fig, _ = new_figure(2.6 * len(suites) + 1.6, 0.22 * len(order) + 1.2)
    axes = fig.subplots(1, len(suites), sharey=True, squeeze=False)[0]
    y = np.arange(len(order))[::-1]
    styles = dict(zip(references, ("-", "--", ":"), strict=False))
    for ax, suite in zip(axes, suites, strict=True):
        for k, name in enumerate(order):
            found = scores[suite].get(name)
            if found is None:
                continue
            score, low, high = found
            ax.errorbar(
                [score], [y[k]], xerr=[[score - low], [high - score]], fmt="o", ms=3, color="k"
            )
        for name, style in styles.items():
            if suite in references[name]:
                ax.axvline(references[name][suite], color="grey", ls=style, lw=1, label=name)
        ax.set_title(suite, fontsize=9)
        ax.set_xlim(0, 1.02)
        ax.grid(alpha=0.3, axis="x")
    axes[0].set_yticks(y)
    axes[0].set_yticklabels([plain(n) for n in order], fontsize=7)
    axes[-1].legend(fontsize=6, loc="lower left")
    fig.tight_layout()
    return fig


def learning_curve_figure(curves: dict[str, list[dict]]) -> Figure | None:
    """RL training curves, one line per agent: the mean training return (in the agent's
    training protocol, with exploration) and the validation balanced accuracy against
    decisions."""
    curves = {name: points for name, points in curves.items() if points}
    if not curves:
        return None
    fig, _ = new_figure(9.0, 3.4)
    ret, ba = fig.subplots(1, 2)
    for name, points in curves.items():
        steps = [p["timesteps"] for p in points]
        returns = [np.nan if p["mean_return"] is None else p["mean_return"] for p in points]
        ret.plot(steps, returns, marker="o", ms=3, label=plain(name))
        ba.plot(
            steps, [p["balanced_accuracy"] for p in points], marker="o", ms=3, label=plain(name)
        )
    ret.set_xlabel("decisions")
    ret.set_ylabel("mean training return")
    ba.set_xlabel("decisions")
    ba.set_ylabel("validation balanced accuracy")
    ba.set_ylim(0, 1.02)
    for ax in (ret, ba):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig
