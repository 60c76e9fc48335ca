"""Modules a forkserver imports before it forks a stage's pool workers (``LocalExecutor(preload=...)``,
ingest.executors): importing one imports the stage's task code and loads its compiled kernels' cache,
so every worker forked after it starts warm. None starts a Python thread (nothing is decoded, read or
written; the idle pools the libraries' imports create, OpenBLAS's and jemalloc's, have fork handlers), and
none raises
(a warm-up that fails leaves the workers to load what they need themselves, as spawned ones do)."""

INGEST = ("ingest.preload.ingest",)  # dpp ingest's pool
STAGES = ("ingest.preload.estimate",)  # dpp estimate's and dpp relabel's pool
