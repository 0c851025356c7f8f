"""A conversion that selects no sample still writes a readable folder with correctly shaped, empty columns."""

from __future__ import annotations

from kemp_data.conversion import convert_womd
from kemp_data.scene import ObjectType
from kemp_data.shards.reader import iter_batches, read_all
from kemp_data.shards.schema import columns
from kemp_data.vectorize.config import VectorizeConfig


def test_no_samples_gives_empty_arrays_of_the_schema(womd_fixture_files, tmp_path) -> None:
    config = VectorizeConfig.for_dataset("womd", target_types=(ObjectType.UNSET,))
    summary = convert_womd(womd_fixture_files, tmp_path / "out", config)
    assert summary.samples == 0 and summary.scenarios > 0
    assert list(iter_batches(tmp_path / "out")) == []
    d = read_all(tmp_path / "out")
    spec = columns(config)
    assert set(d) == set(spec)
    for name, (_, shape) in spec.items():
        assert d[name].shape == (0, *shape), name
