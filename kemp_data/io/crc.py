"""CRC-32C of a concatenation from the CRCs of its parts.

The TFRecord reader computes one CRC pass per payload and combines it into the running CRC of the file
(instead of checksumming every byte twice); a file cut into shards of record spans records each span's
CRC, and the spans' CRCs combine to the file's: `crc32c_combine(crc(a), crc(b), len(b)) == crc(a + b)`.
CRC is linear over GF(2): appending `len(b)` zero bytes to `a` is a fixed linear map on the 32-bit register;
the maps for 2^k zero bytes are built once by repeated squaring, and `len(b)`'s set bits pick which to apply.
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


_ZEROS_OPS: list[list[int]] = []  # _ZEROS_OPS[k]: the operator for appending 2^k zero bytes
_ZEROS_TABLES: list[tuple[list[int], ...]] = []  # _ZEROS_TABLES[k]: that operator as 4 byte tables (`_tables`)


def _tables(matrix: list[int]) -> tuple[list[int], ...]:
    """`matrix` as four 256-entry tables, one per byte of the vector: matrix times v is
    t[0][v & 255] ^ t[1][(v >> 8) & 255] ^ t[2][(v >> 16) & 255] ^ t[3][v >> 24], 4 lookups instead of up to 32
    column XORs (a combine costs ~4 us instead of ~50 in Python: once per record of a file's running CRC)."""
    out = []
    for j in range(4):
        t = [0] * 256
        for b in range(1, 256):
            low = (b & -b).bit_length() - 1  # the lowest set bit
            t[b] = t[b & (b - 1)] ^ matrix[8 * j + low]
        out.append(t)
    return tuple(out)


def _zeros_tables(k: int) -> tuple[list[int], ...]:
    while len(_ZEROS_TABLES) <= k:
        _ZEROS_TABLES.append(_tables(_zeros_op(len(_ZEROS_TABLES))))
    return _ZEROS_TABLES[k]


def _zeros_op(k: int) -> list[int]:
    if not _ZEROS_OPS:
        op = [_POLY] + [1 << i for i in range(31)]  # one zero bit
        for _ in range(3):  # 2, 4, 8 zero bits: one zero byte
            op = _square(op)
        _ZEROS_OPS.append(op)
    while len(_ZEROS_OPS) <= k:
        _ZEROS_OPS.append(_square(_ZEROS_OPS[-1]))
    return _ZEROS_OPS[k]


def crc32c_combine(crc_a: int, crc_b: int, len_b: int) -> int:
    """The CRC-32C of the concatenation a + b, given crc(a), crc(b) and the byte length of b.

    Costs one 32x32 bit-matrix product per set bit of `len_b`, as 4 table lookups (the operators and their
    tables are computed once), a few microseconds: far cheaper than a second pass over a megabyte.
    """
    if len_b < 0:
        raise ValueError(f"length must be >= 0, not {len_b}")
    k = 0
    while len_b:
        if len_b & 1:
            t0, t1, t2, t3 = _zeros_tables(k)
            crc_a = t0[crc_a & 255] ^ t1[(crc_a >> 8) & 255] ^ t2[(crc_a >> 16) & 255] ^ t3[crc_a >> 24]
        len_b >>= 1
        k += 1
    return crc_a ^ crc_b


def combine_hex(parts: list[tuple[str, int]]) -> str:
    """CRC-32C (8 hex digits) of consecutive parts given as (crc hex, byte length), in file order."""
    crc = 0
    for hexdigest, length in parts:
        crc = crc32c_combine(crc, int(hexdigest, 16), length)
    return f"{crc:08x}"
