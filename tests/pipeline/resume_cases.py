"""Sizes of the conversion fault tests' inputs (tests/pipeline/conftest.py makes them)."""

NUM_FILES = 16
PER_FILE = 3
