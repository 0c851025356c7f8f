"""Waymo Open Motion Dataset adapter: the Scenario schema and its TFRecord files → Scene.

Converting to shards is kemp_data.conversion's (`convert_womd`).
"""

from __future__ import annotations

from kemp_data.womd.adapter import WomdFormatError, decode_scenario, read_womd_file
from kemp_data.womd.reader import PATTERNS, WomdReader

__all__ = ["PATTERNS", "WomdFormatError", "WomdReader", "decode_scenario", "read_womd_file"]


def __getattr__(name: str) -> object:
    """`kemp_data.womd.convert_womd` moved to kemp_data.conversion: the adapter no longer loads the conversion."""
    if name == "convert_womd":
        import warnings

        from kemp_data.conversion import convert_womd  # the deprecation alias: ignored by the layer contract

        warnings.warn("kemp_data.womd.convert_womd moved to kemp_data.conversion.convert_womd (removed in kemp 0.4)",
                      DeprecationWarning, stacklevel=2)
        return convert_womd
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
