"""Fixtures of the conversion fault tests: 16 small WOMD files and their uninterrupted conversion."""

from __future__ import annotations

from pathlib import Path

import pytest

from kemp_data.conversion import convert_womd
from kemp_data.io.tfrecord import write_tfrecord
from kemp_data.womd.synthetic import make_scenario

from _support.resume_cases import NUM_FILES, PER_FILE


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("resume-inputs")
    seed = 0
    for i in range(NUM_FILES):
        payloads = [make_scenario(seed + k, num_tracks=40, num_map_points=4000, num_to_predict=2).SerializeToString()
                    for k in range(PER_FILE)]
        seed += PER_FILE
        write_tfrecord(root / f"r.tfrecord-{i:05d}-of-{NUM_FILES:05d}", payloads)
    return root


@pytest.fixture(scope="module")
def uninterrupted(inputs: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("uninterrupted") / "out"
    convert_womd([inputs], out, decoder="protobuf")
    return out
