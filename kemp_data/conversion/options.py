"""`ConversionOptions`: how a conversion runs and writes, the same for every dataset.

One frozen object shared by the converters (`convert_womd`, `convert_av1`, `convert_av2`, `convert`) and the
command line (`kemp-preprocess`'s shared options build it once), so an option means one thing everywhere and is
checked in one place. What a dataset's data means (targets, maps, per-shard grouping, the decoder) stays a
parameter of its converter; how vectors are cut is `kemp_data.vectorize.config.VectorizeConfig`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, fields
from typing import Any

from kemp_data.conversion.executors import EXECUTORS
from kemp_data.conversion.results import ConversionError
from kemp_data.shards.schema import MAP_LAYOUTS
from kemp_data.shards.writer import FORMATS, resolve_compression

__all__ = ["ConversionOptions", "options_from"]


@dataclass(frozen=True)
class ConversionOptions:
    """fmt: the shard format (`kemp_data.shards.writer.FORMATS`: parquet, arrow, npz).
    compression: a codec of that format (None: its default; recorded in the manifest).
    overwrite: replace an existing shard folder (else refused). resume: continue an interrupted run of the same
        inputs and options, keeping its finished shards.
    skip_corrupt: skip records (or files) that cannot be read, each reported with its file and offset, instead
        of stopping at the first.
    workers: processes (or Ray tasks) converting shards in parallel; the output never depends on it.
    executor: "local" (worker processes) or "ray" (a local Ray instance, or the cluster at `address`).
    records_per_shard: cut large files into shards of at most that many records (readers that can cut a file:
        WOMD); None or 0: one shard per file (or per group of files).
    map_layout: "samples" (each sample holds its map arrays; schema version 2) or "table" (each scenario's map
        segments once, in maps/, and each sample the rows it uses; version 3; Parquet or Arrow IPC). kemp's
        readers give the same arrays from both (docs/shards.md#map-layout).
    """

    fmt: str = "parquet"
    compression: str | None = None
    overwrite: bool = False
    resume: bool = False
    skip_corrupt: bool = False
    workers: int = 1
    executor: str = "local"
    address: str | None = None
    records_per_shard: int | None = None
    map_layout: str = "samples"

    def __post_init__(self) -> None:
        if self.fmt not in FORMATS:
            raise ConversionError(f"unknown format {self.fmt!r} (choose from {', '.join(FORMATS)})")
        try:
            resolve_compression(self.fmt, self.compression)
        except ValueError as exc:
            raise ConversionError(str(exc)) from None
        if self.map_layout not in MAP_LAYOUTS:
            raise ConversionError(f"unknown map layout {self.map_layout!r} (choose from {', '.join(MAP_LAYOUTS)})")
        if self.map_layout == "table" and self.fmt == "npz":
            raise ConversionError("--map-layout table needs --format parquet or arrow (npz shards hold the map in "
                                  "every sample)")
        if self.executor not in EXECUTORS:
            raise ConversionError(f"unknown executor {self.executor!r} (choose from {', '.join(EXECUTORS)})")
        if self.workers < 1:
            raise ConversionError(f"workers must be >= 1, not {self.workers}")
        if self.records_per_shard is not None and self.records_per_shard < 0:
            raise ConversionError(f"records per shard must be >= 1 (or 0: whole files), not {self.records_per_shard}")
        if self.records_per_shard == 0:
            object.__setattr__(self, "records_per_shard", None)

    @property
    def resolved_compression(self) -> str:
        """The codec actually used: `compression`, or the format's default."""
        return resolve_compression(self.fmt, self.compression)


def options_from(function: str, options: ConversionOptions | None, legacy: dict[str, Any]) -> ConversionOptions:
    """The options of a converter call: `options`, or (deprecated, until kemp 0.4) the keyword options the
    converters took before `ConversionOptions` (``convert_womd(..., fmt="arrow", workers=2)``)."""
    if not legacy:
        return options or ConversionOptions()
    known = {f.name for f in fields(ConversionOptions)}
    unknown = [k for k in legacy if k not in known]
    if unknown:
        raise TypeError(f"{function}() got an unexpected keyword argument {unknown[0]!r}")
    given = ", ".join(f"{k}=" for k in legacy)
    if options is not None:
        raise TypeError(f"{function}(): both options= and {given} given; put them all in options")
    warnings.warn(f"{function}({given}): pass options=ConversionOptions(...) instead (the keywords go in kemp 0.4)",
                  DeprecationWarning, stacklevel=3)
    return ConversionOptions(**legacy)
