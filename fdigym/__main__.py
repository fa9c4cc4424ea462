"""``python -m fdigym``: the ``fdigym`` command line."""

import sys

from fdigym.benchmarks.cli import main

if __name__ == "__main__":  # worker processes import this module too: they must not rerun it
    sys.exit(main())
