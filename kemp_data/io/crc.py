"""CRC-32C of a whole file from the CRCs of its consecutive pieces.

A file converted in pieces (several workers reading spans of one TFRecord file) still records the CRC-32C of
the whole file in the manifest: `crc32c_combine(crc(a), crc(b), len(b)) == crc(a + b)`. CRC is linear over
GF(2): appending `len(b)` zero bytes to `a` is a fixed linear map on the 32-bit register, applied here by
repeated squaring of the one-zero-bit operator (O(log len) 32x32 bit-matrix products).
"""

from __future__ import annotations

_POLY = 0x82F63B78  # Castagnoli polynomial, bit-reflected (the form CRC-32C is computed in)


def _times(matrix: list[int], vector: int) -> int:
    """matrix (32 columns, each a 32-bit int) times vector, over GF(2)."""
    out, i = 0, 0
    while vector:
        if vector & 1:
            out ^= matrix[i]
        vector >>= 1
        i += 1
    return out


def _square(matrix: list[int]) -> list[int]:
    return [_times(matrix, column) for column in matrix]


def crc32c_combine(crc_a: int, crc_b: int, len_b: int) -> int:
    """The CRC-32C of the concatenation a + b, given crc(a), crc(b) and the byte length of b."""
    if len_b < 0:
        raise ValueError(f"length must be >= 0, not {len_b}")
    if len_b == 0:
        return crc_a
    odd = [_POLY] + [1 << i for i in range(31)]  # the operator for one zero bit
    even = _square(odd)  # two zero bits
    odd = _square(even)  # four zero bits
    while True:  # apply len_b zero bytes: operators for 8, 16, 32, ... bits, used where len_b has a 1 bit
        even = _square(odd)
        if len_b & 1:
            crc_a = _times(even, crc_a)
        len_b >>= 1
        if not len_b:
            break
        odd = _square(even)
        if len_b & 1:
            crc_a = _times(odd, crc_a)
        len_b >>= 1
        if not len_b:
            break
    return crc_a ^ crc_b


def combine_hex(parts: list[tuple[str, int]]) -> str:
    """CRC-32C (8 hex digits) of consecutive pieces given as (crc hex, byte length), in file order."""
    crc = 0
    for hexdigest, length in parts:
        crc = crc32c_combine(crc, int(hexdigest, 16), length)
    return f"{crc:08x}"
