"""kemp_data.io.arrow.to_numpy: what pyarrow's to_numpy gives, for every type kemp reads, without importing
pandas for numbers and booleans."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kemp_data.io.arrow import from_numpy, to_numpy

TYPES = [pa.int8(), pa.int16(), pa.int32(), pa.int64(), pa.uint8(), pa.uint32(), pa.uint64(), pa.float32(),
         pa.float64(), pa.bool_()]


def _same(got: np.ndarray, arr: pa.Array | pa.ChunkedArray) -> None:
    expected = arr.to_numpy() if isinstance(arr, pa.ChunkedArray) else arr.to_numpy(zero_copy_only=False)
    assert got.dtype == expected.dtype
    np.testing.assert_array_equal(got, expected)


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(TYPES), st.lists(st.integers(0, 100), max_size=70), st.data())
def test_the_values_and_dtype_of_pyarrows_to_numpy(t: pa.DataType, values: list[int], data: st.DataObject) -> None:
    """Slices at any offset (booleans are bit-packed: offsets inside a byte), chunked arrays, empty ones."""
    arr = pa.array([bool(v % 2) for v in values] if t == pa.bool_() else values, t)
    start = data.draw(st.integers(0, len(values)))
    length = data.draw(st.integers(0, len(values) - start))
    part = arr.slice(start, length)
    _same(to_numpy(part), part)
    cut = data.draw(st.integers(0, len(values)))
    chunked = pa.chunked_array([arr.slice(0, cut), arr.slice(cut)], t)
    _same(to_numpy(chunked), chunked)
    _same(to_numpy(pa.chunked_array([], t)), pa.chunked_array([], t))


def test_numbers_are_read_only_views_as_pyarrow_gives_them() -> None:
    arr = pa.array(np.arange(10, dtype=np.float32)).slice(3, 4)
    view = to_numpy(arr)
    assert not view.flags.writeable and not arr.to_numpy(zero_copy_only=False).flags.writeable
    assert np.shares_memory(view, np.frombuffer(arr.buffers()[1], np.float32))


@pytest.mark.parametrize("arr", [pa.array([1, None, 3]), pa.array([True, None]), pa.array(["a", "b"]),
                                 pa.array(np.array([1.0, 2.5], np.float16))])
def test_nulls_strings_and_the_rest_are_left_to_pyarrow(arr: pa.Array) -> None:
    np.testing.assert_array_equal(to_numpy(arr), arr.to_numpy(zero_copy_only=False))


def test_no_pandas_import(tmp_path: Path) -> None:
    """A process that reads a Parquet file's numbers and booleans with it never imports pandas."""
    path = tmp_path / "t.parquet"
    pq.write_table(pa.table({"x": pa.array(np.arange(5)), "b": pa.array(np.arange(5) > 2)}), path)
    code = ("import sys, pyarrow.parquet as pq\n"
            "from kemp_data.io.arrow import to_numpy\n"
            "(t,) = pq.ParquetFile(sys.argv[1]).iter_batches()\n"  # as kemp's readers read (read_table imports it)
            "assert to_numpy(t.column('x')).tolist() == [0, 1, 2, 3, 4]\n"
            "assert to_numpy(t.column('b')).tolist() == [False, False, False, True, True]\n"
            "print('pandas' in sys.modules)\n")
    proc = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, check=True)
    assert proc.stdout.strip() == "False"


def _same_array(got: pa.Array, expected: pa.Array) -> None:
    assert got.type == expected.type
    assert got.equals(expected), (got, expected)


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(TYPES), st.lists(st.integers(-300, 300), max_size=70),
       st.sampled_from(["list", np.int64, np.int32, np.float64, np.uint8]))
def test_from_numpy_is_pa_array(t: pa.DataType, values: list[int], given_as: object) -> None:
    """Lists and numpy arrays of every dtype, into every type: the same array as pa.array, or pa.array's own
    error where a value does not fit."""
    data: object = [bool(v % 2) for v in values] if t == pa.bool_() else values
    if given_as != "list":
        try:
            data = np.asarray(data).astype(given_as)  # type: ignore[call-overload]
        except OverflowError:
            return
    try:
        expected = pa.array(data, t)
    except (pa.ArrowInvalid, OverflowError) as exc:
        with pytest.raises(type(exc)):
            from_numpy(data, t)  # type: ignore[arg-type]
        return
    _same_array(from_numpy(data, t), expected)  # type: ignore[arg-type]


@given(st.lists(st.text(max_size=8), max_size=30))
def test_from_numpy_strings(values: list[str]) -> None:
    """Each string whole, as pa.array takes a list; pa.array of a numpy unicode array stops at a NUL character,
    the one difference (no scenario id has one)."""
    for data in (values, np.array(values, dtype=str), np.array(values, dtype=object)):
        held = data.tolist() if isinstance(data, np.ndarray) else data  # (numpy drops trailing NULs itself)
        _same_array(from_numpy(data, pa.string()), pa.array(held, pa.string()))
        if not any("\x00" in v for v in values):
            _same_array(from_numpy(data, pa.string()), pa.array(data, pa.string()))


def test_from_numpy_wraps_contiguous_numbers_and_leaves_nulls_to_pyarrow() -> None:
    a = np.arange(6, dtype=np.float32)
    assert np.shares_memory(np.frombuffer(from_numpy(a, pa.float32()).buffers()[1], np.float32), a)
    _same_array(from_numpy(a[::2], pa.float32()), pa.array(a[::2], pa.float32()))
    _same_array(from_numpy(["a", None], pa.string()), pa.array(["a", None], pa.string()))
    _same_array(from_numpy([1, None], pa.int32()), pa.array([1, None], pa.int32()))
