"""Fixtures of the kemp-score tests: small synthetic WOMD files, their shard folder, the real scenario."""

from __future__ import annotations

from pathlib import Path

import pytest

from _support.score_cases import real_scenario_path, shared_data_dir

SYNTH_KW = dict(num_tracks=30, num_map_points=400)


@pytest.fixture(scope="session")
def synthetic_raw(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Two raw WOMD files of 4 synthetic scenarios each (4 tracks_to_predict per scenario)."""
    from kemp_data.womd.synthetic import write_synthetic_file

    folder = tmp_path_factory.mktemp("womd_raw")
    files = []
    for i in range(2):
        path = folder / f"synthetic.tfrecord-{i:05d}-of-00002"
        write_synthetic_file(path, list(range(10 + 4 * i, 14 + 4 * i)), **SYNTH_KW)
        files.append(path)
    return files


@pytest.fixture(scope="session")
def synthetic_shards(synthetic_raw: list[Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same scenarios converted by kemp-preprocess's library function."""
    from kemp_data.conversion import convert_womd

    out = tmp_path_factory.mktemp("womd_shards") / "shards"
    convert_womd(synthetic_raw, out)
    return out


@pytest.fixture(scope="session")
def synthetic_tracks(synthetic_raw: list[Path]) -> list:
    from kemp_metrics.io.womd.ground_truth import load_scenario_tracks

    return load_scenario_tracks(synthetic_raw)


@pytest.fixture(scope="session")
def joint_raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Interactive-split-like scenarios: exactly 2 tracks_to_predict each."""
    from kemp_data.womd.synthetic import write_synthetic_file

    path = tmp_path_factory.mktemp("womd_joint") / "joint.tfrecord"
    write_synthetic_file(path, [101, 102, 103, 104, 105], num_to_predict=2, **SYNTH_KW)
    return path


@pytest.fixture(scope="session")
def real_scenario() -> Path:
    path = real_scenario_path()
    if path is None:
        pytest.skip(f"real sample not found at {shared_data_dir()} (set KEMP_SHARED_DATA to its folder)")
    return path
