"""Waymo Open Motion Dataset adapter: the Scenario schema and its TFRecord files → Scene.

Converting to shards is kemp_data.conversion's (`convert_womd`).
"""

from __future__ import annotations

from kemp_data.io.moved import moved_names
from kemp_data.womd._wire import decoder_in_cache
from kemp_data.womd.adapter import WomdFormatError, decode_scenario, read_womd_file
from kemp_data.womd.reader import PATTERNS, WomdReader

__all__ = ["PATTERNS", "WomdFormatError", "WomdReader", "decode_scenario", "decoder_in_cache", "read_womd_file"]

__getattr__ = moved_names(__name__, {"convert_womd": "kemp_data.conversion:convert_womd"})
