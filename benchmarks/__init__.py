"""The top floor: suites, the harness, reports, speed benchmarks and the fdigym command line."""
