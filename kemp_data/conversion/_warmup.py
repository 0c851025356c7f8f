"""Imported by the worker pool's fork server (never by the library itself): runs the numba kernels of the
WOMD conversion path once on a tiny synthetic scenario, so that workers forked from the server start with
them compiled instead of each loading numba's on-disk cache (~0.5 CPU-s per worker). Only numba code runs
here (decode, validation, vectorize, tracks gathering): no file is written and no pyarrow thread pool is
started before the fork."""

from __future__ import annotations

import contextlib

from kemp_data.shards.tracks import ScenarioTracks, _scene_row
from kemp_data.vectorize.config import VectorizeConfig
from kemp_data.vectorize.sample import vectorize_scene, vectorize_scene_table
from kemp_data.womd.adapter import decode_scenario
from kemp_data.womd.synthetic import make_scenario


def warm_up() -> None:
    payload = make_scenario(0, num_tracks=4, num_map_points=64, num_to_predict=1).SerializeToString()
    decode_scenario(payload, "numba", tracks_only=True)  # the scoring path's decoder variant
    scene = decode_scenario(payload, "numba")
    ScenarioTracks.from_scene(scene)
    _scene_row(scene)  # what the converters' tracks writer gathers
    for targets in ("tracks_to_predict", "all"):
        vectorize_scene(scene, VectorizeConfig.for_dataset("womd", targets=targets))
    vectorize_scene_table(scene, VectorizeConfig.for_dataset("womd"))  # --map-layout table

with contextlib.suppress(Exception):  # a failed warm-up only costs the time it would have saved
    warm_up()
