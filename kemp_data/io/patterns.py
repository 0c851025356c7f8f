"""Which files of a folder are each dataset's raw input, by name (`kemp_data.io.fs.folder_files` takes them).

One place for the adapters (each reader's ``PATTERNS``), the commands and the pictures; a module of constants
only, so that a command can list its raw inputs before importing any adapter (kemp-score decides from them,
first thing, whether it will decode in worker processes).
"""

from __future__ import annotations

__all__ = ["AV1_PATTERNS", "AV2_PATTERNS", "WOMD_PATTERNS"]

WOMD_PATTERNS = ("*.tfrecord", "*.tfrecord-*")  # Scenario TFRecords, and the release's *.tfrecord-00000-of-00150
AV1_PATTERNS = ("*.csv",)  # forecasting sequences
AV2_PATTERNS = ("scenario_*.parquet", "*/scenario_*.parquet")  # a scenario folder's parquet, or a split of them
