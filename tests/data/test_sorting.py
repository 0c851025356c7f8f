"""kemp_data.sorting against numpy: the same values, compiled and as plain Python."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from kemp_data.sorting import kth_smallest, sorted_copy, stable_argsort

TIES = st.sampled_from([0.0, 1.0, 2.5, 2.5, 7.0, 1e-300, 3e8])


@settings(max_examples=300, deadline=None)
@given(st.lists(TIES | st.floats(0, 1e6), min_size=1, max_size=60), st.data())
def test_kth_smallest_is_np_partition(values: list[float], data: st.DataObject) -> None:
    """The selection that replaced np.partition in nearest_segments: the same value for every k, ties, sorted
    and reversed inputs included."""
    a = np.array(values)
    k = data.draw(st.integers(0, len(a) - 1))
    expected = np.partition(a, k)[k]
    for arr in (a, np.sort(a), np.sort(a)[::-1].copy()):
        assert kth_smallest(arr.copy(), k) == expected
        assert kth_smallest.py_func(arr.copy(), k) == expected
        work = arr.copy()
        kth_smallest(work, k)
        np.testing.assert_array_equal(np.sort(work), np.sort(arr))  # only reordered


@settings(max_examples=300, deadline=None)
@given(st.lists(st.integers(-(2**40), 2**40) | st.sampled_from([0, 1, 1, 7]), max_size=300),
       st.sampled_from([np.int64, np.int32, np.float64]))
def test_sorted_copy_is_np_sort(values: list[int], dtype: type) -> None:
    """The sort that replaced np.sort in Scene's distinct-ids check and np.unique in the signals kernel; the
    input is left as it was."""
    a = np.array(values, dtype=np.int64).astype(dtype)
    before = a.copy()
    np.testing.assert_array_equal(sorted_copy(a), np.sort(a))
    np.testing.assert_array_equal(sorted_copy.py_func(a), np.sort(a))
    np.testing.assert_array_equal(a, before)
    assert sorted_copy(a).dtype == a.dtype


@settings(max_examples=300, deadline=None)
@given(st.lists(TIES | st.floats(0, 1e6) | st.sampled_from([np.inf, -np.inf, np.nan, -0.0]), max_size=400),
       st.sampled_from([np.float64, np.float32]))
def test_stable_argsort_is_numpys_stable_argsort(values: list[float], dtype: type) -> None:
    """The sort that replaced np.argsort(kind="mergesort") in nearest_rows and nearest_segments: the same
    indices, ties in index order, infinities and NaN (last) included; sorted and reversed inputs too."""
    a = np.array(values, dtype=dtype)
    for arr in (a, np.sort(a), np.sort(a)[::-1].copy()):
        expected = np.argsort(arr, kind="stable")
        before = arr.copy()
        np.testing.assert_array_equal(stable_argsort(arr), expected)
        np.testing.assert_array_equal(stable_argsort.py_func(arr), expected)
        np.testing.assert_array_equal(arr, before)
        assert stable_argsort(arr).dtype == np.int64


def test_stable_argsort_of_a_row_view() -> None:
    """nearest_rows sorts d[r], a row of a 2-d array."""
    d = np.random.default_rng(3).integers(0, 5, (6, 90)).astype(np.float64)
    d[2, 7] = np.inf
    for r in range(d.shape[0]):
        np.testing.assert_array_equal(stable_argsort(d[r]), np.argsort(d[r], kind="stable"))
