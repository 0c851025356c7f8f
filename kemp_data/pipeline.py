"""Moved: the conversion is the package `kemp_data.conversion` (this alias goes in kemp 0.4)."""

from kemp_data.io.moved import moved_names

__getattr__ = moved_names(__name__, {name: f"kemp_data.conversion:{name}" for name in (
    "ConversionError", "ConversionSummary", "SourceResult", "WorkerDied", "chunk_files", "convert", "convert_av1",
    "convert_av2", "convert_womd", "expand_inputs", "summary_dict")})
