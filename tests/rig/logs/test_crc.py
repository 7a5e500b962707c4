"""The writer's CRC-32 (ISA-L's where isal is installed) gives zlib's numbers, which MCAP's
readers check (mcap's StreamReader computes them with zlib: tests/rig/logs/test_mcap_log.py)."""

from __future__ import annotations

import random

import pytest

from rig.logs import crc


@pytest.mark.parametrize("size", [0, 1, 7, 8, 63, 4096, 65_536, 1_048_579])
def test_the_crc_is_zlibs_for_every_length_and_start_value(size: int) -> None:
    rng = random.Random(size)
    data = rng.randbytes(size)
    for start in (0, 1, 0xFFFFFFFF, rng.getrandbits(32)):
        assert crc.crc32(data, start) == crc.zlib_crc32(data, start), (size, start)
    assert crc.crc32(memoryview(data)) == crc.zlib_crc32(data)
    # chained over pieces, as the writer does for the data section
    pieces = [data[i:i + 1000] for i in range(0, size, 1000)]
    value = 0
    for piece in pieces:
        value = crc.crc32(piece, value)
    assert value == crc.zlib_crc32(data)


def test_isal_is_the_crc_in_use_where_it_is_installed() -> None:
    isal_zlib = pytest.importorskip("isal.isal_zlib")
    assert crc.crc32 is isal_zlib.crc32
