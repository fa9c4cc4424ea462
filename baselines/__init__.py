"""Fixed isolators: the GPS isolators of the paper and Kalman-filter baselines."""
