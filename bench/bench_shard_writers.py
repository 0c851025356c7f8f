"""Benchmark: what writing a shard costs, per file format and codec, on the same samples and tracks tables.

    python bench/bench_shard_writers.py [--scenarios 64] [--workdir DIR]

Converts realistic synthetic WOMD scenarios (80 tracks x 91 steps, ~20,000 map points, 4 targets; the
generator of bench_womd_convert.py) once, reads the samples shard and the tracks table back into memory,
then times writing the same Arrow tables (CPU seconds of this process, best of 3) as:

  - Parquet with kemp's options (BYTE_STREAM_SPLIT floats, no dictionaries, zstd level -1: what
    kemp-preprocess writes), Parquet uncompressed;
  - Arrow IPC (Feather v2) with zstd, with lz4, with lz4 at acceleration 4 (what kemp-preprocess writes),
    uncompressed.

It shows which part of the writer's time is compression and which is Parquet's encoding of nested
(fixed-size list) columns. Prints a table of ms per scenario and bytes.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.ipc as ipc
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _writers() -> list[tuple[str, object]]:
    def parquet_kemp(t: pa.Table, sink: pa.BufferOutputStream) -> None:
        # What the writers use: BYTE_STREAM_SPLIT for the samples' float columns (the tracks tables: plain)
        from kemp_data.shards.writer import ZSTD_LEVEL, _float_encodings

        tracks = (t.schema.metadata or {}).get(b"kemp_table") == b"scenario-tracks"
        pq.write_table(t, sink, compression="zstd", compression_level=ZSTD_LEVEL, use_dictionary=False,
                       write_statistics=False, column_encoding=None if tracks else _float_encodings(t.schema))

    def parquet_none(t: pa.Table, sink: pa.BufferOutputStream) -> None:
        pq.write_table(t, sink, compression="none", use_dictionary=False, write_statistics=False)

    def ipc_with(codec: str | pa.Codec | None):
        def write(t: pa.Table, sink: pa.BufferOutputStream) -> None:
            with ipc.new_file(sink, t.schema, options=ipc.IpcWriteOptions(compression=codec,
                                                                           use_threads=False)) as w:
                w.write_table(t)
        return write

    return [("Parquet, kemp's options (zstd -1; BYTE_STREAM_SPLIT in the samples)", parquet_kemp),
            ("Parquet, uncompressed", parquet_none), ("Arrow IPC, zstd", ipc_with("zstd")),
            ("Arrow IPC, lz4", ipc_with("lz4")),
            ("Arrow IPC, lz4 acceleration 4 (kemp's)", ipc_with(pa.Codec("lz4", compression_level=-4))),
            ("Arrow IPC, uncompressed", ipc_with(None))]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenarios", type=int, default=64)
    ap.add_argument("--workdir", type=Path, default=None)
    args = ap.parse_args()
    from bench_womd_convert import _generate

    from kemp_data.conversion import ConversionOptions, convert_womd

    tmp = args.workdir or Path(tempfile.mkdtemp(prefix="kemp-bench-writers-"))
    tmp.mkdir(parents=True, exist_ok=True)
    files = _generate(tmp, args.scenarios, 2)
    convert_womd(files, tmp / "shards", options=ConversionOptions(overwrite=True))
    n = json.loads((tmp / "shards" / "manifest.json").read_text())["totals"]["scenarios"]
    raw = sum(f.stat().st_size for f in files)
    print(f"# {n} scenarios, {raw / 1e6:.0f} MB of TFRecords; CPU ms per scenario, best of 3\n")
    print("| table | writer | ms per scenario | MB written | / raw TFRecord bytes |")
    print("|---|---|---:|---:|---:|")
    for label, pattern in (("samples shard", "samples/part-*.parquet"), ("tracks table", "tracks/part-*.parquet")):
        tables = [pq.read_table(f) for f in sorted((tmp / "shards").glob(pattern))]
        for name, write in _writers():
            best, size = float("inf"), 0
            for _ in range(3):
                c, size = time.process_time(), 0
                for t in tables:
                    sink = pa.BufferOutputStream()
                    write(t, sink)  # type: ignore[operator]
                    size += len(sink.getvalue())
                best = min(best, time.process_time() - c)
            print(f"| {label} | {name} | {best / n * 1000:.2f} | {size / 1e6:.1f} | {size / raw:.3f} |", flush=True)
    if args.workdir is None:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
