"""dpp.pipeline: the domain model and offline stages. Pure computation, no file I/O."""
