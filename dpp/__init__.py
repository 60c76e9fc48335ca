"""dpp: dynamical pick-and-place toolkit."""

__version__ = "0.1.0"
