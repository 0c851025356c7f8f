"""The numba checks of Scene.validate against their plain-numpy statements, and the errors they raise."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from kemp_data.scene import SceneError, _distinct, _non_decreasing, _within
from kemp_data.womd.adapter import read_womd_file

_INT_DTYPES = st.sampled_from([np.int8, np.int32, np.int64, np.uint8])


@settings(max_examples=300, deadline=None, derandomize=True, database=None)
@given(st.data())
def test_kernels_match_numpy(data: st.DataObject) -> None:
    dtype = data.draw(_INT_DTYPES)
    a = data.draw(hnp.arrays(dtype, st.integers(0, 40), elements=st.integers(0, 20) if dtype == np.uint8
                             else st.integers(-5, 20)))
    lo, hi = sorted(data.draw(st.tuples(st.integers(-6, 21), st.integers(-6, 21))))
    assert _within(a, lo, hi) == bool(np.all((a >= lo) & (a <= hi)))
    assert _non_decreasing(a) == bool(np.all(a[1:] >= a[:-1]))  # (np.diff wraps around for unsigned dtypes)
    assert _distinct(a) == (len(np.unique(a)) == len(a))


@pytest.fixture(scope="module")
def scene(womd_fixture_files):
    return next(iter(read_womd_file(womd_fixture_files[0]))).scene


@pytest.mark.parametrize(("change", "message"), [
    (lambda s: {"tracks": dataclasses.replace(s.tracks, ids=np.r_[s.tracks.ids[:1], s.tracks.ids[:-1]])},
     "track ids are not unique"),
    (lambda s: {"tracks": dataclasses.replace(s.tracks, object_type=np.r_[s.tracks.object_type[:-1], 5]
                                              .astype(np.int8))}, "unknown object type code"),
    (lambda s: {"tracks_to_predict": np.r_[s.tracks_to_predict[:-1], s.tracks.num_tracks].astype(np.int32)},
     "tracks_to_predict index outside"),
    (lambda s: {"tracks_to_predict": np.r_[s.tracks_to_predict[:-1], s.tracks_to_predict[0]].astype(np.int32)},
     "tracks_to_predict lists a track twice"),
    (lambda s: {"map": dataclasses.replace(s.map, kind=np.r_[s.map.kind[:-1], 9].astype(np.int8))},
     "unknown map kind code"),
    (lambda s: {"map": dataclasses.replace(s.map, polyline_type=np.r_[s.map.polyline_type[:-1], 99]
                                           .astype(np.int8))}, "unknown map polyline type code"),
    (lambda s: {"signals": dataclasses.replace(s.signals, step=np.r_[s.signals.step[:-1], s.tracks.num_steps]
                                               .astype(np.int32))}, "signal step out of range"),
    (lambda s: {"signals": dataclasses.replace(s.signals, state=np.r_[s.signals.state[:-1], 9].astype(np.int8))},
     "unknown signal state code"),
    (lambda s: {"track_category": np.full(s.tracks.num_tracks, 4, np.int8)}, "unknown track category code"),
], ids=["ids", "type", "ttp_range", "ttp_twice", "map_kind", "polyline_type", "signal_step", "signal_state",
        "category"])
def test_each_check_names_its_problem(scene, change, message: str) -> None:
    with pytest.raises(SceneError, match=rf"scenario '{scene.scenario_id}': {message}"):
        dataclasses.replace(scene, **change(scene))


NO_KERNEL_AT_IMPORT = """
import sys
from numba.core.registry import CPUDispatcher
import kemp_data.scene, kemp_data.womd, kemp_data.shards.tracks
print(sorted(f"{name}.{key}" for name, module in list(sys.modules.items()) if name.startswith("kemp")
             for key, value in vars(module).items() if isinstance(value, CPUDispatcher) and value.overloads))
"""


def test_importing_runs_no_kernel() -> None:
    """Importing kemp's modules loads (or compiles) no numba kernel: a process pays for the kernels it runs, when it
    runs them (the shared empty map, kemp_data.scene.NO_MAP, is not validated at import for this reason)."""
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-c", NO_KERNEL_AT_IMPORT], capture_output=True, text=True, timeout=120,
                          check=False)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"
