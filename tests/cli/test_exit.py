"""kemp_cli._exit: a console script leaves its process without the interpreter's teardown, with the command's exit
status, after every other exit handler; anything else that imports kemp_cli exits as before."""

from __future__ import annotations

import subprocess
import sys
from importlib.metadata import entry_points
from pathlib import Path

import pytest
from click.testing import CliRunner

from kemp_cli._exit import FastExitCommand, FastExitGroup
from kemp_cli.shards import main as shards_main
from kemp_data.io.process import BROKEN_STDOUT
from tests._support.paths import WOMD_FIXTURES_DIR

# An object whose finalizer runs only in the interpreter's teardown: what the fast exit skips.
MARK = """
class _Mark:
    def __del__(self):
        print("teardown ran", flush=True)
_mark = _Mark()
"""


def _python(code: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=300,
                          check=False)


def test_every_console_script_leaves_fast() -> None:
    scripts = [ep for ep in entry_points(group="console_scripts") if ep.name.startswith("kemp-")]
    assert len(scripts) == 9
    for ep in scripts:
        assert isinstance(ep.load(), FastExitCommand | FastExitGroup), ep.name


@pytest.mark.parametrize(("argv", "status", "says"), [
    (["info", str(WOMD_FIXTURES_DIR)], 1, "error: "),  # a raw folder is not a shard folder: one line, status 1
    (["info", "--no-such-option"], 2, "No such option"),  # click's usage error
    (["--version"], 0, "kemp-shards (kemp)"),
])
def test_a_console_script_skips_the_teardown_and_keeps_its_status(argv: list[str], status: int, says: str) -> None:
    code = "import sys\nfrom kemp_cli.shards import main\n" + MARK + "sys.argv = ['kemp-shards', *sys.argv[1:]]\nmain()"
    proc = _python(code, *argv)
    assert proc.returncode == status, proc.stderr
    assert says in proc.stdout + proc.stderr
    assert "teardown ran" not in proc.stdout  # left with os._exit


def test_the_same_command_run_by_clirunner_or_imported_exits_as_usual() -> None:
    code = ("from click.testing import CliRunner\nfrom kemp_cli.shards import main\n" + MARK +
            "result = CliRunner().invoke(main, ['--version'])\nassert result.exit_code == 0, result.output\n")
    proc = _python(code)
    assert proc.returncode == 0, proc.stderr
    assert "teardown ran" in proc.stdout  # not armed: the interpreter tore itself down
    assert CliRunner().invoke(shards_main, ["--version"]).exit_code == 0  # and in this process, which goes on


def test_other_exit_handlers_run_first_and_the_status_is_kept(tmp_path: Path) -> None:
    ran = tmp_path / "ran"
    code = ("import atexit, sys\nimport kemp_cli._exit as fast\n" + MARK +
            f"atexit.register(lambda: open({str(ran)!r}, 'w').write('yes'))\n"
            "print('printed before the exit', end='')\n"  # still in stdout's buffer: flushed by the fast exit
            "fast._status[:] = [3]\n")
    proc = _python(code)
    assert proc.returncode == 3
    assert ran.read_text() == "yes"
    assert proc.stdout == "printed before the exit"


def test_stdout_that_cannot_be_flushed_exits_as_cpython_does() -> None:
    code = ("import sys\nimport kemp_cli._exit as fast\n"
            "class Closed:\n"
            "    def write(self, s): return len(s)\n"
            "    def flush(self): raise BrokenPipeError(32, 'Broken pipe')\n"
            "sys.stdout = Closed()\nfast._status[:] = [0]\n")
    assert _python(code).returncode == BROKEN_STDOUT


IMPORT_ALL = """
import importlib, pkgutil, sys
for package in ("kemp_data", "kemp_metrics", "kemp_cli", "kemp_viz", "kemp_model"):
    root = importlib.import_module(package)
    for module in pkgutil.walk_packages(root.__path__, package + "."):
        importlib.import_module(module.name)
sys.exit(3)
"""


def test_importing_every_kemp_module_leaves_a_programs_exit_status_as_it_was() -> None:
    """No module arms an exit of its own when imported (the scoring fork server's preload once did, in any
    process: a test importing every module then made pytest exit 0 whatever had failed)."""
    proc = _python(IMPORT_ALL)
    assert proc.returncode == 3, proc.stderr[-2000:]
