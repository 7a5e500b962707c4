"""How long a classic CAN frame occupies the bus."""

from __future__ import annotations

from rig.errors import ConfigError


def frame_bits(dlc: int, extended: bool = False) -> int:
    """Bits on the wire for a data frame, worst-case bit stuffing, including the 3-bit IFS.

    Base frame: 44 + 8 n bits without stuffing (SOF, ID, RTR, IDE, r0, DLC, data, CRC, CRC
    delimiter, ACK, EOF), of which the 34 + 8 n from SOF to the CRC are stuffed, worst case one
    stuff bit per four after the first. Extended frames add 20 (64 + 8 n, 54 + 8 n stuffed).
    """
    if not 0 <= dlc <= 8:
        raise ConfigError(f"classic CAN data length must be 0..8, got {dlc}")
    fixed, stuffed = (64, 54) if extended else (44, 34)
    stuffed += 8 * dlc
    return fixed + 8 * dlc + (stuffed - 1) // 4 + 3


def transmission_ns(dlc: int, bitrate: int, extended: bool = False) -> int:
    """Time on the wire, ns, at ``bitrate`` bit/s (rounded up to a whole ns)."""
    if bitrate <= 0:
        raise ConfigError(f"bit rate must be positive, got {bitrate}")
    return -(-frame_bits(dlc, extended) * 1_000_000_000 // bitrate)


def transmission_table(bitrate: int) -> dict[tuple[int, bool], int]:
    """:func:`transmission_ns` of every (data length, extended) pair, for a per-frame lookup."""
    return {(dlc, ext): transmission_ns(dlc, bitrate, ext)
            for dlc in range(9) for ext in (False, True)}
