"""Preload of ``dpp estimate``'s and ``dpp relabel``'s pool (see ingest.preload): the stages' imports and
the re-estimation kernels (a small synthetic episode, ``ingest.stages.estimate.warm_up``)."""

import contextlib

with contextlib.suppress(Exception):
    import ingest.stages.relabel  # noqa: F401
    from ingest.stages.estimate import warm_up

    warm_up()
