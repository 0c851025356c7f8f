"""docs/reading-shards.md runs as written: its bash and python blocks run in order in a fresh folder (with
`fixtures` linked to the repository's), each exits 0, prints exactly the ```text block that follows it (where
one does), and prints the counts and shapes the page claims, which are checked here against the manifest's
totals and kemp's own reader rather than against numbers written into this file.

Nothing touches the network: Hugging Face datasets runs offline with its caches in the temporary folder.
"""

from __future__ import annotations

import ast
import importlib.util
import json
import os
import re
import subprocess
import sys
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

from _support.paths import REPO_ROOT

pytestmark = pytest.mark.slow  # every table tool over every shard format: the fast tier (-m "not slow") leaves it out

DOC = REPO_ROOT / "docs" / "reading-shards.md"
BIN = Path(sys.executable).parent
RUNNABLE = ("bash", "python")
BLOCK_TIMEOUT_S = 300


@dataclass(frozen=True)
class Block:
    lang: str
    code: str
    line: int  # of the opening fence
    output: str | None = None  # the ```text block that follows, if any

    @property
    def name(self) -> str:
        return f"{DOC.name}:{self.line} ({self.lang})"


@dataclass(frozen=True)
class Ran:
    block: Block
    returncode: int | None  # None: not run (a module it imports is not installed)
    stdout: str
    stderr: str
    missing: tuple[str, ...] = ()


def doc_blocks() -> list[Block]:
    """The fenced blocks of the page in order; a ```text block right after a runnable one is its output."""
    fence = re.compile(r"^```([\w-]*)\s*$")
    found: list[tuple[str, str, int]] = []
    lang: str | None = None
    body: list[str] = []
    start = 0
    for number, line in enumerate(DOC.read_text(encoding="utf-8").splitlines(), 1):
        if lang is None:
            m = fence.match(line)
            if m:
                lang, body, start = m.group(1), [], number
        elif line.strip() == "```":
            found.append((lang, "\n".join(body) + "\n", start))
            lang = None
        else:
            body.append(line)
    assert lang is None, f"{DOC}: the block opened at line {start} is never closed"
    blocks = []
    for i, (lang, code, line) in enumerate(found):
        if lang in RUNNABLE:
            nxt = found[i + 1] if i + 1 < len(found) else None
            blocks.append(Block(lang, code, line, nxt[1] if nxt and nxt[0] == "text" else None))
    return blocks


def imported_modules(code: str) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(code)):
        if isinstance(node, ast.Import):
            names |= {a.name.partition(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.add(node.module.partition(".")[0])
    return names


def _missing(code: str) -> tuple[str, ...]:
    return tuple(sorted(m for m in imported_modules(code) if importlib.util.find_spec(m) is None))


@pytest.fixture(scope="module")
def ran(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[Ran], Path]:
    """Every runnable block, run in order in a fresh working folder."""
    if not (BIN / "kemp-preprocess").exists() or not (BIN / "kemp-shards").exists():
        pytest.fail(f"kemp's console scripts are not installed beside {sys.executable} (pip install -e '.[test]')")
    root = tmp_path_factory.mktemp("reading-docs")
    work = root / "work"
    work.mkdir()
    (work / "fixtures").symlink_to(REPO_ROOT / "fixtures", target_is_directory=True)
    env = dict(os.environ)
    env.update({
        "PATH": f"{BIN}{os.pathsep}{env.get('PATH', '')}",
        "PYTHONPATH": os.pathsep.join([str(REPO_ROOT), *filter(None, [env.get("PYTHONPATH")])]),
        "HF_HOME": str(root / "hf"),
        "HF_DATASETS_CACHE": str(root / "hf" / "datasets"),
        "HF_DATASETS_OFFLINE": "1",
        "HF_HUB_OFFLINE": "1",
        "PYTHONDONTWRITEBYTECODE": "1",
    })
    results: list[Ran] = []
    for i, block in enumerate(doc_blocks()):
        if block.lang == "bash":
            cmd = ["bash", "-euo", "pipefail", "-c", block.code]
        else:
            missing = _missing(block.code)
            if missing:
                results.append(Ran(block, None, "", "", missing))
                continue
            script = root / f"block_{i:02d}.py"
            script.write_text(block.code, encoding="utf-8")
            cmd = [sys.executable, str(script)]
        proc = subprocess.run(cmd, cwd=work, env=env, capture_output=True, text=True, timeout=BLOCK_TIMEOUT_S,
                              check=False)
        results.append(Ran(block, proc.returncode, proc.stdout, proc.stderr))
        if block.lang == "bash" and proc.returncode != 0:
            break  # the later blocks read what this one makes
    return results, work


@pytest.fixture(scope="module")
def truth(ran: tuple[list[Ran], Path]) -> dict:
    """What the folders hold, from the manifest and kemp's reader (independent of the tools under test)."""
    _, work = ran
    folder = work / "out" / "shards"
    if not (folder / "manifest.json").is_file():
        pytest.fail(f"the page's first block made no {folder}")
    from kemp_data.shards.reader import read_all
    from kemp_data.shards.tracks import iter_scenario_tracks

    manifest = json.loads((folder / "manifest.json").read_text())
    cols = read_all(folder, columns=["scenario_id", "object_type"])
    per_scenario = Counter(cols["scenario_id"].tolist())
    num_tracks = {st.scenario_id: len(st.track_id) for st in iter_scenario_tracks(folder)}
    return {
        "samples": int(manifest["totals"]["samples"]),
        "scenarios": int(manifest["totals"]["scenarios"]),
        "shards": len(manifest["shards"]),
        "with_samples": len(per_scenario),
        "per_scenario": sorted((sid, k, num_tracks[sid]) for sid, k in per_scenario.items()),
        "per_type": dict(sorted(Counter(int(t) for t in cols["object_type"]).items())),
        "shape": {k: tuple(v["shape"]) for k, v in manifest["columns"].items()},
        "manifest": manifest,
        "arrow_manifest": json.loads((work / "out" / "shards-arrow" / "manifest.json").read_text()),
        "table_manifest": json.loads((work / "out" / "shards-table" / "manifest.json").read_text()),
        "first_sample_segments": int((read_all(folder, ["map_valid"])["map_valid"][0].any(axis=1)).sum()),
    }


def _tail(text: str, n: int = 3000) -> str:
    return text[-n:]


def test_the_page_has_its_blocks() -> None:
    blocks = doc_blocks()
    assert blocks[0].lang == "bash" and "kemp-preprocess womd fixtures/womd --out out/shards " in blocks[0].code
    assert "--format arrow" in blocks[0].code
    assert sum(b.lang == "python" for b in blocks) >= 10


def test_every_block_exits_0(ran: tuple[list[Ran], Path]) -> None:
    results, _ = ran
    failed = [r for r in results if r.returncode not in (0, None)]
    assert not failed, "\n\n".join(f"{r.block.name} exited {r.returncode}:\n{_tail(r.stderr)}" for r in failed)
    assert len(results) == len(doc_blocks())
    not_run = [f"{r.block.name} (needs {', '.join(r.missing)})" for r in results if r.returncode is None]
    assert not not_run, "not run, a module of the test extra is not installed: " + "; ".join(not_run)


def test_every_documented_output_is_what_the_block_prints(ran: tuple[list[Ran], Path]) -> None:
    results, _ = ran
    wrong = [r for r in results if r.returncode == 0 and r.block.output is not None
             and r.stdout.rstrip() != r.block.output.rstrip()]
    assert not wrong, "\n\n".join(f"{r.block.name} printed\n{r.stdout}\nbut the page shows\n{r.block.output}"
                                  for r in wrong)


def test_every_python_block_shows_its_output() -> None:
    bare = [b.name for b in doc_blocks() if b.lang == "python" and b.output is None]
    assert not bare, f"python blocks without a ```text block of their output: {bare}"


# ----------------------------------------------------------------------------------------------------------------
# The claims of each block, checked against the truth. Each check names a snippet found in exactly one block.


def _value(stdout: str, key: str) -> str:
    """What follows `key:` on the first line that starts with it."""
    for line in stdout.splitlines():
        if line.strip().startswith(f"{key}:"):
            return line.strip()[len(key) + 1 :].strip()
    raise AssertionError(f"no line '{key}: ...' in the output:\n{stdout}")


def _ints(text: str) -> list[int]:
    return [int(x) for x in re.findall(r"-?\d+", text)]


def _shape(*dims: int) -> str:
    return str(tuple(dims))


def _check_pandas(out: str, t: dict) -> None:
    n, (h, c) = t["samples"], t["shape"]["hist_xy"]
    assert _value(out, "samples") == f"{n} scenarios: {t['scenarios']}"
    assert _value(out, "hist_xy") == f"object ndarray {_shape(h)} {_shape(c)} float32"
    assert _value(out, "stacked") == f"{_shape(n, h, c)} float32"
    assert _value(out, "joined") == f"{n} rows"
    assert ast.literal_eval(_value(out, "per object_type")) == t["per_type"]
    assert _value(out, "pyarrow backend").startswith("fixed_size_list<")


def _polars_array(shape: tuple[int, ...]) -> str:
    return f"Array(Float32, shape={shape})"


def _check_polars(out: str, t: dict) -> None:
    n = t["samples"]
    assert _value(out, "hist_xy") == _polars_array(t["shape"]["hist_xy"])
    assert "shape=(11, 2)" in _value(out, "hist_xy")  # the WOMD default the page names
    assert _value(out, "map_xy") == _polars_array(t["shape"]["map_xy"])
    assert int(_value(out, "samples")) == n
    assert _value(out, "numpy") == f"{_shape(n, *t['shape']['hist_xy'])} float32"
    assert _value(out, "joined") == f"{n} rows"
    assert dict(ast.literal_eval(_value(out, "per object_type"))) == t["per_type"]


def _duckdb_array(shape: tuple[int, ...]) -> str:
    return "FLOAT" + "".join(f"[{d}]" for d in reversed(shape))


def _check_duckdb_parquet(out: str, t: dict) -> None:
    n = t["samples"]
    assert int(_value(out, "samples")) == n
    assert ast.literal_eval(_value(out, "types")) == ("FLOAT[][]", "FLOAT[][][]")
    assert ast.literal_eval(_value(out, "lengths")) == t["shape"]["hist_xy"]
    assert _value(out, "cast") == _duckdb_array(t["shape"]["hist_xy"]) == "FLOAT[2][11]"
    assert _value(out, "joined") == f"{n} rows in {t['with_samples']} scenarios"
    rows = [ast.literal_eval(line.strip()) for line in out.splitlines() if line.startswith("  (")]
    assert rows == t["per_scenario"]  # (scenario, its samples, num_tracks of its tracks row)
    assert _value(out, "via pyarrow") == "FLOAT[2][11]"


def _check_pyarrow_parquet(out: str, t: dict) -> None:
    n, (h, c) = t["samples"], t["shape"]["hist_xy"]
    assert _value(out, "samples") == f"{n} in {t['shards']} files"
    assert _value(out, "hist_xy") == (f"fixed_size_list<element: fixed_size_list<element: float not null>[{c}] "
                                      f"not null>[{h}]")
    assert _value(out, "pedestrians") == f"{_shape(t['per_type'].get(2, 0), h, c)} float32"
    assert _value(out, "joined") == f"{n} rows"


def _check_datasets_parquet(out: str, t: dict) -> None:
    s = t["shape"]
    assert int(_value(out, "samples")) == t["samples"]
    h, c = s["hist_xy"]
    assert _value(out, "hist_xy") == f"List(List(Value('float32'), length={c}), length={h})"
    assert _value(out, "one sample") == f"{_shape(*s['hist_xy'])} float32" == "(11, 2) float32"
    k = min(4, t["samples"])
    assert _value(out, "batch") == " ".join(_shape(k, *s[c]) for c in ("hist_xy", "fut_xy", "map_xy"))


def _check_kemp(out: str, t: dict) -> None:
    s = t["shape"]
    for folder, manifest in (("out/shards", None), ("out/shards-arrow", t["arrow_manifest"])):
        totals = manifest["totals"] if manifest else t
        section = out.split(f"{folder} ", 1)[1].split("\nout/", 1)[0]
        assert section.splitlines()[0] == f"{totals['samples']} samples, {totals['scenarios']} scenarios"
        sizes = [_ints(line)[0] for line in section.splitlines() if line.strip().startswith("batch:")]
        assert sum(sizes) == totals["samples"] and max(sizes) <= 8
        for line in section.splitlines():
            if line.strip().startswith("batch:"):
                m = _ints(line)[0]
                assert line.strip() == f"batch: ({m},) {_shape(m, *s['hist_xy'])} {_shape(m, *s['map_xy'])}"
        assert _value(section, "read_all") == (f"{len(s)} columns, nbr_xy "
                                               f"{_shape(totals['samples'], *s['nbr_xy'])}")
        assert _ints(_value(section, "tracks"))[0] == totals["scenarios"]
        cfg = t["manifest"]["config"]  # WOMD: 11 + 80 = 91 steps; 7 state features
        assert _value(section, "tracks").endswith(f", {cfg['num_history'] + cfg['num_future']}, 7)")


def _check_torch(out: str, t: dict) -> None:
    n, s = t["samples"], t["shape"]
    assert _value(out, "samples") == f"{n} of {n}"
    sizes = []
    for line in out.splitlines():
        if line.startswith("batch:"):
            m = _ints(line)[0]
            sizes.append(m)
            assert line == f"batch: {_shape(m, *s['hist_xy'])} torch.float32 {_shape(m, *s['fut_xy'])} ndarray"
    assert sum(sizes) == n and all(m == 5 for m in sizes[:-1])


def _check_polars_ipc(out: str, t: dict) -> None:
    n = t["arrow_manifest"]["totals"]["samples"]
    assert _value(out, "hist_xy") == _polars_array(t["shape"]["hist_xy"])
    assert int(_value(out, "samples")) == n == t["samples"]
    assert _value(out, "joined") == f"{n} rows"
    assert _value(out, "pandas, one file") == f"({t['arrow_manifest']['shards'][0]['samples']}, 2)"


def _check_pyarrow_duckdb_ipc(out: str, t: dict) -> None:
    n, (h, c) = t["arrow_manifest"]["totals"]["samples"], t["shape"]["hist_xy"]
    assert _value(out, "samples").startswith(f"{n} hist_xy: fixed_size_list<")
    assert _value(out, "pandas") == f"({n}, 2)"
    assert int(_value(out, "duckdb")) == n
    assert ast.literal_eval(_value(out, "types")) == (_duckdb_array((h, c)), _duckdb_array(t["shape"]["map_xy"]))
    assert _value(out, "joined") == f"{n} rows"


def _check_duckdb_no_ipc(out: str, t: dict) -> None:
    assert _value(out, "read_parquet") == "True read_arrow: False"
    assert _value(out, "arrow extension listed") == "False"
    assert "No extension found that is capable of reading the file" in _value(out, "BinderException")


def _check_datasets_ipc(out: str, t: dict) -> None:
    n, s = t["arrow_manifest"]["totals"]["samples"], t["shape"]
    assert int(_value(out, "samples")) == n
    k = min(4, n)
    assert _value(out, "batch") == f"{_shape(k, *s['hist_xy'])} {_shape(k, *s['fut_xy'])}"


def _check_map_table(out: str, t: dict) -> None:
    m = t["table_manifest"]
    assert m["map_layout"] == "table" and m["totals"]["samples"] == t["samples"]
    assert _value(out, "samples") == f"{t['samples']} map_segment: fixed_size_list<element: int32 not null>" \
                                      f"[{t['shape']['map_xy'][0]}]"
    rows = sum(s["maps_rows"] for s in m["shards"])
    assert _value(out, "maps") == f"{rows} rows; " + "DOUBLE" + "".join(f"[{d}]" for d in reversed(
        t["shape"]["map_xy"][1:]))
    assert _value(out, "same arrays as out/shards") == "True"
    assert _value(out, "sample 0") == f"{t['first_sample_segments']} segments; its map_xy: True"


def _check_verify(out: str, t: dict) -> None:
    files = 2 * t["shards"]
    assert out.splitlines() == [f"out/shards: ok ({files} file(s) match the manifest)",
                                f"out/shards-arrow: ok ({files} file(s) match the manifest)"]


def _check_page_crcs(out: str, t: dict) -> None:
    lines = out.splitlines()
    assert [_ints(line.split(".parquet", 1)[1])[0] for line in lines[:-1]] == [
        s["samples"] for s in t["manifest"]["shards"]]
    assert _value(out, "dataset") == f"{t['samples']} rows, page CRCs checked"


CHECKS: dict[str, Callable[[str, dict], None]] = {
    'pd.read_parquet("out/shards/samples")': _check_pandas,
    'pl.scan_parquet("out/shards/samples/*.parquet")': _check_polars,
    "read_parquet('out/shards/samples/*.parquet')": _check_duckdb_parquet,
    'samples = ds.dataset("out/shards/samples")': _check_pyarrow_parquet,
    'load_dataset("parquet", data_dir="out/shards/samples"': _check_datasets_parquet,
    "iter_batches(folder": _check_kemp,
    "ShardDataset(": _check_torch,
    'pl.scan_ipc("out/shards-arrow/samples/*.arrow")': _check_polars_ipc,
    'ds.dataset("out/shards-arrow/samples", format="ipc")': _check_pyarrow_duckdb_ipc,
    "duckdb_functions()": _check_duckdb_no_ipc,
    'load_dataset("arrow", data_dir="out/shards-arrow/samples"': _check_datasets_ipc,
    "kemp-shards verify out/shards": _check_verify,
    'ds.dataset("out/shards-table/maps")': _check_map_table,
    "page_checksum_verification=True": _check_page_crcs,
}


def test_every_python_block_is_checked() -> None:
    unchecked = [b.name for b in doc_blocks() if b.lang == "python" and not any(k in b.code for k in CHECKS)]
    assert not unchecked, f"python blocks no check of this test covers: {unchecked}"


@pytest.mark.parametrize("snippet", list(CHECKS))
def test_block_prints_what_the_page_claims(snippet: str, ran: tuple[list[Ran], Path], truth: dict) -> None:
    results, _ = ran
    hits = [r for r in results if snippet in r.block.code]
    assert len(hits) == 1, f"{len(hits)} blocks contain {snippet!r}, expected 1"
    r = hits[0]
    assert r.returncode is not None, f"{r.block.name} not run: {', '.join(r.missing)} not installed (the test extra)"
    assert r.returncode == 0, f"{r.block.name} exited {r.returncode}:\n{_tail(r.stderr)}"
    CHECKS[snippet](r.stdout, truth)


# ----------------------------------------------------------------------------------------------------------------
# The page's last claim: a flipped bit in a Parquet page is silent but for the CRCs.


def test_a_flipped_bit_in_a_page_is_caught_only_by_the_crcs(ran: tuple[list[Ran], Path], tmp_path: Path) -> None:
    import shutil

    import pyarrow as pa
    import pyarrow.dataset as ds
    import pyarrow.parquet as pq

    from kemp_data.shards.folder import verify
    from kemp_data.shards.reader import ShardError, read_all

    _, work = ran
    folder = tmp_path / "shards"
    shutil.copytree(work / "out" / "shards", folder)
    path = folder / json.loads((folder / "manifest.json").read_text())["shards"][0]["file"]
    original = path.read_bytes()
    good = pq.read_table(path).column("origin_x").to_pylist()
    meta = pq.ParquetFile(path).metadata
    chunk = next(meta.row_group(0).column(i) for i in range(meta.num_columns)
                 if meta.row_group(0).column(i).path_in_schema == "origin_x")
    silent = None
    for offset in range(chunk.data_page_offset, chunk.data_page_offset + chunk.total_compressed_size):
        data = bytearray(original)
        data[offset] ^= 0x01
        path.write_bytes(bytes(data))
        try:
            values = pq.read_table(path).column("origin_x").to_pylist()
        except (OSError, pa.ArrowException):  # most flips break the page: an error, not wrong numbers
            continue
        if values != good:
            silent = offset
            break
    assert silent is not None, "no single-bit flip in the origin_x page reads back silently wrong"

    assert ds.dataset(path).to_table().column("origin_x").to_pylist() != good
    import pandas as pd
    assert pd.read_parquet(path)["origin_x"].tolist() != good
    import polars as pl
    assert pl.read_parquet(path)["origin_x"].to_list() != good
    import duckdb
    assert [r[0] for r in duckdb.sql(f"SELECT origin_x FROM read_parquet('{path}')").fetchall()] != good

    with pytest.raises(OSError, match="CRC checksum verification failed"):
        pq.ParquetFile(path, page_checksum_verification=True).read()
    with pytest.raises(ShardError, match="damaged: CRC-32C"):
        read_all(folder)
    problems = verify(folder)
    assert len(problems) == 1 and str(path) in problems[0]
