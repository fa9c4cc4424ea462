"""The paper's figures that fdigym is measured against: Tables 6.1-6.5 (angles in degrees;
rows the failed component, columns the reference directions WF36 STP48 A8 N2 N25 PS3; with
the GPV's magnitude where the paper gives one). The calibration targets
(:mod:`fdigym.envs.calibration`) and the reproduction report
(:mod:`fdigym.benchmarks.reproduce`) read them from here."""

from __future__ import annotations

import numpy as np

#: Table 6.1: angles between the reference directions.
TABLE_6_1 = np.array(
    [
        [0, 75, 53, 82, 55, 28],
        [75, 0, 78, 88, 28, 59],
        [53, 78, 0, 30, 80, 75],
        [82, 88, 30, 0, 75, 75],
        [55, 28, 80, 75, 0, 32],
        [28, 59, 75, 75, 32, 0],
    ],
    dtype=float,
)
#: Tables 6.2 and 6.3 (-5 % and -10 % biases): angles to each reference direction and |p|;
#: the actuator rows (the calibration targets) apart.
ACTUATORS_6_2 = {
    "WF36": ([0.4, 75.4, 52.3, 81.7, 55.0, 28.7], 1.3e-2),
    "STP48": ([74.5, 0.8, 77.1, 88.3, 27.6, 58.8], 1.4e-2),
    "A8": ([89.2, 73.4, 42.9, 15.1, 59.6, 63.0], 6.3e-3),
}
_SENSOR_6_2 = {
    "N2": ([82.0, 87.6, 30.5, 0.1, 74.7, 74.5], 2.3e-2),
    "N25": ([54.6, 27.6, 80.5, 74.7, 0.0, 32.5], 4.0e-2),
    "PS3": ([28.3, 59.0, 75.0, 74.6, 32.5, 0.0], 2.9e-2),
}
ACTUATORS_6_3 = {
    "WF36": ([0.8, 75.7, 52.1, 81.5, 55.4, 29.1], 2.7e-2),
    "STP48": ([75.7, 1.9, 77.0, 89.2, 29.2, 60.4], 2.7e-2),
    "A8": ([71.0, 61.8, 62.8, 33.8, 42.2, 43.7], 1.4e-2),
}
_SENSOR_6_3 = {
    "N2": ([82.0, 87.6, 30.5, 0.0, 74.7, 74.6], 4.7e-2),
    "N25": ([54.6, 27.6, 80.5, 74.7, 0.0, 32.5], 7.9e-2),
    "PS3": ([28.3, 59.0, 75.0, 74.6, 32.5, 0.0], 5.8e-2),
}
TABLE_6_2 = {**ACTUATORS_6_2, **_SENSOR_6_2}
TABLE_6_3 = {**ACTUATORS_6_3, **_SENSOR_6_3}
#: The paper's no-failure rows (fault-free GPV angles and magnitude) of Tables 6.2-6.3.
NO_FAILURE = ([34.5, 56.5, 80.3, 69.4, 29.1, 6.2], 2.7e-5)
#: Table 6.4: A8 bias angle to its own reference direction against the bias size.
TABLE_6_4 = {-0.01: 8.0, -0.02: 13.0, -0.05: 43.0, -0.10: 63.0}
#: Table 6.5: the diagonal design (-5 % biases).
TABLE_6_5 = {
    "WF36": ([3.4, 77.8, 50.7, 79.7, 57.9, 31.7], 1.0e-2),
    "STP48": ([70.4, 4.7, 75.7, 87.8, 23.7, 54.6], 1.4e-2),
    "A8": ([45.4, 75.5, 7.2, 37.7, 75.0, 67.8], 7.5e-3),
    "N2": ([81.8, 87.6, 30.3, 0.2, 74.8, 74.7], 2.3e-2),
    "N25": ([54.7, 27.5, 80.5, 74.7, 0.1, 32.6], 3.8e-2),
    "PS3": ([28.4, 59.0, 74.9, 74.7, 32.6, 0.1], 2.6e-2),
}
#: Table 6.5's no-failure row.
NO_FAILURE_6_5 = ([16.9, 87.9, 43.7, 70.1, 70.5, 45.1], 6.2e-5)
#: Table 6.5's actuator rows at their own reference direction (the calibration target).
TABLE_6_5_DIAGONAL = {c: TABLE_6_5[c][0][k] for k, c in enumerate(("WF36", "STP48", "A8"))}
