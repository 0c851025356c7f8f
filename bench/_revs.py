"""Side-by-side runs of this checkout and a git revision: a temporary worktree for the revision, and the code
that makes a child process import the tree it runs in (never the editable install's)."""

from __future__ import annotations

import contextlib
import os
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# Put first in a `python -c` child's code: run from inside a tree (its working folder comes first on sys.path,
# before the editable install's finder), it checks that kemp comes from the tree named by argv[1].
CHECK_TREE = ("import sys, kemp_data; assert kemp_data.__file__.startswith(sys.argv[1]), kemp_data.__file__; ")


@contextlib.contextmanager
def revision_trees(rev: str | None, prefix: str) -> Iterator[tuple[Path, dict[str, Path]]]:
    """(a scratch folder, {name: tree}): this checkout, and `rev` checked out in a temporary worktree (removed
    after) when given."""
    with tempfile.TemporaryDirectory(prefix=prefix) as tmp:
        work = Path(tmp)
        trees = {"this checkout": REPO}
        if rev is None:
            yield work, trees
            return
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "-q", "--detach", str(work / "rev"), rev],
                       check=True)
        try:
            yield work, {**trees, rev: work / "rev"}
        finally:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(work / "rev")], check=False)


def tree_env(tree: Path, **extra: str) -> dict[str, str]:
    """The environment of a child that runs `tree`'s code."""
    return {**os.environ, "PYTHONPATH": str(tree), **extra}
