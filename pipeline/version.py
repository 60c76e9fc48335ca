"""The version of dpp, spelled once. It sits in pipeline/, the bottom layer, so that every
layer (pipeline, ingest, reports, the command line) imports it downward; ``dpp.__version__``
re-exports it and pyproject.toml reads it from here (``[tool.setuptools.dynamic]``)."""

__version__ = "0.1.0"
