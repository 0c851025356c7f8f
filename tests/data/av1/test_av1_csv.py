"""AV1 CSV parsing: step indexing with jittered timestamps and shuffled rows, the test split, and every bad
input refused with one line naming the file."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from kemp_data.av1 import Av1FormatError, parse_sequence_csv, read_av1_file
from kemp_data.av1.synthetic import CsvRows, synthetic_rows, write_sequence_csv
from kemp_data.conversion import ConversionOptions, convert_av1
from kemp_data.shards.reader import read_all

from _support.av1_reference import HEADER, tiny_csv_lines, write_lines


def test_steps_come_from_the_sorted_unique_jittered_timestamps(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    rows = synthetic_rows(rng, num_tracks=12, jitter_s=0.04)  # 0.06-0.14 s between frames, rows shuffled per step
    path = write_sequence_csv(tmp_path / "777.csv", rows)
    seq = parse_sequence_csv(path)
    times = np.unique(rows.timestamp)
    np.testing.assert_array_equal(seq.timestamps_s, times)
    assert np.ptp(np.diff(times)) > 0.03  # really jittered
    for t, tid, x, y in zip(rows.timestamp, rows.track_id, rows.x, rows.y, strict=True):
        i, s = seq.track_names.index(tid), int(np.searchsorted(times, t))
        assert seq.valid[i, s] and seq.xy[i, s, 0] == x and seq.xy[i, s, 1] == y
    assert seq.valid.sum() == len(rows.timestamp)
    assert seq.sequence_id == "777"


def test_file_row_order_does_not_matter(tmp_path: Path) -> None:
    lines = tiny_csv_lines()
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a = write_lines(tmp_path / "a" / "5.csv", lines)
    rng = np.random.default_rng(0)
    body = lines[1:]
    b = write_lines(tmp_path / "b" / "5.csv", [HEADER] + [body[i] for i in rng.permutation(len(body))])
    sa, sb = read_av1_file(a), read_av1_file(b)
    for name in ("position", "valid", "heading", "velocity"):
        np.testing.assert_array_equal(getattr(sa.tracks, name), getattr(sb.tracks, name))


def test_a_track_missing_timestamps_is_invalid_there(tmp_path: Path) -> None:
    lines = tiny_csv_lines()
    path = write_lines(tmp_path / "1.csv", lines)
    scene = read_av1_file(path)
    other = scene.track_names.index("00000000-0000-0000-0000-000000000007")
    np.testing.assert_array_equal(scene.tracks.valid[other], np.arange(50) < 5)
    assert np.all(scene.tracks.position[other, 5:] == 0) and np.all(scene.tracks.velocity[other, 5:] == 0)


def test_test_split_csv_has_twenty_steps_and_no_future(tmp_path: Path) -> None:
    path = write_lines(tmp_path / "9.csv", tiny_csv_lines(20))
    scene = read_av1_file(path)
    assert scene.tracks.num_steps == 20 and scene.current_index == 19
    out = tmp_path / "out"
    convert_av1([path], out)
    data = read_all(out)
    assert data["hist_valid"].all() and not data["fut_valid"].any()
    assert data["fut_xy"].shape == (1, 30, 2) and np.all(data["fut_xy"] == 0)


def test_extra_columns_are_ignored(tmp_path: Path) -> None:
    lines = tiny_csv_lines()
    lines = [lines[0] + ",EXTRA"] + [ln + ",1" for ln in lines[1:]]
    assert read_av1_file(write_lines(tmp_path / "1.csv", lines)).tracks.num_tracks == 3


def _edit(lines: list[str], row: int, col: int, value: str) -> list[str]:
    out = list(lines)
    cells = out[row].split(",")
    cells[col] = value
    out[row] = ",".join(cells)
    return out


AGENT = "00000000-0000-0000-0000-000000000042"
BAD = [
    ("empty_file", lambda ls: [""], "empty file"),
    ("header_only", lambda ls: ls[:1], "no rows after the header"),
    ("missing_column", lambda ls: [",".join(c for c in ln.split(",")[:5]) for ln in ls],
     r"missing column\(s\) CITY_NAME"),
    ("renamed_column", lambda ls: [ls[0].replace("X", "POS_X", 1)] + ls[1:], r"missing column\(s\) X "),
    ("text_in_x", lambda ls: _edit(ls, 4, 3, "abc"), r"not a valid AV1 forecasting CSV: .*abc"),
    ("short_row", lambda ls: ls[:2] + ["1,2,3"] + ls[2:],
     r"not a valid AV1 forecasting CSV: .*Expected 6 columns, got 3"),
    ("not_text", lambda ls: ["\x00\x01garbage"], r"missing column\(s\) TIMESTAMP"),
    ("text_in_timestamp", lambda ls: _edit(ls, 2, 0, "noon"), r"not a valid AV1 forecasting CSV: .*noon"),
    ("nan_in_y", lambda ls: _edit(ls, 3, 4, "NaN"), r"column Y is nan \(not finite\) in data row 3"),
    ("inf_in_x", lambda ls: _edit(ls, 3, 3, "inf"), r"column X is inf \(not finite\) in data row 3"),
    ("empty_x", lambda ls: _edit(ls, 6, 3, ""), r"column X is empty in data row 6"),
    ("empty_track_id", lambda ls: _edit(ls, 6, 1, ""), r"TRACK_ID is empty in data row 6"),
    ("duplicate_row", lambda ls: ls[:3] + [ls[2]] + ls[3:],
     rf"track {AGENT} has 2 rows at TIMESTAMP 315969652.5 \(one row per track and timestamp expected\)"),
    ("unknown_type", lambda ls: _edit(ls, 1, 2, "CAR"), r"OBJECT_TYPE 'CAR' in data row 1 is not one of AGENT"),
    ("two_agents", lambda ls: [ln.replace(",OTHERS,", ",AGENT,") for ln in ls], "2 AGENT tracks; exactly one"),
    ("no_agent", lambda ls: [ln.replace(",AGENT,", ",OTHERS,") for ln in ls], "0 AGENT tracks; exactly one"),
    ("mixed_type", lambda ls: _edit(ls, 5, 2, "OTHERS"), rf"track {AGENT} changes OBJECT_TYPE between rows"),
    ("two_cities", lambda ls: _edit(ls, 7, 5, "PIT"), r"CITY_NAME is not constant \(MIA, PIT\)"),
    ("thirty_timestamps", lambda ls: ls[: 1 + 2 * 30 + 5],
     r"30 distinct timestamps; expected 50 \(train/val: 20 observed \+ 30 future\) or 20 \(test"),
]


@pytest.mark.parametrize(("edit", "message"), [(e, m) for _, e, m in BAD], ids=[n for n, _, _ in BAD])
def test_bad_csv_is_refused_naming_the_file(tmp_path: Path, edit, message: str) -> None:
    path = write_lines(tmp_path / "13.csv", edit(tiny_csv_lines()))
    with pytest.raises(Av1FormatError, match=rf"^{re.escape(str(path))}: .*{message}") as info:
        parse_sequence_csv(path)
    assert "\n" not in str(info.value)
    # and a conversion stops on it, leaving nothing behind
    out = tmp_path / "out"
    with pytest.raises(Av1FormatError, match=re.escape(str(path))):
        convert_av1([path], out)
    assert not out.exists()


def test_skip_corrupt_skips_bad_files_and_counts_them(tmp_path: Path) -> None:
    good = write_lines(tmp_path / "1.csv", tiny_csv_lines())
    write_lines(tmp_path / "2.csv", tiny_csv_lines()[:1])
    summary = convert_av1([tmp_path], tmp_path / "out", options=ConversionOptions(skip_corrupt=True))
    assert summary.scenarios == 1 and summary.skipped_records == 1
    assert read_all(tmp_path / "out")["scenario_id"].tolist() == [good.stem]


def test_writer_keeps_full_precision(tmp_path: Path) -> None:
    rows = CsvRows(np.array([315969652.7215074]), ["a"], ["AGENT"], np.array([2661.0156381377387]),
                   np.array([1145.753051913686]), "PIT")
    text = write_sequence_csv(tmp_path / "x.csv", rows).read_text()
    assert text == f"{HEADER}\n315969652.7215074,a,AGENT,2661.0156381377387,1145.753051913686,PIT\n"
