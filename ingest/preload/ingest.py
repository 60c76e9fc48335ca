"""Preload of ``dpp ingest``'s pool (see ingest.preload): the per-file task's imports and the chunk kernels."""

import contextlib

with contextlib.suppress(Exception):
    from ingest.executors import warm_up

    warm_up(0.0)
