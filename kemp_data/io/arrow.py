"""numpy arrays of Arrow arrays and back, without pyarrow's pandas import.

pyarrow's `Array.to_numpy` (and `np.asarray` of an Arrow array), and `pa.array` of anything, import pandas the
first time they run in a process where pandas is installed (to ask whether the input is a pandas object):
~0.23 s that no kemp command otherwise needs, in kemp-score's main process on the path every other step
waits for (docs/benchmarks.md, "No pandas").
`to_numpy` reads a numeric or boolean array without nulls from its buffers instead, with the same values and
dtype as ``Array.to_numpy(zero_copy_only=False)``: a read-only view for numbers (as pyarrow returns), a new
array for booleans (bit-packed in Arrow). `from_numpy` builds numbers, booleans and strings from buffers the
same way: what ``pa.array(values, type)`` gives. Anything else (nulls, nested types) is left to pyarrow.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pyarrow as pa

__all__ = ["from_numpy", "to_numpy"]


def _plain_dtype(t: pa.DataType) -> np.dtype | None:
    """The numpy dtype of a numeric or boolean Arrow type read from its buffers, else None."""
    if pa.types.is_boolean(t):
        return np.dtype(bool)
    if pa.types.is_integer(t):  # (not DataType.to_pandas_dtype: older pyarrows import pandas for it)
        return np.dtype(f"{'i' if pa.types.is_signed_integer(t) else 'u'}{t.bit_width // 8}")
    if pa.types.is_float32(t) or pa.types.is_float64(t):
        return np.dtype(f"f{t.bit_width // 8}")
    return None


def to_numpy(arr: pa.Array | pa.ChunkedArray) -> np.ndarray:
    """`arr` as a numpy array: what ``arr.to_numpy(zero_copy_only=False)`` gives, without importing pandas for
    the numeric and boolean arrays without nulls that kemp reads."""
    dtype = _plain_dtype(arr.type)
    if isinstance(arr, pa.ChunkedArray):
        if arr.num_chunks == 1:
            return to_numpy(arr.chunk(0))
        if arr.num_chunks == 0 and dtype is not None:
            return np.empty(0, dtype)
        if dtype is None or arr.null_count:
            return arr.to_numpy()
        return np.concatenate([to_numpy(chunk) for chunk in arr.chunks])
    if dtype is None or arr.null_count:
        return arr.to_numpy(zero_copy_only=False)
    data = arr.buffers()[1]
    if data is None or len(arr) == 0:  # an empty array may have no data buffer
        return np.empty(0, dtype)
    if dtype.kind == "b":  # bit-packed, least significant bit first
        bits = np.unpackbits(np.frombuffer(data, np.uint8), bitorder="little")
        return bits[arr.offset:arr.offset + len(arr)].astype(bool)
    view = np.frombuffer(data, dtype, count=len(arr), offset=arr.offset * dtype.itemsize)
    view.flags.writeable = False  # Arrow's memory, as pyarrow hands it out
    return view


def _fits(a: np.ndarray, dtype: np.dtype) -> bool:
    """Whether every value of `a` converts to `dtype` as pa.array would take it (no integer overflow)."""
    if a.dtype == dtype or a.size == 0:
        return True
    if dtype.kind in "iu":
        if a.dtype.kind not in "iub":
            return False  # floats to integers: pa.array's checks (fractions, NaN) decide
        info = np.iinfo(dtype)
        return bool(a.min() >= info.min and a.max() <= info.max)
    return dtype.kind == "f" and a.dtype.kind in "iuf" or dtype.kind == "b" and a.dtype.kind == "b"


def from_numpy(values: np.ndarray | Sequence[object], t: pa.DataType) -> pa.Array:
    """`values` as an Arrow array of type `t`: what ``pa.array(values, t)`` gives, without importing pandas for
    numbers, booleans and strings without nulls; numbers already C-contiguous in `t`'s dtype are wrapped
    without a copy (the array keeps `values` alive). Anything else is left to pyarrow (and so are values that
    would not fit `t`, for its error). One difference: a string holding a NUL character is kept whole, where
    pa.array of a numpy unicode array stops at it (as it does not for a list)."""
    dtype = _plain_dtype(t)
    if dtype is not None:
        a = np.asarray(values)
        if a.ndim != 1 or a.dtype == object or not _fits(a, dtype):
            return pa.array(values, t)
        a = np.ascontiguousarray(a, dtype=dtype)
        if dtype.kind == "b":
            return pa.Array.from_buffers(t, len(a), [None, pa.py_buffer(np.packbits(a, bitorder="little"))])
        return pa.Array.from_buffers(t, len(a), [None, pa.py_buffer(a)])
    if pa.types.is_string(t):
        items = values.tolist() if isinstance(values, np.ndarray) else list(values)
        strings = [v for v in items if isinstance(v, str)]
        if len(strings) != len(items):
            return pa.array(values, t)  # None (a null), bytes, numbers: pyarrow's rules
        encoded = [v.encode("utf-8") for v in strings]
        offsets = np.zeros(len(encoded) + 1, np.int64)
        np.cumsum([len(b) for b in encoded], out=offsets[1:])
        if offsets[-1] >= 2**31:
            return pa.array(values, t)
        return pa.Array.from_buffers(t, len(encoded), [None, pa.py_buffer(offsets.astype(np.int32)),
                                                        pa.py_buffer(b"".join(encoded))])
    return pa.array(values, t)
