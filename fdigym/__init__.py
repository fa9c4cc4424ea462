"""fdigym: a Gymnasium benchmark for fault detection and isolation in GE-21 engine control.

Importing ``fdigym`` imports no subpackage.
"""

from fdigym._version import __version__

__all__ = ["__version__"]
