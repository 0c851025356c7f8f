"""Waymo Open Motion Dataset adapter: the Scenario schema and its TFRecord files → Scene.

Converting to shards is kemp_data.conversion's (`convert_womd`).
"""

from __future__ import annotations

from kemp_data.womd.adapter import WomdFormatError, decode_scenario, read_womd_file
from kemp_data.womd.reader import PATTERNS, WomdReader

__all__ = ["PATTERNS", "WomdFormatError", "WomdReader", "decode_scenario", "read_womd_file"]
