"""Probe evidence on disk (benchmarks/bench_domainfit.py ``--save-probes`` / ``--load-probes``).

One ``.npz`` file (numpy's zip of arrays, read without pickle) holds, for each behaviour,
its probes and its fresh probes (pipeline.domainfit.BehaviourProbes: features, success, the
counts of drawn episodes that are no evidence, a containing behaviour's chain successes and
paths, the probed box, the seed) and a ``meta`` dict of the run that drew them (deployment,
config, probe count, seed, ...), stored as JSON text. Loading checks the file's format
version; the caller compares ``meta`` with its own arguments. Written atomically
(ingest.atomic). A file that is missing, damaged or not a probe file raises
``ProbeFileError`` naming the file and what was found.
"""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np

from pipeline.domainfit import BehaviourProbes

FORMAT = "dpp.probes/1"
_COUNTS = ("n_unsafe", "n_lockon_lost", "n_never_ran", "n_in_target", "n_not_handed")


class ProbeFileError(ValueError):
    """A probe file that cannot be read: the message names the file, what was expected and
    what was found."""


def _arrays(prefix: str, p: BehaviourProbes) -> dict[str, np.ndarray]:
    out = {f"{prefix}.features": np.asarray(p.features, dtype=float).reshape(-1, 3),
           f"{prefix}.success": np.asarray(p.success, dtype=bool),
           f"{prefix}.counts": np.array([getattr(p, k) for k in _COUNTS], dtype=np.int64),
           f"{prefix}.probed": np.array(p.probed, dtype=float),
           f"{prefix}.seed": np.array([-1 if p.seed is None else p.seed], dtype=np.int64)}
    if p.chain_success is not None:
        out[f"{prefix}.chain_success"] = np.asarray(p.chain_success, dtype=bool)
    if p.path_upper is not None:
        out[f"{prefix}.path_upper"] = np.asarray(p.path_upper, dtype=float).reshape(-1, 3)
    return out


def _probes(name: str, prefix: str, z) -> BehaviourProbes:
    counts = z[f"{prefix}.counts"].tolist()
    seed = int(z[f"{prefix}.seed"][0])
    return BehaviourProbes(name, z[f"{prefix}.features"], z[f"{prefix}.success"],
                           **dict(zip(_COUNTS, (int(c) for c in counts))),
                           chain_success=z[f"{prefix}.chain_success"] if f"{prefix}.chain_success" in z else None,
                           path_upper=z[f"{prefix}.path_upper"] if f"{prefix}.path_upper" in z else None,
                           probed=tuple(float(v) for v in z[f"{prefix}.probed"]), seed=None if seed < 0 else seed)


def probes_bytes(runs: dict[str, tuple[BehaviourProbes, BehaviourProbes]], meta: dict) -> bytes:
    """The .npz bytes of ``runs`` (behaviour name -> (probes, fresh probes)) and ``meta``."""
    arrays = {"format": np.array(FORMAT), "meta": np.array(json.dumps(meta, sort_keys=True)),
              "names": np.array(list(runs), dtype=str)}
    for i, (probes, fresh) in enumerate(runs.values()):
        arrays.update(_arrays(f"{i}.probes", probes))
        arrays.update(_arrays(f"{i}.fresh", fresh))
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def save_probes(path, runs: dict[str, tuple[BehaviourProbes, BehaviourProbes]], meta: dict) -> str:
    """Write ``runs`` and ``meta`` to ``path`` (atomically); returns the path."""
    from .atomic import write_bytes
    return write_bytes(path, probes_bytes(runs, meta))


def load_probes(path) -> tuple[dict[str, tuple[BehaviourProbes, BehaviourProbes]], dict]:
    """(runs, meta) as save_probes wrote them; ProbeFileError for a file that is missing,
    damaged or of another format."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if "format" not in z or str(z["format"]) != FORMAT:
                got = str(z["format"]) if "format" in z else "no format entry"
                raise ProbeFileError(f"{path}: expected a probe file of format {FORMAT}, got {got}")
            meta = json.loads(str(z["meta"]))
            names = [str(n) for n in z["names"]]
            runs = {n: (_probes(n, f"{i}.probes", z), _probes(n, f"{i}.fresh", z)) for i, n in enumerate(names)}
    except ProbeFileError:
        raise
    except FileNotFoundError:
        raise ProbeFileError(f"{path}: no such probe file") from None
    except (OSError, EOFError, zipfile.BadZipFile, KeyError, IndexError, TypeError, ValueError) as exc:
        # (a bare .npy gives an array, no context manager: a TypeError here)
        raise ProbeFileError(f"{path}: expected a probe file ({FORMAT}, an .npz archive), could not read it: "
                             f"{type(exc).__name__}: {exc}") from None
    return runs, meta


__all__ = ["FORMAT", "ProbeFileError", "load_probes", "probes_bytes", "save_probes"]
