"""numpy arrays of Arrow arrays without pyarrow's pandas import.

pyarrow's `Array.to_numpy` (and `np.asarray` of an Arrow array) imports pandas the first time it runs in a
process where pandas is installed, 0.23-0.34 s that no kemp command otherwise needs: more than kemp-score's
main process spends reading 2,058 scenarios' predictions, on the path every other step waits for
(docs/benchmarks.md#scoring-kemp-score). `to_numpy` reads a numeric or boolean array without nulls from its
buffers instead, with the same values and dtype as ``Array.to_numpy(zero_copy_only=False)``: a read-only
view for numbers (as pyarrow returns), a new array for booleans (bit-packed in Arrow). Anything else (nulls,
strings, nested types) is left to pyarrow.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

__all__ = ["to_numpy"]


def _plain_dtype(t: pa.DataType) -> np.dtype | None:
    """The numpy dtype of a numeric or boolean Arrow type read from its buffers, else None."""
    if pa.types.is_boolean(t):
        return np.dtype(bool)
    if (pa.types.is_integer(t) or pa.types.is_floating(t)) and not pa.types.is_float16(t):
        return np.dtype(t.to_pandas_dtype())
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
