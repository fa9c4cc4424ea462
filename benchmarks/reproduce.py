"""The paper-reproduction report: Tables 6.1-6.5 computed by fdigym next to the paper's values
with the differences, and time histories in the style of Figs. 6.1-6.6, as markdown and HTML.

Every fdigym figure is measured here, on the surrogate engine in the paper's conditions (open
loop, noise free, faults ramped in over 1 s from t = 1 s, read at t = 10 s).
"""

from __future__ import annotations

import base64
import html
import io
import json
import sys
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from fdigym import PAPER_KWARGS
from fdigym.envs import gps_design
from fdigym.envs.ge21 import COMPONENTS
from fdigym.envs.ge21_env import GE21Env, simulate_observations
from fdigym.envs.paper_tables import (
    NO_FAILURE,
    NO_FAILURE_6_5,
    TABLE_6_1,
    TABLE_6_2,
    TABLE_6_3,
    TABLE_6_4,
    TABLE_6_5,
)
from fdigym.faults import Fault
from fdigym.parity import line_angles

PAPER_ENV = {k: v for k, v in PAPER_KWARGS.items() if k != "fault_distribution"}


def steady_state_gpvs(faults: list[list[dict]], operating_point: float) -> np.ndarray:
    """GPV ``(n, 3)`` at t = 10 s of paper-condition episodes with the given fault lists."""
    obs = simulate_observations(
        len(faults),
        seed=0,
        obs_mode="gpv",
        options=[{"operating_point": operating_point, "faults": f} for f in faults],
        **PAPER_ENV,
    )
    return obs[:, -1, :3].astype(float)


def paper_ramp(component: str, magnitude: float) -> list[dict]:
    """The fault list of Sec. 6.3: a ramp to ``magnitude`` over 1 s from t = 1 s."""
    return [
        {
            "component": component,
            "shape": "ramp",
            "magnitude": magnitude,
            "onset": 1.0,
            "ramp_time": 1.0,
        }
    ]


def table_6_1() -> list[dict]:
    """Analytic angles between the reference directions, next to Table 6.1."""
    R = gps_design.REFERENCE_DIRECTIONS
    ours = np.degrees(line_angles(R.T, R))
    return [
        {"row": c, "paper": TABLE_6_1[i].tolist(), "fdigym": ours[i].tolist()}
        for i, c in enumerate(COMPONENTS)
    ]


def bias_table(magnitude: float, operating_point: float, paper: dict) -> list[dict]:
    """Steady-state angles and magnitudes of -x % ramp biases, next to the paper's table."""
    p = steady_state_gpvs([paper_ramp(c, magnitude) for c in COMPONENTS] + [[]], operating_point)
    angles = np.degrees(line_angles(p, gps_design.REFERENCE_DIRECTIONS))
    norms = np.linalg.norm(p, axis=1)
    no_fault = NO_FAILURE if operating_point == 9.0 else NO_FAILURE_6_5
    rows = [
        {
            "row": "NO FAILURE",
            "paper": no_fault[0],
            "fdigym": None,
            "paper_magnitude": no_fault[1],
            "fdigym_magnitude": float(norms[-1]),
        }
    ]
    for i, c in enumerate(COMPONENTS):
        rows.append(
            {
                "row": c,
                "paper": paper[c][0],
                "fdigym": angles[i].tolist(),
                "paper_magnitude": paper[c][1],
                "fdigym_magnitude": float(norms[i]),
            }
        )
    return rows


def table_6_4() -> list[dict]:
    """A8 bias angle to its own reference direction against its size, next to Table 6.4."""
    sizes = sorted(TABLE_6_4)
    p = steady_state_gpvs([paper_ramp("A8", m) for m in sizes], 9.0)
    angles = np.degrees(line_angles(p, gps_design.REFERENCE_DIRECTIONS))[:, 2]
    return [
        {"row": f"{m:+.0%}", "paper": [TABLE_6_4[m]], "fdigym": [float(a)]}
        for m, a in zip(sizes, angles, strict=True)
    ]


FIGURES = {
    "fig_6_1.png": (
        "Fig. 6.1: -10 % bias, actuator 1 (WF36)",
        "lines",
        {"component": "WF36", "shape": "ramp", "magnitude": -0.10, "onset": 1.0, "ramp_time": 1.0},
        10.0,
    ),
    "fig_6_2.png": (
        "Fig. 6.2: slow -10 % ramp over 20 s, actuator 3 (A8)",
        "lines",
        {"component": "A8", "shape": "ramp", "magnitude": -0.10, "onset": 1.0, "ramp_time": 20.0},
        25.0,
    ),
    "fig_6_3.png": (
        "Fig. 6.3: 10 % sine, actuator 1 (WF36)",
        "lines",
        {"component": "WF36", "shape": "sine", "magnitude": 0.10, "onset": 1.0, "period": 2.0},
        10.0,
    ),
    "fig_6_4.png": (
        "Fig. 6.4: 10 % sine, sensor 1 (N2), steady-state directions",
        "lines",
        {"component": "N2", "shape": "sine", "magnitude": 0.10, "onset": 1.0, "period": 2.0},
        10.0,
    ),
    "fig_6_5.png": (
        "Fig. 6.5: 10 % sine, actuator 3 (A8)",
        "lines",
        {"component": "A8", "shape": "sine", "magnitude": 0.10, "onset": 1.0, "period": 2.0},
        10.0,
    ),
    "fig_6_6.png": (
        "Fig. 6.6: 10 % sine, sensor 1 (N2), sensor-plane projection",
        "planes",
        {"component": "N2", "shape": "sine", "magnitude": 0.10, "onset": 1.0, "period": 2.0},
        10.0,
    ),
}


def figure(title: str, angles: str, fault: dict, seconds: float) -> bytes:
    """Time histories of the fault, the GPV magnitude and the angles (PNG bytes)."""
    env = GE21Env(obs_mode="gpv", **{**PAPER_ENV, "episode_seconds": seconds})
    obs, _ = env.reset(seed=0, options={"operating_point": 9.0, "faults": [fault]})
    rows = [obs]
    for _ in range(env.config.max_steps):
        obs, *_ = env.step(0)
        rows.append(obs)
    gpv = np.array(rows, dtype=float)
    t = np.arange(len(gpv)) * env.config.dt
    k = COMPONENTS.index(fault["component"])
    signal = Fault.from_dict(fault, COMPONENTS).apply(t, np.zeros_like(t))
    fig = Figure(figsize=(8, 4.2), dpi=90)
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(2, 2)
    ax = fig.add_subplot(grid[0, 0])
    ax.plot(t, 100 * signal)
    ax.set_ylabel(f"{COMPONENTS[k]} error [%]")
    ax = fig.add_subplot(grid[1, 0])
    ax.semilogy(t, np.maximum(gpv[:, 3], 1e-9))
    ax.set_ylabel("GPV magnitude")
    ax.set_xlabel("t [s]")
    ax = fig.add_subplot(grid[:, 1])
    labels = list(COMPONENTS)
    series = np.degrees(gpv[:, 4:10])
    if angles == "planes":
        series[:, 3:5] = np.degrees(gpv[:, 10:12])
        labels[3:5] = ["N2 plane", "N25 plane"]
    for j in range(6):
        ax.plot(t, series[:, j], label=labels[j], lw=1)
    ax.set_ylim(0, 90)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("angle [deg]")
    ax.legend(fontsize=7, loc="upper right")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    return buffer.getvalue()


def _cell(ours: float | None, paper: float) -> str:
    if ours is None:
        return f"{paper:.1f} / -"
    return f"{paper:.1f} / {ours:.1f} ({ours - paper:+.1f})"


def _table(title: str, rows: list[dict], columns: list[str], magnitudes: bool) -> list[tuple]:
    heads = ["failure", *columns] + (["GPV magnitude: paper / fdigym"] if magnitudes else [])
    body = []
    for r in rows:
        ours = r["fdigym"] or [None] * len(r["paper"])
        cells = [_cell(o, p) for o, p in zip(ours, r["paper"], strict=True)]
        if magnitudes:
            cells.append(f"{r['paper_magnitude']:.1e} / {r['fdigym_magnitude']:.1e}")
        body.append([r["row"], *cells])
    return [
        ("h3", title),
        ("p", "Each cell: paper / fdigym (difference), degrees."),
        ("table", heads, body),
    ]


def _markdown(blocks: list[tuple]) -> str:
    lines = []
    for block in blocks:
        kind = block[0]
        if kind == "h1":
            lines += [f"# {block[1]}", ""]
        elif kind == "h3":
            lines += [f"### {block[1]}", ""]
        elif kind == "p":
            lines += [block[1], ""]
        elif kind == "table":
            lines += ["| " + " | ".join(block[1]) + " |", "|" + "---|" * len(block[1])]
            lines += ["| " + " | ".join(row) + " |" for row in block[2]] + [""]
        elif kind == "img":
            lines += [f"![{block[2]}]({block[1]})", ""]
    return "\n".join(lines)


def _html(blocks: list[tuple], images: dict[str, bytes]) -> str:
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>fdigym "
        "reproduction</title><style>body{font-family:sans-serif;margin:2em}"
        "table{border-collapse:collapse}td,th{border:1px solid #bbb;padding:2px 5px;"
        "font-size:12px}img{max-width:100%}</style></head><body>"
    ]
    for block in blocks:
        kind = block[0]
        if kind in ("h1", "h3", "p"):
            parts.append(f"<{kind}>{html.escape(block[1])}</{kind}>")
        elif kind == "table":
            head = "".join(f"<th>{html.escape(h)}</th>" for h in block[1])
            rows = "".join(
                "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>"
                for row in block[2]
            )
            parts.append(f"<table><tr>{head}</tr>{rows}</table>")
        elif kind == "img":
            data = base64.b64encode(images[block[1]]).decode()
            parts.append(
                f"<figure><img alt='{html.escape(block[2])}' src='data:image/png;"
                f"base64,{data}'/><figcaption>{html.escape(block[2])}</figcaption>"
                "</figure>"
            )
    return "".join(parts) + "</body></html>"


def write_reproduction(out_dir: str | Path, what: str = "all", page: bool = True) -> list[Path]:
    """Write ``reproduce.md``, ``reproduce.json``, the figures and, with ``page``, the
    self-contained ``reproduce.html``; ``what`` is ``all``, ``tables`` or ``figures``."""
    if what not in ("all", "tables", "figures"):
        raise ValueError(f"reproduce {what!r}: use all, tables or figures")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    blocks: list[tuple] = [
        ("h1", "fdigym: reproduction of the paper's Sec. 6"),
        (
            "p",
            "Surrogate GE-21 engine, paper conditions: open loop, noise free, OP9 (Table "
            "6.5: OP 8.5), faults ramped in over 1 s from t = 1 s, read at t = 10 s. "
            "fdigym's fault-free GPV is exactly zero (the surrogate sits at its trim), so "
            "its no-failure angles are undefined.",
        ),
    ]
    tables: dict[str, dict] = {}
    if what in ("all", "tables"):
        for title, rows, cols, magnitudes in _table_specs():
            blocks += _table(title, rows, cols, magnitudes)
            tables[title] = {
                "columns": cols,
                "units": "degrees",
                "rows": [_json_row(r) for r in rows],
            }
    written, images = [], {}
    if what in ("all", "figures"):
        for name, (title, angles, fault, seconds) in FIGURES.items():
            images[name] = figure(title, angles, fault, seconds)
            (out / name).write_bytes(images[name])
            written.append(out / name)
            blocks.append(("img", name, title))
    (out / "reproduce.md").write_text(_markdown(blocks))
    written.append(out / "reproduce.md")
    if page:
        (out / "reproduce.html").write_text(_html(blocks, images))
        written.append(out / "reproduce.html")
    figures = {name: {"title": FIGURES[name][0], "path": name} for name in images}
    (out / "reproduce.json").write_text(
        json.dumps({"schema": "fdigym.reproduce/1", "tables": tables, "figures": figures}, indent=1)
    )
    return [*written, out / "reproduce.json"]


def _table_specs() -> list[tuple[str, list[dict], list[str], bool]]:
    """Title, rows, columns and whether rows carry fault magnitudes, of Tables 6.1-6.5."""
    columns = list(COMPONENTS)
    return [
        ("Table 6.1: analytic angles between reference directions", table_6_1(), columns, False),
        ("Table 6.2: -5 % ramp failures, OP9", bias_table(-0.05, 9.0, TABLE_6_2), columns, True),
        ("Table 6.3: -10 % ramp failures, OP9", bias_table(-0.10, 9.0, TABLE_6_3), columns, True),
        (
            "Table 6.4: A8 bias, angle to its reference direction",
            table_6_4(),
            ["angle to B_n^3"],
            False,
        ),
        (
            "Table 6.5: -5 % ramp failures, halfway between OP8 and OP9",
            bias_table(-0.05, 8.5, TABLE_6_5),
            columns,
            True,
        ),
    ]


def _json_row(row: dict) -> dict:
    """A table row for ``reproduce.json``: paper and fdigym values and their differences
    (``None`` where fdigym has no value, as for the no-failure angles)."""
    paper, ours = list(row["paper"]), row["fdigym"]
    out = {
        "row": row["row"],
        "paper": paper,
        "fdigym": ours,
        "difference": None if ours is None else [o - p for o, p in zip(ours, paper, strict=True)],
    }
    if "paper_magnitude" in row:
        out.update(paper_magnitude=row["paper_magnitude"], fdigym_magnitude=row["fdigym_magnitude"])
    return out


if __name__ == "__main__":  # the docs' page: python -m fdigym.benchmarks.reproduce docs/reproduce
    for path in write_reproduction(sys.argv[1], page=False):
        print(path)
