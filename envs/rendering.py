"""Frames of the GE-21 env in the style of the paper's Fig. 6.1: the fault signal, the GPV
magnitude and the six GPV/reference-direction angles over time."""

from __future__ import annotations

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from fdigym.envs.ge21 import COMPONENTS


def render_history(history: np.ndarray, faults: list[dict]) -> np.ndarray:
    """An ``uint8 (H, W, 3)`` frame from rows ``[t, fault signals (6), gpv features (12)]``."""
    t = history[:, 0]
    effect, gpv = history[:, 1:7], history[:, 7:]
    fig = Figure(figsize=(8, 4.5), dpi=80)
    canvas = FigureCanvasAgg(fig)
    grid = fig.add_gridspec(2, 2)
    ax_fault, ax_norm = fig.add_subplot(grid[0, 0]), fig.add_subplot(grid[1, 0])
    ax_angles = fig.add_subplot(grid[:, 1])
    faulty = sorted({COMPONENTS.index(f["component"]) for f in faults})
    for k in faulty or range(6):
        ax_fault.plot(t, effect[:, k], label=COMPONENTS[k])
    ax_fault.set_ylabel("fault signal [p.u.]")
    ax_fault.legend(loc="best", fontsize=7)
    title = ", ".join(f"{f['shape']} {f['component']}" for f in faults) or "no fault"
    ax_fault.set_title(title, fontsize=9)
    ax_norm.semilogy(t, np.maximum(gpv[:, 3], 1e-12))
    ax_norm.set_ylabel("GPV magnitude")
    ax_norm.set_xlabel("t [s]")
    for k in range(6):
        ax_angles.plot(t, np.degrees(gpv[:, 4 + k]), label=COMPONENTS[k])
    ax_angles.set_ylim(0, 90)
    ax_angles.set_ylabel("angle to reference direction [deg]")
    ax_angles.set_xlabel("t [s]")
    ax_angles.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[:, :, :3].copy()
