"""``python -m fdigym``: the ``fdigym`` command line."""

import sys

from fdigym.benchmarks.cli import main

sys.exit(main())
