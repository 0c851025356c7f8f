"""`open_parquet`: a file streamed batch by batch holds about one row group of Arrow memory at a time, not the
whole file (pyarrow's default pre-buffering keeps every row group read until the file object goes)."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from kemp_data.io.parquet import open_parquet

ROW_GROUPS, ROWS = 12, 32_768  # 12 row groups of 1 MB (float64, uncompressed)


def _write(path) -> int:
    values = np.random.default_rng(0).random(ROW_GROUPS * ROWS * 4)
    table = pa.table({"x": pa.FixedSizeListArray.from_arrays(pa.array(values), 4)})
    pq.write_table(table, path, row_group_size=ROWS, compression="none")
    return values.nbytes // ROW_GROUPS


def test_streaming_a_file_holds_about_one_row_group(tmp_path):
    path = tmp_path / "big.parquet"
    group_bytes = _write(path)
    before = pa.total_allocated_bytes()
    most = rows = 0
    pf = open_parquet(path)
    for batch in pf.iter_batches(batch_size=ROWS // 4):
        rows += batch.num_rows
        most = max(most, pa.total_allocated_bytes() - before)
        del batch
    held_after = pa.total_allocated_bytes() - before
    del pf
    assert rows == ROW_GROUPS * ROWS
    assert most < 3 * group_bytes, f"{most / group_bytes:.1f} row groups held while streaming"
    assert held_after < group_bytes, f"{held_after / group_bytes:.1f} row groups held after the last batch"


def test_options_pass_through(tmp_path):
    path = tmp_path / "f.parquet"
    _write(path)
    pf = open_parquet(path, page_checksum_verification=True)
    assert pf.metadata.num_row_groups == ROW_GROUPS
    assert pf.read_row_group(3).num_rows == ROWS
