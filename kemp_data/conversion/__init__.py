"""Conversion: input files → shard tasks → an executor → a shard folder with a manifest.

- ``plan``: which files (or record spans) each shard holds, and the run's fingerprint;
- ``worker``: one shard task (read, vectorize, write the shard and its tracks table, its done-file);
- ``executors``: local worker processes or Ray tasks;
- ``staging``: the folder's lock, staging folder, resume checks and commit;
- ``options``: ``ConversionOptions``, how a run runs and writes (shared by the converters and the CLI);
- ``run``: ``convert``, which composes them; ``datasets``: ``convert_womd`` / ``convert_av1`` / ``convert_av2``;
- ``results``: what a conversion reports (errors, per-shard results, the summary).
"""

from __future__ import annotations

from kemp_data.conversion.datasets import convert_av1, convert_av2, convert_womd
from kemp_data.conversion.executors import EXECUTORS
from kemp_data.conversion.options import ConversionOptions
from kemp_data.conversion.plan import SceneReader, chunk_files, expand_inputs
from kemp_data.conversion.results import ConversionError, ConversionSummary, SourceResult, WorkerDied
from kemp_data.conversion.run import convert, summary_dict

__all__ = [
    "EXECUTORS", "ConversionError", "ConversionOptions", "ConversionSummary", "SceneReader", "SourceResult",
    "WorkerDied", "chunk_files", "convert", "convert_av1", "convert_av2", "convert_womd", "expand_inputs",
    "summary_dict",
]
