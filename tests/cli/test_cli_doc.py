"""docs/cli.md is the commands' own --help: regenerate it with tools/gen_cli_doc.py when options change."""

from __future__ import annotations

import subprocess
import sys

from _support.paths import REPO_ROOT

ROOT = REPO_ROOT


def test_cli_reference_is_current() -> None:
    proc = subprocess.run([sys.executable, str(ROOT / "tools" / "gen_cli_doc.py"), "--check"], capture_output=True,
                          text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
