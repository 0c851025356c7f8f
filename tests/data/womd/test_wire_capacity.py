"""The wire decoder's one-pass sizing: whatever array sizes it starts from (none, too few rows of one kind,
exact, far too many), the decoded arrays are the same, and the rows of a oneof member replaced by a later one
never leak into them."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

from kemp_data.womd import _wire
from kemp_data.womd._wire import _SPEC, _decode_arrays, decode_scenario_arrays
from kemp_data.womd.synthetic import make_scenario

from _support import protowire as w
from _support import wirefuzz

COUNTERS = sorted({c for c, _, _ in _SPEC.values()})


def _assert_same(a: dict, b: dict, label: str) -> None:
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], np.ndarray):
            assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, f"{label}: {k}"
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{label}: {k}")
        else:
            assert a[k] == b[k], f"{label}: {k}"


def _every_sizing(payload: bytes, tracks_only: bool = False) -> None:
    """Decode under every starting size and compare with the decode from zero-sized arrays (a counting pass
    then an exact one)."""
    ref, exact = _decode_arrays(payload, np.zeros(12, np.int64), tracks_only)
    sizings = {"exact": exact, "exact + 7": exact + 7, "huge": exact * 3 + 1000}
    for c in COUNTERS:
        if exact[c] > 0:
            short = exact.copy()
            short[c] -= 1
            sizings[f"counter {c} one short"] = short
    for label, cap in sizings.items():
        got, counts = _decode_arrays(payload, cap.astype(np.int64), tracks_only)
        np.testing.assert_array_equal(counts, exact, err_msg=label)
        _assert_same(got, ref, label)


def _oneof_payloads() -> list[bytes]:
    """Map features whose oneof member is replaced: the earlier member has more points and lane ids than the
    one that wins, so its rows, written first, must be taken back."""
    big_lane = (w.LANE, w.lane([(9, 9), (8, 8), (7, 7), (6, 6)], entry=[1, 2, 3], exit_=[4, 5]))
    return [
        w.scenario(features=[w.map_feature(5, big_lane, (w.ROAD_LINE, w.line([(5, 5)], 2))),
                             w.map_feature(6, (w.ROAD_EDGE, w.line([(1, 1), (2, 2)], 1)))]),
        w.scenario(features=[w.map_feature(5, big_lane, (w.ROAD_EDGE, w.line([(5, 5)], 1)),
                                           (w.LANE, w.lane([(0, 0)], entry=[7])))]),
        w.scenario(features=[w.map_feature(7, big_lane, (w.STOP_SIGN, w.f_varint(1, 3)
                                                         + w.f_bytes(2, w.map_point(x=4.0))))]),
    ]


@pytest.mark.parametrize("payload", wirefuzz.base_payloads() + _oneof_payloads())
def test_hand_built_payloads_decode_the_same_at_any_size(payload: bytes) -> None:
    _every_sizing(payload)
    _every_sizing(payload, tracks_only=True)


def test_scenarios_decode_the_same_at_any_size(womd_case) -> None:
    _every_sizing(womd_case.payload)


@settings(max_examples=60, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(wirefuzz.scenario())
def test_random_scenarios_decode_the_same_at_any_size(payload: bytes) -> None:
    try:
        _decode_arrays(payload, np.zeros(12, np.int64), False)
    except ValueError:
        return  # malformed: the other tests check both decoders reject it alike
    _every_sizing(payload)


def test_guess_grows_with_the_densest_scenario_and_a_denser_one_still_decodes(monkeypatch, womd_case) -> None:
    monkeypatch.setattr(_wire, "_DENSITY", np.zeros(12))
    ref, exact = _decode_arrays(womd_case.payload, np.zeros(12, np.int64), False)
    first = decode_scenario_arrays(womd_case.payload)  # from nothing: two passes
    assert np.array_equal(_wire._DENSITY, exact / len(womd_case.payload))
    _assert_same(first, ref, "first")
    _assert_same(decode_scenario_arrays(womd_case.payload), ref, "guessed")  # one pass
    # more points per byte than any scenario before (empty MapPoints, 2 bytes each): the guess falls short and
    # the second pass fills the arrays
    dense = w.scenario(features=[w.map_feature(1, (w.ROAD_LINE, w.f_bytes(2, w.map_point()) * 500))])
    want, counts = _decode_arrays(dense, np.zeros(12, np.int64), False)
    guess = (_wire._DENSITY * (len(dense) * _wire._SLACK)).astype(np.int64)
    assert counts[_wire.N_MAP_POINTS] == 500 and guess[_wire.N_MAP_POINTS] < 500
    _assert_same(decode_scenario_arrays(dense), want, "denser")


def test_an_absurd_guess_is_not_allocated_and_is_forgotten(monkeypatch) -> None:
    """After a scenario of 2-byte rows the density guess for a realistic one (1 MB) would be many times its size:
    it is not allocated (a count pass instead), and the realistic scenario's density replaces it."""
    monkeypatch.setattr(_wire, "_DENSITY", np.zeros(12))
    freak = w.scenario(features=[w.map_feature(1, (w.ROAD_LINE, w.f_bytes(2, w.map_point()) * 5000))])
    decode_scenario_arrays(freak)
    payload = make_scenario(5, num_tracks=80, num_map_points=20_000).SerializeToString()
    guess = (_wire._DENSITY * (len(payload) * _wire._SLACK)).astype(np.int64)
    assert guess @ _wire._ROW_BYTES > _wire._MAX_GUESS_FACTOR * len(payload) + (1 << 20)
    allocated = []
    real = _wire._decode_arrays
    monkeypatch.setattr(_wire, "_decode_arrays", lambda p, cap, t: (allocated.append(cap.copy()), real(p, cap, t))[1])
    want, counts = real(payload, np.zeros(12, np.int64), False)
    _assert_same(decode_scenario_arrays(payload), want, "after the freak")
    assert not allocated[0].any()  # counted first
    np.testing.assert_array_equal(_wire._DENSITY, counts / len(payload))  # forgotten
