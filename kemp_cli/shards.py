"""`kemp-shards`: look at, check, merge, split, filter and upgrade shard folders."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import click

from kemp_cli._common import (
    CONTEXT,
    Output,
    fail_on_error,
    json_option,
    out_option,
    overwrite_option,
    quiet_option,
    verbose_option,
    version_option,
)
from kemp_cli._exit import FastExitGroup
from kemp_data.scene import ObjectType

_TYPES = [t.name.lower() for t in ObjectType if t != ObjectType.UNSET]
_FOLDER = click.Path(path_type=Path, file_okay=False)


def _common(f):
    """-q/--quiet, -v/--verbose, --version: on every subcommand."""
    return quiet_option(verbose_option(version_option(f)))


_out_option = out_option("The new folder.", folder=True)
_overwrite_option = overwrite_option("Replace OUT if it exists (only a kemp shard folder is ever replaced).")


def _written(manifest: dict[str, Any], out: Path) -> str:
    t = manifest["totals"]
    return (f"wrote {out}: {len(manifest['shards'])} shard(s), {t['scenarios']} scenarios, {t['samples']} samples, "
            f"{t['bytes_written']:,} bytes")


@click.group(cls=FastExitGroup, context_settings=CONTEXT)
@version_option
def main() -> None:
    """Look at, check, merge, split, filter and upgrade kemp shard folders.

    Every command that writes builds a complete folder with its own manifest beside OUT and renames it into
    place when done, and refuses to replace OUT without --overwrite.
    """


@main.command("info")
@click.argument("folder", type=_FOLDER)
@_common
@json_option("Write the description")
def info(folder: Path, quiet: bool, json_path: Path | None) -> None:
    """Describe a shard folder: dataset, format, counts, configuration, size.

    \b
    Example:
      kemp-shards info shards/val
      kemp-shards info shards/val --json -
    """
    from kemp_data.shards.folder import describe

    output = Output(quiet, json_path)
    with fail_on_error():
        d = describe(folder)
        output.json(d)
        cfg = d["config"]
        lines = [
            f"{folder}: kemp shards, schema version {d['schema_version']} (written by kemp {d['kemp_version']})",
            f"  dataset {d['dataset']}, format {d['format']} ({d['compression']}), {d['shards']} shard(s)",
            f"  scenarios {d['scenarios']:,}, samples {d['samples']:,}, from {d['sources']} source file(s)",
            f"  bytes {d['bytes']['total']:,} (samples {d['bytes']['samples']:,}, tracks {d['bytes']['tracks']:,}"
            + (f", maps {d['bytes']['maps']:,}" if "maps" in d["bytes"] else "") + ")",
            f"  map layout {d['map_layout']}" + (f": {d['map_segments']:,} map segments in maps/"
                                                 if d["map_layout"] == "table" else ": the map in every sample"),
            f"  config: history {cfg['num_history']}, future {cfg['num_future']}, targets {cfg['targets']}"
            + (f" of type {', '.join(t.lower() for t in cfg['target_types'])}" if cfg["target_types"] else "")
            + f", neighbours {cfg['max_neighbors']}, map segments {cfg['max_polylines']} x "
              f"{cfg['points_per_polyline']} points, signals {cfg['max_signals']}",
        ]
        if "derived_from" in d:
            src = ", ".join(i["folder"] for i in d["derived_from"]["inputs"])
            lines.append(f"  made by kemp-shards {d['derived_from']['command']} from {src}")
        output.say("\n".join(lines))


@main.command("verify")
@click.argument("folder", type=_FOLDER)
@_common
@json_option("Write {folder, ok, problems}")
def verify(folder: Path, quiet: bool, json_path: Path | None) -> None:
    """Check every file of a shard folder against its manifest: size, CRC-32C, row count, and no stray part
    files. Exit status 1 and one line per bad file if any is wrong.

    \b
    Example:
      kemp-shards verify shards/val
    """
    from kemp_data.shards.folder import verify as verify_folder
    from kemp_data.shards.manifest import file_entries, read_manifest

    output = Output(quiet, json_path)
    with fail_on_error():
        problems = verify_folder(folder)
        output.json({"folder": str(folder), "ok": not problems, "problems": problems})
        for p in problems:
            click.echo(f"error: {p}", err=True)
        if problems:
            sys.exit(1)
        m = read_manifest(folder)
        output.say(f"{folder}: ok ({sum(1 for _ in file_entries(m))} file(s) match the manifest)")


@main.command("merge")
@click.argument("folders", nargs=-1, required=True, type=_FOLDER)
@_out_option
@_overwrite_option
@_common
@json_option("Write the new manifest")
def merge(folders: tuple[Path, ...], out: Path, overwrite: bool, quiet: bool, json_path: Path | None) -> None:
    """Merge shard folders of the same dataset, format, compression and configuration into OUT (files copied
    as they are; no scenario may be in two of them).

    \b
    Example:
      kemp-shards merge shards/train-a shards/train-b --out shards/train
    """
    from kemp_data.shards.folder import merge as merge_folders

    output = Output(quiet, json_path)
    with fail_on_error():
        manifest = merge_folders(list(folders), out, overwrite=overwrite)
        output.json(manifest)
        output.say(_written(manifest, out))


@main.command("split")
@click.argument("folder", type=_FOLDER)
@_out_option
@click.option("--fraction", type=click.FloatRange(0, 1, min_open=True, max_open=True), required=True,
              help="The share of scenarios in the first part.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the draw of scenarios.")
@click.option("--names", default="train,val", show_default=True, help="The two parts' folder names in OUT.")
@_overwrite_option
@_common
@json_option("Write {part name: manifest}")
def split(folder: Path, out: Path, fraction: float, seed: int, names: str, overwrite: bool, quiet: bool,
          json_path: Path | None) -> None:
    """Split a shard folder by scenario into OUT/train and OUT/val (see --names): FRACTION of the scenarios,
    drawn with SEED, in the first; no scenario is in both.

    \b
    Example:
      kemp-shards split shards/train --out shards/train-split --fraction 0.9 --seed 0
    """
    from kemp_data.shards.folder import split as split_folder

    output = Output(quiet, json_path)
    with fail_on_error():
        parts = tuple(n.strip() for n in names.split(","))
        result = split_folder(folder, out, fraction=fraction, seed=seed, names=parts,  # type: ignore[arg-type]
                              overwrite=overwrite)
        output.json(result)
        for name, manifest in result.items():
            output.say(_written(manifest, out / name))


def _read_ids(path: Path) -> list[str]:
    try:
        text = path.read_text()
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the scenario ids ({exc.strerror or exc})") from None
    return [line.strip() for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")]


@main.command("filter")
@click.argument("folder", type=_FOLDER)
@_out_option
@click.option("--scenario-id", "ids", multiple=True, help="Keep this scenario (repeatable).")
@click.option("--scenario-ids", "ids_file", type=click.Path(path_type=Path, dir_okay=False),
              help="Keep the scenarios listed in this file (one id a line; # starts a comment).")
@click.option("--type", "types", type=click.Choice(_TYPES), multiple=True,
              help="Keep only targets of this type (repeatable).")
@click.option("--where", help="Keep the samples for which this SQL expression over the scalar columns is true "
              "(DuckDB; e.g. \"object_type = 1 AND difficulty = 2\").")
@_overwrite_option
@_common
@json_option("Write the new manifest")
def filter_(folder: Path, out: Path, ids: tuple[str, ...], ids_file: Path | None, types: tuple[str, ...],
            where: str | None, overwrite: bool, quiet: bool, json_path: Path | None) -> None:
    """Keep the samples of a shard folder that pass every filter given, in OUT. A scenario stays if it keeps a
    sample (with scenario ids alone: if it is named); its ground-truth targets are cut to the samples kept, so
    OUT is scored as it is.

    \b
    Example:
      kemp-shards filter shards/val --out shards/val-cyclists --type cyclist
      kemp-shards filter shards/val --out shards/val-hard --where "difficulty = 2"
      kemp-shards filter shards/val --out shards/val-few --scenario-ids ids.txt
    """
    from kemp_data.shards.folder import filter_folder

    output = Output(quiet, json_path)
    with fail_on_error():
        wanted = None
        if ids or ids_file is not None:
            wanted = list(ids) + (_read_ids(ids_file) if ids_file is not None else [])
        manifest = filter_folder(folder, out, scenario_ids_=wanted, object_types=types, where=where,
                                 overwrite=overwrite)
        output.json(manifest)
        output.say(_written(manifest, out))


@main.command("upgrade")
@click.argument("folder", type=_FOLDER)
@_out_option
@_overwrite_option
@_common
@json_option("Write the new manifest")
def upgrade(folder: Path, out: Path, overwrite: bool, quiet: bool, json_path: Path | None) -> None:
    """Rewrite a shard folder of schema version 1 (kemp 0.1) as version 2 in OUT: the same shards and arrays,
    in the samples/ + tracks/ layout with shaped columns and checksummed pages.

    \b
    Example:
      kemp-shards upgrade shards/val-v1 --out shards/val
    """
    from kemp_data.shards.folder import upgrade as upgrade_folder

    output = Output(quiet, json_path)
    with fail_on_error():
        manifest = upgrade_folder(folder, out, overwrite=overwrite)
        output.json(manifest)
        output.say(_written(manifest, out))


if __name__ == "__main__":
    main()
