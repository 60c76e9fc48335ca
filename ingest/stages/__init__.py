"""The stage runners over a dataset or a batch of recordings: ``dpp simulate``,
``dpp evaluate``, ``dpp estimate`` and ``dpp relabel`` (offline), ``dpp fit``. Each loads,
calls the pure algorithm in pipeline/ and saves; the algorithms live in pipeline/."""
