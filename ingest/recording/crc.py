"""CRC-32 of the MCAP format (the zlib / ISO-HDLC polynomial) at the speed of the hardware.

``crc32(data, value=0)`` is ``zlib.crc32``'s function: the same results, the same running
value. It is ISA-L's (the ``isal`` package, a dependency: carry-less multiplication,
about 11 GB/s here against zlib 1.2.13's 3 GB/s), or zlib's where ``isal`` is not
installed. Both release the GIL, so the scanner's helper threads overlap the parsing.
Ingest computes it over every byte of a recording's data section and again over every
chunk's decompressed content, so it was a tenth of a file's CPU time with zlib's.
"""

from __future__ import annotations

import zlib

try:
    from isal.isal_zlib import crc32
    FAST = True
except ImportError:  # an environment installed before isal was a dependency: the same values, slower
    crc32 = zlib.crc32
    FAST = False


def implementation() -> str:
    """Which CRC-32 runs, for a benchmark's header (a figure from an environment without
    ``isal`` is then told apart)."""
    if not FAST:
        return f"zlib {zlib.ZLIB_RUNTIME_VERSION} (isal not installed)"
    import importlib.metadata
    return f"ISA-L (isal {importlib.metadata.version('isal')})"


__all__ = ["FAST", "crc32", "implementation"]
