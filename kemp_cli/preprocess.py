"""`kemp-preprocess`: convert raw dataset files to agent-centric shards."""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from kemp_cli._common import (
    CONTEXT,
    Output,
    fail_on_error,
    json_option,
    out_option,
    overwrite_option,
    progress_bar,
    progress_option,
    quiet_option,
    show_progress,
    sigterm_as_interrupt,
    verbose_option,
    version_option,
    workers_option,
)
from kemp_cli._exit import FastExitGroup
from kemp_cli._warm import compile_ahead
from kemp_data.scene import ObjectType
from kemp_data.vectorize.config import VectorizeConfig

if TYPE_CHECKING:
    from kemp_data.conversion import ConversionOptions

_TYPES = [t.name.lower() for t in ObjectType if t != ObjectType.UNSET]


# The shared options (`_shared_options`), split into the two objects they build: how vectors are cut, and how
# the conversion runs and writes. Every command builds both the same way.
_CONVERSION = ("fmt", "compression", "map_layout", "overwrite", "skip_corrupt", "workers", "resume", "executor",
               "address")
# What each command does with the rest: how much it prints, and where.
_OUTPUT = ("quiet", "progress", "json_path")


def _config(dataset: str, targets: str, shared: dict[str, Any]) -> VectorizeConfig:
    return VectorizeConfig.for_dataset(
        dataset, targets=targets, target_types=tuple(ObjectType[t.upper()] for t in shared["target_types"]),
        max_neighbors=shared["max_neighbors"], max_polylines=shared["max_polylines"],
        points_per_polyline=shared["points_per_polyline"], break_distance_m=shared["break_distance"],
        max_signals=shared["max_signals"],
    )


def _options(shared: dict[str, Any], **more: Any) -> ConversionOptions:
    from kemp_data.conversion import ConversionOptions  # the library loads when a command runs, not for --help

    return ConversionOptions(**{k: shared[k] for k in _CONVERSION}, **more)


def _vectorize_options(f):
    """The shared options, with WOMD's --targets choice."""
    f = _shared_options(f)
    return click.option("--targets", type=click.Choice(["tracks_to_predict", "all"]), default="tracks_to_predict",
                        show_default=True, help="Which agents get a sample: the dataset's prediction targets, or "
                        "every agent valid at the current step.")(f)


def _shared_options(f):
    """Options every dataset's command takes (each command adds its own --targets)."""
    options = [
        click.option("--type", "target_types", type=click.Choice(_TYPES), multiple=True,
                     help="Keep only targets of this type (repeatable)."),
        click.option("--max-neighbors", type=click.IntRange(min=1), default=64, show_default=True,
                     help="Nearest other agents per sample."),
        click.option("--max-polylines", type=click.IntRange(min=1), default=256, show_default=True,
                     help="Nearest map segments per sample."),
        click.option("--points-per-polyline", type=click.IntRange(min=2), default=20, show_default=True,
                     help="Points per map segment."),
        click.option("--break-distance", default=1.0, show_default=True,
                     help="Split map features where consecutive points are farther apart (m)."),
        click.option("--max-signals", type=click.IntRange(min=1), default=16, show_default=True,
                     help="Nearest signalized lanes per sample."),
        click.option("--format", "fmt", type=click.Choice(["parquet", "npz", "arrow"]), default="parquet",
                     show_default=True,
                     help="Shard file format: parquet (zstd), npz, or arrow (Arrow IPC / Feather v2, lz4: the "
                          "fastest to write and to read, memory-mappable)."),
        click.option("--compression", type=click.Choice(["zstd", "lz4", "snappy", "deflate", "none"]), default=None,
                     help="Codec of the shards and tracks tables (default: the format's: parquet zstd, arrow lz4, "
                          "npz deflate). parquet: zstd, lz4, snappy, none; arrow: lz4, zstd, none (uncompressed "
                          "record batches are read straight from the memory-mapped file); npz: deflate, none."),
        click.option("--map-layout", type=click.Choice(["samples", "table"]), default="samples", show_default=True,
                     help="Where each sample's map lives: samples (its map_* arrays in every sample; schema "
                          "version 2), or table (each scenario's map segments once, in maps/, world frame, and "
                          "each sample the rows it uses: far smaller and faster to write with many targets; "
                          "schema version 3; parquet or arrow). kemp's readers give the same arrays from both."),
        overwrite_option("Replace an existing shard folder (only a kemp shard folder is ever replaced)."),
        click.option("--skip-corrupt", is_flag=True,
                     help="Skip corrupt or truncated records (and report how many) instead of stopping."),
        workers_option("Parallel worker processes (or Ray tasks). The output is the same for any number."),
        click.option("--resume", is_flag=True,
                     help="Continue an interrupted run of the same command: finished shards that match their "
                     "records (CRC-32C) are kept, the rest converted."),
        click.option("--executor", type=click.Choice(["local", "ray"]), default="local", show_default=True,
                     help="Run the workers as local processes, or as Ray tasks (pip install 'kemp[ray]')."),
        click.option("--address", default=None, metavar="ADDR",
                     help="With --executor ray: the Ray cluster to join (e.g. ray://head:10001 or auto); "
                     "default: start a local Ray instance with --workers CPUs."),
        json_option("Write the summary (totals, each shard, skipped records)"),
        progress_option,
        quiet_option,
        verbose_option,
        version_option,
    ]
    for opt in reversed(options):
        f = opt(f)
    return f


@click.group(cls=FastExitGroup, context_settings=CONTEXT)
@version_option
def main() -> None:
    """Convert motion-prediction datasets into agent-centric shard folders (Parquet, Arrow IPC or NPZ)."""


def _report(summary: Any, output: Output, workers: int, cut: str) -> None:
    """The summary: its lines on stdout (or nothing: -q, --json -), its dict as --json; a note when fewer shards
    than workers were made, so that workers sat idle (`cut`: the option that makes more shards)."""
    output.json(summary.to_dict())
    output.say(summary.describe())
    shards = len(summary.sources)
    if shards < workers and not summary.already_complete:
        output.note(f"note: {shards} shard(s) for {workers} workers, so {workers - shards} had nothing to do: a "
                    f"smaller {cut} cuts the inputs into more shards")


def _output(shared: dict[str, Any]) -> tuple[Output, bool]:
    """(where the words go, whether to draw the progress bar) from -q, --progress and --json."""
    quiet, progress, json_path = (shared.pop(k) for k in _OUTPUT)
    return Output(quiet, json_path), show_progress(progress, quiet)


@main.command("womd")
@click.argument("inputs", nargs=-1, required=True, type=str)
@out_option("Output shard folder.", folder=True)
@click.option("--decoder", type=click.Choice(["numba", "protobuf"]), default="numba", show_default=True,
              help="Scenario decoder: the fast wire-format decoder, or protobuf objects (reference).")
@click.option("--records-per-shard", type=click.IntRange(min=0), default=0, show_default=True,
              help="Cut each input file into shards of at most this many scenarios (0: one shard per file), so "
              "that a few large files still keep many workers busy.")
@_vectorize_options
def womd(inputs: tuple[str, ...], out: Path, decoder: str, records_per_shard: int, targets: str,
         **shared: Any) -> None:
    """Convert WOMD Scenario TFRecord files (or folders of them) to shards in OUT.

    INPUTS may also be URLs of any fsspec file system (gs://bucket/womd/validation, s3://..., or a glob
    such as gs://bucket/womd/training.tfrecord-0000*); OUT is a local or shared folder.

    \b
    Example:
      kemp-preprocess womd /data/womd/validation --out shards/val --workers 8
      kemp-preprocess womd /data/womd/validation --out shards/val --workers 8 --resume   # after a crash
    """
    from kemp_data.conversion import convert_womd, expand_inputs
    from kemp_data.io.fs import input_size
    from kemp_data.womd import PATTERNS

    output, bar = _output(shared)
    with fail_on_error(), sigterm_as_interrupt():
        config = _config("womd", targets, shared)
        options = _options(shared, records_per_shard=records_per_shard)
        files = expand_inputs(inputs, PATTERNS)
        total = sum(input_size(p) for p in files)
        if options.workers > len(files) and not records_per_shard:
            output.note(f"note: {len(files)} input file(s) for {options.workers} workers: pass --records-per-shard "
                        "N to cut files into more shards")
        # A first run's compiling, said where the progress bar is shown (a terminal, or --progress).
        note = output.note if bar else None
        warm = compile_ahead("preprocess", note) if decoder == "numba" else contextlib.nullcontext()
        with warm, progress_bar(total, disable=not bar) as update:
            summary = convert_womd(inputs, out, config, options, decoder=decoder,  # type: ignore[arg-type]
                                   progress=update)
        _report(summary, output, options.workers, "--records-per-shard")


def _total_bytes(inputs: tuple[Path, ...], patterns: tuple[str, ...]) -> int:
    from kemp_data.conversion import expand_inputs

    return sum(p.stat().st_size for p in expand_inputs(inputs, patterns))


_PER_SHARD_HELP = "Scenarios per shard: each input folder's sorted files are cut into runs of this many."


@main.command("av1")
@click.argument("inputs", nargs=-1, required=True, type=click.Path(path_type=Path))
@out_option("Output shard folder.", folder=True)
@click.option("--map-dir", type=click.Path(path_type=Path), default=None,
              help="Folder of the city vector maps (pruned_argoverse_<CITY>_<ID>_vector_map.xml); without it the "
              "samples carry no map.")
@click.option("--map-radius", default=100.0, show_default=True,
              help="Lanes within this many metres (box) of the targets' observed positions are kept.")
@click.option("--targets", type=click.Choice(["agent", "all-observed", "all"]), default="agent", show_default=True,
              help="The AGENT track; or also every track observed at all 20 history steps; or every track valid "
              "at the current step.")
@click.option("--per-shard", type=click.IntRange(min=1), default=1000, show_default=True, help=_PER_SHARD_HELP)
@_shared_options
def av1(inputs: tuple[Path, ...], out: Path, map_dir: Path | None, map_radius: float, targets: str,
        per_shard: int, **shared: Any) -> None:
    """Convert Argoverse 1 forecasting CSVs (or folders of them) to shards in OUT.

    \b
    Example:
      kemp-preprocess av1 /data/av1/val/data --out shards/av1-val --map-dir /data/av1/map_files
    """
    from kemp_data.av1 import PATTERNS
    from kemp_data.conversion import convert_av1

    output, bar = _output(shared)
    with fail_on_error(), sigterm_as_interrupt():
        config = _config("av1", "all" if targets == "all" else "tracks_to_predict", shared)
        options = _options(shared)
        total = _total_bytes(inputs, PATTERNS)
        if map_dir is None:
            output.note("note: no --map-dir given, so the samples carry no map (AV1 maps are the city files "
                        "pruned_argoverse_<CITY>_<ID>_vector_map.xml)")
        with compile_ahead("preprocess-av1", output.note if bar else None), \
                progress_bar(total, disable=not bar) as update:
            summary = convert_av1(inputs, out, config, options, map_dir=map_dir,
                                  targets="agent" if targets == "all" else targets,  # type: ignore[arg-type]
                                  per_shard=per_shard, map_radius_m=map_radius, progress=update)
        _report(summary, output, options.workers, "--per-shard")


@main.command("av2")
@click.argument("inputs", nargs=-1, required=True, type=click.Path(path_type=Path))
@out_option("Output shard folder.", folder=True)
@click.option("--targets", type=click.Choice(["focal", "scored", "all"]), default="focal", show_default=True,
              help="The focal track; or the focal and the scored tracks; or every track valid at the current step.")
@click.option("--per-shard", type=click.IntRange(min=1), default=1000, show_default=True, help=_PER_SHARD_HELP)
@_shared_options
def av2(inputs: tuple[Path, ...], out: Path, targets: str, per_shard: int, **shared: Any) -> None:
    """Convert Argoverse 2 scenarios to shards in OUT.

    INPUTS are scenario folders (scenario_<id>.parquet + log_map_archive_<id>.json), folders of scenario
    folders (a split), or scenario parquet files.

    \b
    Example:
      kemp-preprocess av2 /data/av2/val --out shards/av2-val --targets scored
    """
    from kemp_data.av2 import PATTERNS
    from kemp_data.conversion import convert_av2

    output, bar = _output(shared)
    with fail_on_error(), sigterm_as_interrupt():
        config = _config("av2", "all" if targets == "all" else "tracks_to_predict", shared)
        options = _options(shared)
        total = _total_bytes(inputs, PATTERNS)
        with compile_ahead("preprocess-av2", output.note if bar else None), \
                progress_bar(total, disable=not bar) as update:
            summary = convert_av2(inputs, out, config, options,
                                  targets="focal" if targets == "all" else targets,  # type: ignore[arg-type]
                                  per_shard=per_shard, progress=update)
        _report(summary, output, options.workers, "--per-shard")


if __name__ == "__main__":
    sys.exit(main())
