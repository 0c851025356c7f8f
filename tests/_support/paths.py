"""Where the tests find the repository and its generated fixtures."""

from __future__ import annotations

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
FIXTURES_DIR = REPO_ROOT / "fixtures"
WOMD_FIXTURES_DIR = FIXTURES_DIR / "womd"
