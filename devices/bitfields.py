"""The Rift's packed sensor vectors: three 21-bit two's-complement integers in 8 bytes.

Bit layout, most significant bit first (OpenHMD ``drv_oculus_rift/packet.c`` and LibOVR 0.2
``OVR_SensorImpl.cpp`` describe the same layout):

- x: byte 0, byte 1 and the top 5 bits of byte 2 (bits 63..43 of the big-endian 64-bit word);
- y: the low 3 bits of byte 2, bytes 3 and 4, the top 2 bits of byte 5 (bits 42..22);
- z: the low 6 bits of byte 5, byte 6 and the top 7 bits of byte 7 (bits 21..1);
- the lowest bit of byte 7 is unused.

Values are raw counts (the report parsers scale them to SI units).
"""

from __future__ import annotations

__all__ = ["unpack_triple", "pack_triple", "INT21_MIN", "INT21_MAX"]

INT21_MIN = -(1 << 20)
"""Smallest 21-bit two's-complement value, -1048576."""
INT21_MAX = (1 << 20) - 1
"""Largest 21-bit two's-complement value, 1048575."""

_MASK21 = (1 << 21) - 1
_SIGN21 = 1 << 20


def unpack_triple(data: bytes, offset: int = 0) -> tuple[int, int, int]:
    """Decode the three signed 21-bit integers packed in ``data[offset:offset + 8]``.

    The caller guarantees that eight bytes are there (the report parsers check lengths).
    """
    word = int.from_bytes(data[offset:offset + 8], "big")
    x = word >> 43
    y = (word >> 22) & _MASK21
    z = (word >> 1) & _MASK21
    # Sign extension by subtracting 2**21 when the 21-bit sign bit is set.
    return (x - ((x & _SIGN21) << 1), y - ((y & _SIGN21) << 1), z - ((z & _SIGN21) << 1))


def pack_triple(x: int, y: int, z: int) -> bytes:
    """Pack three signed 21-bit integers into 8 bytes (the inverse of :func:`unpack_triple`).

    Raises ValueError for a value outside [INT21_MIN, INT21_MAX]. Used by benchmarks and
    tools that synthesise reports; the tests check decoding with an encoder of their own.
    """
    for v in (x, y, z):
        if not INT21_MIN <= v <= INT21_MAX:
            raise ValueError(f"{v} does not fit in 21 signed bits")
    word = ((x & _MASK21) << 43) | ((y & _MASK21) << 22) | ((z & _MASK21) << 1)
    return word.to_bytes(8, "big")
