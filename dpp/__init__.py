"""dpp: dynamical pick-and-place toolkit."""

from pipeline.version import __version__

__all__ = ["__version__"]
