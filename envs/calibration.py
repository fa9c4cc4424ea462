"""Measure the surrogate's calibration targets (C1, C3-C6 of the design notes,
docs/DESIGN.md) from the static steady-state GPV of the paper's GE-21 design: the figures
the README and the closing notes quote, next to the paper's."""

from __future__ import annotations

import numpy as np

from fdigym.envs import ge21
from fdigym.envs.gps_design import REFERENCE_DIRECTIONS, steady_state_gpv
from fdigym.envs.paper_tables import ACTUATORS_6_2, ACTUATORS_6_3, TABLE_6_4, TABLE_6_5_DIAGONAL
from fdigym.parity import line_angles


def static_gpv(operating_point: float, component: str, magnitude: float) -> np.ndarray:
    """Steady-state GPV (3,) of a constant actuator bias on the surrogate, open loop."""
    p = ge21.SurrogateParameters.at(operating_point)
    u = np.zeros((1, 3))
    u[0, ge21.ACTUATORS.index(component)] = magnitude
    y = ge21.outputs(p, ge21.steady_state(p, u), u)
    return steady_state_gpv(y, np.zeros((1, 3)))[0]


def jacobian_error(step: float = 1e-5) -> float:
    """Largest |central-difference Jacobian at the OP9 trim - Table 3.2| (target C1)."""
    p = ge21.SurrogateParameters.at(ge21.OP_MAX)
    x0 = ge21.steady_state(p, np.zeros((1, 3)))
    table = np.block([[ge21.A_OP9, ge21.B_OP9], [ge21.C_OP9, ge21.E_OP9]])
    got = np.empty_like(table)
    for k in range(5):
        dx, du = np.zeros((1, 2)), np.zeros((1, 3))
        (dx if k < 2 else du)[0, k % 2 if k < 2 else k - 2] = step
        plus = np.r_[ge21.state_derivative(p, x0 + dx, du)[0], ge21.outputs(p, x0 + dx, du)[0]]
        minus = np.r_[ge21.state_derivative(p, x0 - dx, -du)[0], ge21.outputs(p, x0 - dx, -du)[0]]
        got[:, k] = (plus - minus) / (2 * step)
    return float(np.abs(got - table).max())


def _row(target: str, case: str, paper: float, value: float, tolerance: float) -> dict:
    return {
        "target": target,
        "case": case,
        "paper": paper,
        "fdigym": float(value),
        "tolerance": tolerance,
    }


def calibration_report() -> list[dict]:
    """One row per calibration figure: target id, case, paper value, fdigym value, tolerance."""
    rows = [_row("C1", "max |Jacobian - Table 3.2| at OP9", 0.0, jacobian_error(), 1e-6)]
    for table, magnitude, name in ((ACTUATORS_6_2, -0.05, "6.2"), (ACTUATORS_6_3, -0.10, "6.3")):
        for component in ("WF36", "STP48"):
            angles = np.degrees(
                line_angles(static_gpv(9.0, component, magnitude), REFERENCE_DIRECTIONS)
            )
            worst = int(np.argmax(np.abs(angles - table[component][0])))
            case = f"Table {name} {component}: worst column {ge21.COMPONENTS[worst]}"
            rows.append(_row("C3", case, table[component][0][worst], angles[worst], 2.0))
    for magnitude, paper in TABLE_6_4.items():
        angle = np.degrees(line_angles(static_gpv(9.0, "A8", magnitude), REFERENCE_DIRECTIONS))[2]
        rows.append(
            _row("C4", f"A8 bias {magnitude:+.0%} at OP9, angle to B_n^3", paper, angle, 8.0)
        )
    for component, paper in TABLE_6_5_DIAGONAL.items():
        angle = np.degrees(line_angles(static_gpv(8.5, component, -0.05), REFERENCE_DIRECTIONS))
        value = angle[ge21.COMPONENTS.index(component)]
        rows.append(_row("C5", f"{component} -5 % at OP8.5, diagonal angle", paper, value, 3.0))
    for table, magnitude, name in ((ACTUATORS_6_2, -0.05, "6.2"), (ACTUATORS_6_3, -0.10, "6.3")):
        for component in ("WF36", "STP48", "A8"):
            size = float(np.linalg.norm(static_gpv(9.0, component, magnitude)))
            case = f"Table {name} {component} |p| (factor)"
            rows.append(_row("C6", case, table[component][1], size, 2.0))
    for row in rows:
        if row["target"] == "C6":
            ratio = row["fdigym"] / row["paper"]
            row["met"] = bool(1 / row["tolerance"] < ratio < row["tolerance"])
        else:
            row["met"] = bool(abs(row["fdigym"] - row["paper"]) <= row["tolerance"])
    return rows
