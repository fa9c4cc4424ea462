"""Fixed isolators: the GPS isolators of the paper and Kalman-filter baselines."""

#: The packages whose code a fixed isolator's calibration runs
#: (:func:`fdigym.isolation.calibrated`): the env and the fixed isolators.
CALIBRATION_CODE = ("fdigym.envs", "fdigym.baselines")
