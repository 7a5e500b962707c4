"""The CRC-32 of MCAP's chunks, data section and summary (the zlib polynomial and numbers).

ISA-L's (``isal``: carry-less multiplication) takes 7.7 us for 64 KiB here, zlib's 33 us: a
logged 10 s episode checksums 6.8 MB (every chunk's records and every byte of the data
section), 3.4 ms of its 120 with zlib's. zlib's stays the fallback where isal has no wheel;
tests/rig/logs/test_crc.py holds the two to the same numbers.
"""

from __future__ import annotations

from zlib import crc32 as zlib_crc32

try:
    from isal.isal_zlib import crc32
except ImportError:  # no isal wheel for this platform: the same numbers, 4x the time
    crc32 = zlib_crc32

__all__ = ["crc32", "zlib_crc32"]
