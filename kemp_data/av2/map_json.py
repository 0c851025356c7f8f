"""Argoverse 2 per-scenario map JSON (`log_map_archive_<id>.json`, spec §3.3) → `MapFeatures`, and a writer.

Features, in this order (each group sorted by id, so the file's key order never matters):
- LANE: one per lane segment, the JSON `centerline` if present, else the midpoint of the left and right
  boundaries each resampled to 10 points by arc length (av2's `compute_midpoint_line` with
  NUM_CENTERLINE_INTERP_PTS = 10); lane_type VEHICLE → LANE_SURFACE_STREET, BIKE → LANE_BIKE, BUS →
  LANE_SURFACE_STREET (no bus-lane code); predecessors/successors → entry/exit lanes (they may name lanes
  outside the local map); is_intersection → LaneFlag.INTERSECTION.
- ROAD_LINE: the painted lane boundaries (`*_lane_mark_type` other than NONE), type by MARK_TYPE_MAP; a
  boundary shared by two neighbouring lanes (same points, either direction, same mark) is kept once. id =
  BOUNDARY_ID_OFFSET + 2 * lane id (+ 1 for the right boundary).
- CROSSWALK: the pedestrian crossings as polygons [edge1[0], edge1[1], edge2[1], edge2[0]].
- DRIVABLE_AREA: the drivable areas as polygons (`area_boundary`, a repeated closing vertex dropped).
Polygons are implicitly closed (`MapFeatures`). Every polyline is then densified to `spacing_m` (default
0.5 m, WOMD's spacing; original vertices kept). Points are x, y, z in the city frame, metres (the
JSON centerline's z is 0.0 as in the file).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from kemp_data.io.atomic import write_text
from kemp_data.polylines import densify, resample_arc
from kemp_data.scene import LaneFlag, MapFeatures, MapKind, PolylineType, Ragged

NUM_CENTERLINE_INTERP_PTS = 10
BOUNDARY_ID_OFFSET = 10**12
LANE_TYPE_MAP = {"VEHICLE": PolylineType.LANE_SURFACE_STREET, "BIKE": PolylineType.LANE_BIKE,
                 "BUS": PolylineType.LANE_SURFACE_STREET}
# AV2 LaneMarkType → PolylineType (WOMD's road-line types). Approximations: mixed dash/solid yellow is WOMD's
# "passing double yellow"; mixed dash/solid white has no WOMD type and becomes solid double white; double
# dashed white becomes broken single white; blue and UNKNOWN marks are ROAD_LINE_UNKNOWN. NONE (no paint,
# virtual boundaries) gives no feature.
MARK_TYPE_MAP: dict[str, PolylineType | None] = {
    "DASHED_WHITE": PolylineType.ROAD_LINE_BROKEN_SINGLE_WHITE,
    "DOUBLE_DASH_WHITE": PolylineType.ROAD_LINE_BROKEN_SINGLE_WHITE,
    "SOLID_WHITE": PolylineType.ROAD_LINE_SOLID_SINGLE_WHITE,
    "DOUBLE_SOLID_WHITE": PolylineType.ROAD_LINE_SOLID_DOUBLE_WHITE,
    "DASH_SOLID_WHITE": PolylineType.ROAD_LINE_SOLID_DOUBLE_WHITE,
    "SOLID_DASH_WHITE": PolylineType.ROAD_LINE_SOLID_DOUBLE_WHITE,
    "DASHED_YELLOW": PolylineType.ROAD_LINE_BROKEN_SINGLE_YELLOW,
    "DOUBLE_DASH_YELLOW": PolylineType.ROAD_LINE_BROKEN_DOUBLE_YELLOW,
    "SOLID_YELLOW": PolylineType.ROAD_LINE_SOLID_SINGLE_YELLOW,
    "DOUBLE_SOLID_YELLOW": PolylineType.ROAD_LINE_SOLID_DOUBLE_YELLOW,
    "DASH_SOLID_YELLOW": PolylineType.ROAD_LINE_PASSING_DOUBLE_YELLOW,
    "SOLID_DASH_YELLOW": PolylineType.ROAD_LINE_PASSING_DOUBLE_YELLOW,
    "SOLID_BLUE": PolylineType.ROAD_LINE_UNKNOWN,
    "UNKNOWN": PolylineType.ROAD_LINE_UNKNOWN,
    "NONE": None,
}
_LANE_KEYS = ("id", "is_intersection", "lane_type", "left_lane_boundary", "right_lane_boundary",
              "left_lane_mark_type", "right_lane_mark_type", "left_neighbor_id", "right_neighbor_id",
              "predecessors", "successors")


class Av2MapError(ValueError):
    """A map JSON is unreadable or breaks the format; the message names the file and the entity."""


def _points(where: str, what: str, v: Any, min_points: int) -> np.ndarray:
    if not isinstance(v, list) or len(v) < min_points:
        n = len(v) if isinstance(v, list) else type(v).__name__
        raise Av2MapError(f"{where}: {what} must be a list of at least {min_points} points, got {n}")
    try:  # fast path: numbers only give an integer or float array (a string, None or bool gives another kind)
        arr = np.array([(p["x"], p["y"], p.get("z", 0.0)) for p in v])
        if arr.dtype.kind in "fi" and arr.shape == (len(v), 3) and np.all(np.isfinite(arr)):
            return arr.astype(np.float64, copy=False)
    except (TypeError, KeyError, ValueError, AttributeError):
        pass
    # slow path: find the first bad point and say what is wrong with it
    out = np.zeros((len(v), 3))
    for i, p in enumerate(v):
        if not isinstance(p, Mapping):
            raise Av2MapError(f"{where}: {what} point {i} is not an object with x, y, z")
        for k, key in enumerate(("x", "y", "z")):
            c = p.get(key, 0.0 if key == "z" else None)
            if isinstance(c, bool) or not isinstance(c, int | float):
                raise Av2MapError(f"{where}: {what} point {i} has {key} = {c!r}, not a number")
            out[i, k] = c
    if not np.all(np.isfinite(out)):
        raise Av2MapError(f"{where}: {what} has a non-finite coordinate")
    return out


def _id(where: str, v: Any, what: str = "id") -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise Av2MapError(f"{where}: {what} {v!r} is not an integer")
    return v


def _id_list(where: str, v: Any, what: str) -> list[int]:
    if not isinstance(v, list):
        raise Av2MapError(f"{where}: {what} must be a list of integers")
    return [_id(where, x, what) for x in v]


def midpoint_centerline(left: np.ndarray, right: np.ndarray, num: int = NUM_CENTERLINE_INTERP_PTS) -> np.ndarray:
    """(N, 3), (M, 3) boundaries → (num, 3): both resampled to `num` points by arc length, then averaged."""
    return 0.5 * (resample_arc(left, num) + resample_arc(right, num))


def load_map_json(path: str | os.PathLike[str]) -> dict[str, Any]:
    path = Path(path)
    try:
        data = json.loads(path.read_bytes())
    except OSError as exc:
        raise Av2MapError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise Av2MapError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise Av2MapError(f"{path}: top level is not an object")
    return data


def map_features_from_json(data: Mapping[str, Any], where: str = "map", *, spacing_m: float | None = 0.5,
                           use_json_centerline: bool = True) -> MapFeatures:
    """Parse a loaded map JSON (see module doc). `where` prefixes error messages (the file name)."""
    for key in ("lane_segments", "drivable_areas"):
        if not isinstance(data.get(key), Mapping):
            raise Av2MapError(f"{where}: missing {key!r} (an object keyed by id)")
    crossings = data.get("pedestrian_crossings", {})  # optional in av2's loader too
    if not isinstance(crossings, Mapping):
        raise Av2MapError(f"{where}: 'pedestrian_crossings' is not an object keyed by id")

    ids: list[int] = []
    kinds: list[int] = []
    ptypes: list[int] = []
    polys: list[np.ndarray] = []
    entry: list[list[int]] = []
    exit_: list[list[int]] = []
    flags: list[int] = []

    def add(fid: int, kind: MapKind, ptype: int, pts: np.ndarray, ent=(), ext=(), flag: int = 0) -> None:
        ids.append(fid)
        kinds.append(int(kind))
        ptypes.append(int(ptype))
        polys.append(pts)
        entry.append(list(ent))
        exit_.append(list(ext))
        flags.append(flag)

    lanes = []
    for key, lane in data["lane_segments"].items():
        w = f"{where}: lane segment {key}"
        if not isinstance(lane, Mapping):
            raise Av2MapError(f"{w}: not an object")
        missing = [k for k in _LANE_KEYS if k not in lane]
        if missing:
            raise Av2MapError(f"{w}: missing key(s) {', '.join(missing)}")
        lanes.append((_id(w, lane["id"]), w, lane))
    lanes.sort(key=lambda x: x[0])
    boundaries: list[tuple[int, int, np.ndarray]] = []
    seen: dict[tuple[int, bytes], int] = {}
    for lid, w, lane in lanes:
        lane_type = lane["lane_type"]
        if lane_type not in LANE_TYPE_MAP:
            raise Av2MapError(f"{w}: lane_type {lane_type!r} is not one of {', '.join(LANE_TYPE_MAP)}")
        if not isinstance(lane["is_intersection"], bool):
            raise Av2MapError(f"{w}: is_intersection {lane['is_intersection']!r} is not a boolean")
        left = _points(w, "left_lane_boundary", lane["left_lane_boundary"], 2)
        right = _points(w, "right_lane_boundary", lane["right_lane_boundary"], 2)
        if use_json_centerline and lane.get("centerline") is not None:
            center = _points(w, "centerline", lane["centerline"], 2)
        else:
            center = midpoint_centerline(left, right)
        for side, (pts, mark_key) in enumerate(((left, "left_lane_mark_type"), (right, "right_lane_mark_type"))):
            mark = lane[mark_key]
            if mark not in MARK_TYPE_MAP:
                raise Av2MapError(f"{w}: {mark_key} {mark!r} is not an AV2 LaneMarkType")
            ptype = MARK_TYPE_MAP[mark]
            if ptype is None:
                continue
            fwd, rev = pts.tobytes(), pts[::-1].copy().tobytes()
            if (int(ptype), fwd) in seen or (int(ptype), rev) in seen:
                continue  # the neighbour's boundary, already kept
            seen[(int(ptype), fwd)] = 1
            boundaries.append((BOUNDARY_ID_OFFSET + 2 * lid + side, int(ptype), pts))
        for k in ("left_neighbor_id", "right_neighbor_id"):
            if lane[k] is not None:
                _id(w, lane[k], k)
        add(lid, MapKind.LANE, LANE_TYPE_MAP[lane_type], center,
            _id_list(w, lane["predecessors"], "predecessors"), _id_list(w, lane["successors"], "successors"),
            int(LaneFlag.INTERSECTION) if lane["is_intersection"] else 0)
    for fid, boundary_type, pts in boundaries:
        add(fid, MapKind.ROAD_LINE, boundary_type, pts)

    items = []
    for key, pc in crossings.items():
        w = f"{where}: pedestrian crossing {key}"
        if not isinstance(pc, Mapping) or "edge1" not in pc or "edge2" not in pc or "id" not in pc:
            raise Av2MapError(f"{w}: needs id, edge1 and edge2")
        e1 = _points(w, "edge1", pc["edge1"], 2)
        e2 = _points(w, "edge2", pc["edge2"], 2)
        items.append((_id(w, pc["id"]), np.concatenate([e1, e2[::-1]])))
    for fid, pts in sorted(items, key=lambda x: x[0]):
        add(fid, MapKind.CROSSWALK, PolylineType.CROSSWALK, pts)

    items = []
    for key, da in data["drivable_areas"].items():
        w = f"{where}: drivable area {key}"
        if not isinstance(da, Mapping) or "area_boundary" not in da or "id" not in da:
            raise Av2MapError(f"{w}: needs id and area_boundary")
        pts = _points(w, "area_boundary", da["area_boundary"], 3)
        if len(pts) > 3 and np.array_equal(pts[0], pts[-1]):
            pts = pts[:-1]
        items.append((_id(w, da["id"]), pts))
    for fid, pts in sorted(items, key=lambda x: x[0]):
        add(fid, MapKind.DRIVABLE_AREA, PolylineType.DRIVABLE_AREA, pts)

    n = len(ids)
    offsets = np.zeros(n + 1, np.int64)
    np.cumsum([len(p) for p in polys], out=offsets[1:])
    points = np.concatenate(polys) if polys else np.zeros((0, 3))
    kind = np.array(kinds, np.int8)
    if spacing_m is not None and n:
        closed = np.isin(kind, [int(MapKind.CROSSWALK), int(MapKind.DRIVABLE_AREA)])
        points, offsets = densify(points, offsets, spacing_m, closed)
    return MapFeatures(
        ids=np.array(ids, np.int64), kind=kind, polyline_type=np.array(ptypes, np.int8), point_offsets=offsets,
        points=np.ascontiguousarray(points), speed_limit_mph=np.full(n, np.nan, np.float32),
        entry_lanes=Ragged.from_lists(entry), exit_lanes=Ragged.from_lists(exit_), controlled_lanes=Ragged.empty(n),
        lane_flags=np.array(flags, np.uint8),
    )


def read_map_json(path: str | os.PathLike[str], *, spacing_m: float | None = 0.5,
                  use_json_centerline: bool = True) -> MapFeatures:
    """Read one AV2 map JSON into MapFeatures. Raises Av2MapError naming the file."""
    return map_features_from_json(load_map_json(path), str(path), spacing_m=spacing_m,
                                  use_json_centerline=use_json_centerline)


def find_map_json(folder: str | os.PathLike[str], scenario_id: str) -> Path:
    """`log_map_archive_<scenario_id>.json` in the folder, else its only `log_map_archive_*.json`."""
    folder = Path(folder)
    exact = folder / f"log_map_archive_{scenario_id}.json"
    if exact.is_file():
        return exact
    found = sorted(folder.glob("log_map_archive_*.json"))
    if len(found) == 1:
        return found[0]
    what = "no map JSON" if not found else f"{len(found)} map JSONs and none named for the scenario"
    raise Av2MapError(f"{folder}: {what} (expected log_map_archive_{scenario_id}.json next to the scenario parquet)")


# ---- writer (tests and synthetic data) ----

def _pts_json(pts: np.ndarray) -> list[dict[str, float]]:
    pts = np.asarray(pts, np.float64)
    z = pts[:, 2] if pts.shape[1] > 2 else np.zeros(len(pts))
    return [{"x": float(x), "y": float(y), "z": float(zz)} for (x, y), zz in zip(pts[:, :2], z, strict=True)]


def lane_segment_dict(lane_id: int, left: np.ndarray, right: np.ndarray, *, centerline: np.ndarray | None = None,
                      lane_type: str = "VEHICLE", is_intersection: bool = False,
                      left_mark: str = "NONE", right_mark: str = "NONE", left_neighbor_id: int | None = None,
                      right_neighbor_id: int | None = None, predecessors: Sequence[int] = (),
                      successors: Sequence[int] = ()) -> dict[str, Any]:
    """One lane segment in the JSON's form (keys as in the real files)."""
    d: dict[str, Any] = {}
    if centerline is not None:
        d["centerline"] = _pts_json(centerline)
    d.update({
        "id": int(lane_id), "is_intersection": bool(is_intersection), "lane_type": lane_type,
        "left_lane_boundary": _pts_json(left), "left_lane_mark_type": left_mark,
        "left_neighbor_id": left_neighbor_id, "predecessors": [int(x) for x in predecessors],
        "right_lane_boundary": _pts_json(right), "right_lane_mark_type": right_mark,
        "right_neighbor_id": right_neighbor_id, "successors": [int(x) for x in successors],
    })
    return d


def write_map_json(path: str | os.PathLike[str], lane_segments: Sequence[Mapping[str, Any]],
                   drivable_areas: Sequence[tuple[int, np.ndarray]] = (),
                   pedestrian_crossings: Sequence[tuple[int, np.ndarray, np.ndarray]] = ()) -> Path:
    """Write a map JSON in the release's layout (atomically): lanes from `lane_segment_dict`, drivable areas
    as (id, boundary (N, 3)), crossings as (id, edge1 (2, 3), edge2 (2, 3))."""
    path = Path(path)
    data = {
        "drivable_areas": {str(i): {"area_boundary": _pts_json(b), "id": int(i)} for i, b in drivable_areas},
        "lane_segments": {str(d["id"]): dict(d) for d in lane_segments},
        "pedestrian_crossings": {str(i): {"edge1": _pts_json(e1), "edge2": _pts_json(e2), "id": int(i)}
                                 for i, e1, e2 in pedestrian_crossings},
    }
    return write_text(path, json.dumps(data))
