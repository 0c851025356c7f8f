"""`kemp-preprocess`: convert raw dataset files to agent-centric shards."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from kemp_cli._common import fail_on_error, progress_bar
from kemp_data.scene import ObjectType
from kemp_data.vectorize.config import VectorizeConfig

_TYPES = [t.name.lower() for t in ObjectType if t != ObjectType.UNSET]


def _config(dataset: str, targets: str, target_types: tuple[str, ...], neighbors: int, polylines: int,
            points: int, break_m: float, signals: int) -> VectorizeConfig:
    return VectorizeConfig.for_dataset(
        dataset, targets=targets, target_types=tuple(ObjectType[t.upper()] for t in target_types),
        max_neighbors=neighbors, max_polylines=polylines, points_per_polyline=points, break_distance_m=break_m,
        max_signals=signals,
    )


def _vectorize_options(f):  # noqa: ANN001, ANN202 - click decorator stack
    options = [
        click.option("--targets", type=click.Choice(["tracks_to_predict", "all"]), default="tracks_to_predict",
                     show_default=True, help="Which agents get a sample: the dataset's prediction targets, or "
                     "every agent valid at the current step."),
        click.option("--type", "target_types", type=click.Choice(_TYPES), multiple=True,
                     help="Keep only targets of this type (repeatable)."),
        click.option("--max-neighbors", default=64, show_default=True, help="Nearest other agents per sample."),
        click.option("--max-polylines", default=256, show_default=True, help="Nearest map segments per sample."),
        click.option("--points-per-polyline", default=20, show_default=True, help="Points per map segment."),
        click.option("--break-distance", default=1.0, show_default=True,
                     help="Split map features where consecutive points are farther apart (m)."),
        click.option("--max-signals", default=16, show_default=True, help="Nearest signalized lanes per sample."),
        click.option("--format", "fmt", type=click.Choice(["parquet", "npz"]), default="parquet",
                     show_default=True, help="Shard file format."),
        click.option("--overwrite", is_flag=True, help="Replace an existing shard folder."),
        click.option("--skip-corrupt", is_flag=True,
                     help="Skip corrupt or truncated records (and report how many) instead of stopping."),
        click.option("--quiet", "-q", is_flag=True, help="No progress bar."),
    ]
    for opt in reversed(options):
        f = opt(f)
    return f


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="kemp")
def main() -> None:
    """Convert motion-prediction datasets into agent-centric Parquet/NPZ shards."""


@main.command("womd")
@click.argument("inputs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--out", "-o", required=True, type=click.Path(path_type=Path), help="Output shard folder.")
@click.option("--decoder", type=click.Choice(["numba", "protobuf"]), default="numba", show_default=True,
              help="Scenario decoder: the fast wire-format decoder, or protobuf objects (reference).")
@_vectorize_options
def womd(inputs: tuple[Path, ...], out: Path, decoder: str, targets: str, target_types: tuple[str, ...],
         max_neighbors: int, max_polylines: int, points_per_polyline: int, break_distance: float,
         max_signals: int, fmt: str, overwrite: bool, skip_corrupt: bool, quiet: bool) -> None:
    """Convert WOMD Scenario TFRecord files (or folders of them) to shards in OUT.

    \b
    Example:
      kemp-preprocess womd /data/womd/validation --out shards/val
    """
    from kemp_data.womd import convert_womd

    with fail_on_error():
        config = _config("womd", targets, target_types, max_neighbors, max_polylines, points_per_polyline,
                         break_distance, max_signals)
        from kemp_data.pipeline import expand_inputs
        from kemp_data.womd import PATTERNS

        total = sum(p.stat().st_size for p in expand_inputs(inputs, PATTERNS))
        with progress_bar(total, disable=quiet) as update:
            summary = convert_womd(inputs, out, config, fmt=fmt, overwrite=overwrite, skip_corrupt=skip_corrupt,
                                   decoder=decoder, progress=update)  # type: ignore[arg-type]
    click.echo(summary.describe())


if __name__ == "__main__":
    sys.exit(main())
