"""ingest.recording.crc: the CRC-32 ingest checks chunks and the data section with is
zlib's function, whichever implementation computes it."""

from __future__ import annotations

import importlib.metadata
import zlib

import numpy as np
import pytest

from ingest.recording import crc


def test_the_same_values_as_zlib_for_any_length_and_running_value():
    rng = np.random.default_rng(5)
    sizes = [0, 1, 2, 3, 7, 15, 16, 17, 31, 63, 64, 65, 255, 256, 4095, 4096, 4097, 65536 + 3, 465_000, 1 << 20]
    sizes += rng.integers(0, 200_000, 40).tolist()
    for n in sizes:
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        assert crc.crc32(data) == zlib.crc32(data), n
        start = int(rng.integers(0, 1 << 32))
        assert crc.crc32(data, start) == zlib.crc32(data, start), n
        assert crc.crc32(memoryview(data)) == zlib.crc32(data), n


def test_a_running_crc_over_pieces_is_the_crc_of_the_whole():
    rng = np.random.default_rng(6)
    data = rng.integers(0, 256, 3_000_000, dtype=np.uint8).tobytes()
    cuts = np.sort(rng.integers(0, len(data), 30))
    value = 0
    for a, b in zip([0, *cuts.tolist()], [*cuts.tolist(), len(data)]):
        value = crc.crc32(data[a:b], value)
    assert value == zlib.crc32(data)


def test_one_flipped_bit_changes_it():
    data = bytearray(np.random.default_rng(7).integers(0, 256, 500_000, dtype=np.uint8).tobytes())
    want = crc.crc32(bytes(data))
    for pos in (0, 1234, 250_000, len(data) - 1):
        data[pos] ^= 0x10
        assert crc.crc32(bytes(data)) != want
        data[pos] ^= 0x10


def test_the_fast_implementation_is_used_where_it_is_installed():
    """Skipped only where the isal distribution is absent: an installed isal that does not
    import (a broken wheel) fails here instead of falling back unnoticed (review14c 8)."""
    try:
        importlib.metadata.version("isal")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("isal is not installed: zlib's CRC is used (same values, slower)")
    from isal import isal_zlib
    assert crc.FAST and crc.crc32 is isal_zlib.crc32
