"""mpigran: clogging and internal avalanches in a 2D granular bin.

The pseudo-dynamics model of Manna and Herrmann: discs fall and roll in a
periodic bin, drain through a hole, clog with arches and flow again when an
arch is broken. See ``docs/model.md``.
"""

from .bin import Bin, InvariantError

__version__ = "0.1.0"
__all__ = ["Bin", "InvariantError", "__version__"]
