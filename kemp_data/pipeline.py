"""Deprecated: the conversion is the package kemp_data.conversion (removed in kemp 0.4)."""

from __future__ import annotations

import warnings

from kemp_data.conversion import *  # noqa: F403
from kemp_data.conversion import __all__  # noqa: F401

warnings.warn("kemp_data.pipeline moved to kemp_data.conversion (removed in kemp 0.4)", DeprecationWarning,
              stacklevel=2)
