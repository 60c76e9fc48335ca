"""recover removes the temporary files a dead process of this host left in a dataset, in both
of the forms the writers name them (review13b 1: the empty files' atomic-write temporaries
were never recognised, and open_dataset now writes 16 of them side by side)."""
from __future__ import annotations

import os
import subprocess
import sys

from ingest import manifest as mf
from ingest.folder import open_dataset, recover


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_a_dead_processes_temporaries_of_both_forms_are_removed_and_a_live_ones_kept(tmp_path):
    root = open_dataset(str(tmp_path / "ds"))
    me, dead, live = mf.host_token(), _dead_pid(), os.getpid()
    folder = os.path.join(root, "joints")
    names = {
        f".joints.{me}-{dead}-abcd1234.parquet.tmp": False,   # a run's rows (ingest.rows.temp_name)
        f".empty.parquet.{me}-{dead}-abcd1234.tmp": False,    # an atomic write (atomic.temporary_name)
        f".empty.parquet.{me}-{live}-abcd1234.tmp": True,     # a live process's: kept
        f".joints.otherhost-{dead}-abcd1234.parquet.tmp": True,  # another host's: kept
    }
    for name in names:
        open(os.path.join(folder, name), "wb").close()
    done = recover(root, mf.load_state(root))
    left = set(os.listdir(folder))
    assert {n for n, keep in names.items() if keep} <= left
    assert not {n for n, keep in names.items() if not keep} & left
    assert done["removed_temps"] == 2
