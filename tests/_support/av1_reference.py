"""Plain reference readers for AV1 files (the csv module, no project code), and small CSV builders."""

from __future__ import annotations

import csv
from pathlib import Path

HEADER = "TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME"


def reference_rows(path: Path) -> dict[tuple[str, int], tuple[float, float, str]]:
    """{(TRACK_ID, step): (X, Y, OBJECT_TYPE)} read with the csv module, steps from the sorted timestamps."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    times = sorted({float(r["TIMESTAMP"]) for r in rows})
    step = {t: i for i, t in enumerate(times)}
    return {(r["TRACK_ID"], step[float(r["TIMESTAMP"])]): (float(r["X"]), float(r["Y"]), r["OBJECT_TYPE"])
            for r in rows}


def reference_times(path: Path) -> list[float]:
    with open(path, newline="") as f:
        return sorted({float(r["TIMESTAMP"]) for r in csv.DictReader(f)})


def write_lines(path: Path, lines: list[str]) -> Path:
    """A CSV file from raw text lines (for malformed inputs)."""
    path.write_text("\n".join(lines) + "\n")
    return path


def tiny_csv_lines(num_steps: int = 50, *, dt: float = 0.1) -> list[str]:
    """A minimal valid sequence: AV, AGENT (both at every step) and one OTHERS track for the first 5 steps."""
    lines = [HEADER]
    for k in range(num_steps):
        t = 315969652.5 + k * dt
        lines.append(f"{t!r},00000000-0000-0000-0000-000000000000,AV,{100 + k * 1.0!r},200.0,MIA")
        lines.append(f"{t!r},00000000-0000-0000-0000-000000000042,AGENT,{110 + k * 0.5!r},{210 + k * 0.5!r},MIA")
        if k < 5:
            lines.append(f"{t!r},00000000-0000-0000-0000-000000000007,OTHERS,90.0,190.0,MIA")
    return lines


def first_timestamps_only(src: Path, dst: Path, num: int = 20) -> Path:
    """A test-split version of a train/val CSV: the rows of its first `num` timestamps, text unchanged."""
    lines = src.read_text().splitlines()
    keep = set(sorted({float(ln.split(",", 1)[0]) for ln in lines[1:]})[:num])
    dst.write_text("\n".join([lines[0]] + [ln for ln in lines[1:] if float(ln.split(",", 1)[0]) in keep]) + "\n")
    return dst
