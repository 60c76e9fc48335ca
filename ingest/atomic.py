"""Atomic file writes: every writer of dpp goes through here.

A file is written under a hidden temporary name beside its final name (same folder, so
the rename cannot cross file systems), flushed and fsynced, then renamed over the final
name: a reader sees the old file or the new one, never a part, and a writer killed half
way leaves only a hidden ``.*.tmp`` file that the next write of the same name ignores. The
temporary name carries the host, the pid and a random suffix, so two processes (or two
machines sharing the folder) never write the same temporary file.

- ``write_bytes(path, data)``, ``write_text(path, text)``: a whole file at once;
  ``update_text(path, text)``: the same, unless the file already holds exactly that text;
- ``write_parquet(table, path)``: a pyarrow Table (zstd);
- ``replacing(path)``: a context manager giving the temporary path for a writer that makes
  the file itself (e.g. a Rerun recording stream); renamed on success, removed on error.
"""

from __future__ import annotations

import contextlib
import os
import socket
import uuid
from typing import Callable, Iterator

import pyarrow as pa
import pyarrow.parquet as pq


def host_token() -> str:
    """This machine's name with characters other than letters and digits replaced by '_'."""
    return "".join(c if c.isalnum() else "_" for c in socket.gethostname()) or "host"


def unique_token() -> str:
    """host-pid-random: unique among the writers that share a folder."""
    return f"{host_token()}-{os.getpid()}-{uuid.uuid4().hex[:8]}"


def temporary_name(path: str | os.PathLike) -> str:
    """The hidden temporary name beside ``path`` that a write of it uses."""
    folder, name = os.path.split(os.fspath(path))
    return os.path.join(folder, f".{name}.{unique_token()}.tmp")


def fsync(path: str | os.PathLike) -> None:
    """Flush the file at ``path`` to the disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def replacing(path: str | os.PathLike, same: Callable[[str, str], bool] | None = None) -> Iterator[str]:
    """Yield a temporary path beside ``path``; when the block ends normally the file
    written there is fsynced and renamed over ``path``, otherwise it is removed.
    ``same(old, new)``: when ``path`` exists and it says the two files hold the same
    content, the new file is removed instead and ``path`` stays as it was (a re-run that
    makes the same result writes nothing, for formats whose bytes carry a clock)."""
    tmp = temporary_name(path)
    try:
        yield tmp
        if same is not None and os.path.isfile(path) and same(os.fspath(path), tmp):
            os.remove(tmp)
            return
        fsync(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)
        raise


def write_bytes(path: str | os.PathLike, data: bytes) -> str:
    """Write ``data`` to ``path`` atomically; returns the path."""
    with replacing(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
    return os.fspath(path)


def write_text(path: str | os.PathLike, text: str) -> str:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns the path."""
    return write_bytes(path, text.encode("utf-8"))


def holds(path: str | os.PathLike, data: bytes) -> bool:
    """Whether the file at ``path`` holds exactly ``data`` (False when there is none)."""
    try:
        if os.path.getsize(path) != len(data):
            return False
        with open(path, "rb") as f:
            return f.read() == data
    except OSError:
        return False


def update_text(path: str | os.PathLike, text: str) -> bool:
    """Write ``text`` (UTF-8) to ``path`` atomically unless the file already holds exactly
    it (then nothing is written, its mtime stays): a re-run that computes the same result
    writes nothing. Returns whether it wrote."""
    data = text.encode("utf-8")
    if holds(path, data):
        return False
    write_bytes(path, data)
    return True


def write_parquet(table: pa.Table, path: str | os.PathLike) -> str:
    """Write ``table`` (zstd) to ``path`` atomically; returns the path."""
    with replacing(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")
    return os.fspath(path)


__all__ = ["fsync", "host_token", "replacing", "temporary_name", "unique_token", "write_bytes", "write_parquet", "write_text"]
