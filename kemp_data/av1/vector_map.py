"""Argoverse 1 vector map: the official city XML (`pruned_argoverse_<CITY>_<ID>_vector_map.xml`) → lanes.

Format (spec §1.5, argoverse-api `vector_map_loader.py`): the root's children are only `<node id x y
[height]/>` and `<way lane_id>`; a way holds `<tag k v/>` (`has_traffic_control`, `turn_direction`,
`is_intersection`, `l_neighbor_id`, `r_neighbor_id` once each; `predecessor`, `successor` repeated) and
`<nd ref/>` elements giving its centerline in order. Booleans are exactly "True"/"False", absent
neighbours "None", absent predecessor/successor tags mean None (not an empty list).

`read_vector_map` parses and validates one city file into flat arrays with a uniform-grid spatial index
over the lanes; `VectorMap.select_box` gives the lanes near a sequence as `MapFeatures` without scanning
every lane. `write_vector_map` writes the same format (for tests and synthetic maps).
"""

from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kemp_data.io.atomic import write_text
from kemp_data.polylines import densify
from kemp_data.scene import LaneFlag, MapFeatures, MapKind, PolylineType, Ragged
from kemp_data.spatial import GridIndex

CITY_IDS = {"PIT": 10314, "MIA": 10316}  # spec §1.5
MAP_FILE_RE = re.compile(r"^pruned_argoverse_(?P<city>[A-Z]+)_(?P<id>\d+)_vector_map\.xml$")
LANE_HALF_WIDTH_M = 1.9  # the official API hallucinates lane polygons 3.8 m wide around the centerline
TURN_DIRECTIONS = ("NONE", "LEFT", "RIGHT")
_UNIQUE_TAGS = ("has_traffic_control", "turn_direction", "is_intersection", "l_neighbor_id", "r_neighbor_id")


class VectorMapError(ValueError):
    """An AV1 vector-map XML is unreadable or breaks the format; the message names the file."""


@dataclass(frozen=True, eq=False)
class LaneSegment:
    """One lane segment as the official `LaneSegment` holds it. City frame, metres."""

    id: int
    has_traffic_control: bool
    turn_direction: str  # "NONE" | "LEFT" | "RIGHT"
    is_intersection: bool
    l_neighbor_id: int | None
    r_neighbor_id: int | None
    predecessors: tuple[int, ...] | None  # None where the way has no predecessor tag (official semantics)
    successors: tuple[int, ...] | None
    centerline: np.ndarray  # (N, 2) or (N, 3) float64 (3 where the nodes carry a height)


@dataclass(frozen=True, eq=False)
class VectorMap:
    """One city's lanes as flat arrays (L lanes), plus their densified centerlines and a spatial index."""

    path: str
    city: str
    lane_ids: np.ndarray  # (L,) int64, in file order
    flags: np.ndarray  # (L,) uint8, LaneFlag
    l_neighbor: np.ndarray  # (L,) int64, -1 if none
    r_neighbor: np.ndarray  # (L,) int64, -1 if none
    predecessors: Ragged  # per lane (empty where None)
    successors: Ragged
    has_predecessors: np.ndarray  # (L,) bool: False where the XML had no predecessor tag (None)
    has_successors: np.ndarray  # (L,) bool
    point_offsets: np.ndarray  # (L + 1,) int64 into points
    points: np.ndarray  # (P, 3) float64: the XML's centerline nodes (z = height, 0 where absent)
    has_height: np.ndarray  # (L,) bool: the lane's nodes carry a height
    dense_offsets: np.ndarray  # (L + 1,) int64 into dense_points
    dense_points: np.ndarray  # (P', 3) float64: centerlines densified to `spacing_m`
    boxes: np.ndarray  # (L, 4) float64: centerline bounding box grown by LANE_HALF_WIDTH_M
    index: GridIndex
    spacing_m: float

    @property
    def num_lanes(self) -> int:
        return len(self.lane_ids)

    def lane(self, i: int) -> LaneSegment:
        """Lane i as a LaneSegment (as read, not densified)."""
        pts = self.points[self.point_offsets[i]: self.point_offsets[i + 1]]
        turn = "LEFT" if self.flags[i] & LaneFlag.TURN_LEFT else "RIGHT" if self.flags[i] & LaneFlag.TURN_RIGHT \
            else "NONE"
        return LaneSegment(
            id=int(self.lane_ids[i]),
            has_traffic_control=bool(self.flags[i] & LaneFlag.TRAFFIC_CONTROL),
            turn_direction=turn,
            is_intersection=bool(self.flags[i] & LaneFlag.INTERSECTION),
            l_neighbor_id=int(self.l_neighbor[i]) if self.l_neighbor[i] >= 0 else None,
            r_neighbor_id=int(self.r_neighbor[i]) if self.r_neighbor[i] >= 0 else None,
            predecessors=tuple(int(x) for x in self.predecessors[i]) if self.has_predecessors[i] else None,
            successors=tuple(int(x) for x in self.successors[i]) if self.has_successors[i] else None,
            centerline=pts.copy() if self.has_height[i] else pts[:, :2].copy(),
        )

    def lanes(self) -> list[LaneSegment]:
        return [self.lane(i) for i in range(self.num_lanes)]

    def query_box(self, xmin: float, ymin: float, xmax: float, ymax: float) -> np.ndarray:
        """Indices (ascending) of the lanes whose box overlaps the query box (grid index, no full scan)."""
        return self.index.query(xmin, ymin, xmax, ymax)

    def select(self, lanes: np.ndarray) -> MapFeatures:
        """The given lanes (indices) as LANE map features with densified centerlines."""
        lanes = np.asarray(lanes, np.int64)
        counts = self.dense_offsets[lanes + 1] - self.dense_offsets[lanes]
        offsets = np.zeros(len(lanes) + 1, np.int64)
        np.cumsum(counts, out=offsets[1:])
        idx = np.repeat(self.dense_offsets[lanes] - offsets[:-1], counts) + np.arange(int(offsets[-1]))
        n = len(lanes)
        return MapFeatures(
            ids=self.lane_ids[lanes],
            kind=np.full(n, int(MapKind.LANE), np.int8),
            # AV1 lanes carry no lane type; the dataset is urban driving (Miami, Pittsburgh streets).
            polyline_type=np.full(n, int(PolylineType.LANE_SURFACE_STREET), np.int8),
            point_offsets=offsets,
            points=self.dense_points[idx],
            speed_limit_mph=np.full(n, np.nan, np.float32),
            entry_lanes=_take_ragged(self.predecessors, lanes),
            exit_lanes=_take_ragged(self.successors, lanes),
            controlled_lanes=Ragged.empty(n),
            lane_flags=self.flags[lanes],
        )

    def select_box(self, xmin: float, ymin: float, xmax: float, ymax: float) -> MapFeatures:
        return self.select(self.query_box(xmin, ymin, xmax, ymax))


def _take_ragged(r: Ragged, rows: np.ndarray) -> Ragged:
    counts = r.offsets[rows + 1] - r.offsets[rows]
    offsets = np.zeros(len(rows) + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    idx = np.repeat(r.offsets[rows] - offsets[:-1], counts) + np.arange(int(offsets[-1]))
    return Ragged(offsets, r.values[idx])


def city_of_map_file(path: str | os.PathLike[str]) -> str:
    m = MAP_FILE_RE.match(Path(path).name)
    if not m:
        raise VectorMapError(f"{path}: not an AV1 vector-map file name (pruned_argoverse_<CITY>_<ID>_vector_map.xml)")
    return m.group("city")


def find_city_map(map_dir: str | os.PathLike[str], city: str) -> Path:
    """The one `pruned_argoverse_<city>_*_vector_map.xml` of a folder."""
    folder = Path(map_dir)
    if not folder.is_dir():
        raise VectorMapError(f"{folder}: map folder not found")
    found = sorted(p for p in folder.glob(f"pruned_argoverse_{city}_*_vector_map.xml") if MAP_FILE_RE.match(p.name))
    if len(found) != 1:
        what = "no" if not found else f"{len(found)}"
        raise VectorMapError(f"{folder}: {what} vector map for city {city} "
                             f"(expected one pruned_argoverse_{city}_<ID>_vector_map.xml)")
    return found[0]


def _bool(where: str, key: str, v: str) -> bool:
    if v == "True":
        return True
    if v == "False":
        return False
    raise VectorMapError(f"{where}: tag {key} is {v!r}, expected 'True' or 'False'")


def _int(where: str, what: str, v: str | None) -> int:
    if v is None:
        raise VectorMapError(f"{where}: {what} missing")
    try:
        return int(v)
    except ValueError:
        raise VectorMapError(f"{where}: {what} is {v!r}, not an integer") from None


def _float(where: str, what: str, v: str | None) -> float:
    if v is None:
        raise VectorMapError(f"{where}: {what} missing")
    try:
        x = float(v)
    except ValueError:
        raise VectorMapError(f"{where}: {what} is {v!r}, not a number") from None
    if not np.isfinite(x):
        raise VectorMapError(f"{where}: {what} is {v!r}, not finite")
    return x


def read_vector_map(path: str | os.PathLike[str], *, spacing_m: float = 0.5, cell_m: float = 50.0,
                    city: str | None = None) -> VectorMap:
    """Parse and validate one AV1 city vector-map XML. Raises VectorMapError naming the file.

    `spacing_m`: centerlines are densified to at most this spacing for the Scene (original nodes kept).
    `city` defaults to the one in the file name (or "" if the name is not the official one).
    """
    path = Path(path)
    if city is None:
        m = MAP_FILE_RE.match(path.name)
        city = m.group("city") if m else ""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise VectorMapError(f"{path}: not well-formed XML ({exc})") from None
    except OSError as exc:
        raise VectorMapError(f"{path}: cannot read ({exc.strerror or exc})") from None

    node_xyz: dict[int, tuple[float, float, float, bool]] = {}
    ways: list[ET.Element] = []
    for k, child in enumerate(root):
        if child.tag == "node":
            where = f"{path}: node #{k}"
            nid = _int(where, "id", child.get("id"))
            if nid in node_xyz:
                raise VectorMapError(f"{path}: node id {nid} appears twice")
            h = child.get("height")
            node_xyz[nid] = (_float(where, "x", child.get("x")), _float(where, "y", child.get("y")),
                             _float(where, "height", h) if h is not None else 0.0, h is not None)
        elif child.tag == "way":
            ways.append(child)
        else:  # as the official loader: only nodes and ways
            raise VectorMapError(f"{path}: unknown element <{child.tag}> (only <node> and <way> are allowed)")

    lane_ids: list[int] = []
    flags: list[int] = []
    lnb: list[int] = []
    rnb: list[int] = []
    preds: list[list[int]] = []
    succs: list[list[int]] = []
    has_p: list[bool] = []
    has_s: list[bool] = []
    pts: list[tuple[float, float, float, bool]] = []
    offsets = [0]
    seen: set[int] = set()
    for k, way in enumerate(ways):
        lid = _int(f"{path}: way #{k}", "lane_id", way.get("lane_id"))
        where = f"{path}: lane {lid}"
        if lid in seen:
            raise VectorMapError(f"{path}: lane_id {lid} appears twice")
        seen.add(lid)
        tags: dict[str, str] = {}
        p: list[int] | None = None
        s: list[int] | None = None
        refs: list[int] = []
        for el in way:
            if el.tag == "tag":
                key, v = el.get("k"), el.get("v")
                if key is None or v is None:
                    raise VectorMapError(f"{where}: <tag> without k or v")
                if key == "predecessor":
                    p = (p or []) + [_int(where, "predecessor", v)]
                elif key == "successor":
                    s = (s or []) + [_int(where, "successor", v)]
                else:
                    tags[key] = v
            elif el.tag == "nd":
                refs.append(_int(where, "nd ref", el.get("ref")))
            else:
                raise VectorMapError(f"{where}: unknown element <{el.tag}> in a way")
        missing = [t for t in _UNIQUE_TAGS if t not in tags]
        if missing:
            raise VectorMapError(f"{where}: missing tag(s) {', '.join(missing)}")
        turn = tags["turn_direction"]
        if turn not in TURN_DIRECTIONS:
            raise VectorMapError(f"{where}: turn_direction is {turn!r}, expected one of {', '.join(TURN_DIRECTIONS)}")
        f = LaneFlag.NONE
        if _bool(where, "is_intersection", tags["is_intersection"]):
            f |= LaneFlag.INTERSECTION
        if _bool(where, "has_traffic_control", tags["has_traffic_control"]):
            f |= LaneFlag.TRAFFIC_CONTROL
        f |= {"NONE": LaneFlag.NONE, "LEFT": LaneFlag.TURN_LEFT, "RIGHT": LaneFlag.TURN_RIGHT}[turn]
        nb = [-1 if tags[t] == "None" else _int(where, t, tags[t]) for t in ("l_neighbor_id", "r_neighbor_id")]
        if len(refs) < 2:
            raise VectorMapError(f"{where}: centerline has {len(refs)} node(s), needs at least 2")
        for r in refs:
            if r not in node_xyz:
                raise VectorMapError(f"{where}: nd ref {r} is not a node of the file")
            pts.append(node_xyz[r])
        offsets.append(len(pts))
        lane_ids.append(lid)
        flags.append(int(f))
        lnb.append(nb[0])
        rnb.append(nb[1])
        preds.append(p or [])
        succs.append(s or [])
        has_p.append(p is not None)
        has_s.append(s is not None)

    arr = np.array([q[:3] for q in pts], np.float64).reshape(-1, 3)
    with_h = np.array([q[3] for q in pts], np.bool_)
    off = np.array(offsets, np.int64)
    n = len(lane_ids)
    has_height = np.array([bool(with_h[off[i]]) for i in range(n)], np.bool_)
    dense, dense_off = densify(arr, off, spacing_m)
    if n:
        lo = np.minimum.reduceat(arr[:, :2], off[:-1], axis=0) - LANE_HALF_WIDTH_M
        hi = np.maximum.reduceat(arr[:, :2], off[:-1], axis=0) + LANE_HALF_WIDTH_M
        boxes = np.concatenate([lo, hi], axis=1)
    else:
        boxes = np.zeros((0, 4))
    return VectorMap(
        path=str(path), city=city, lane_ids=np.array(lane_ids, np.int64), flags=np.array(flags, np.uint8),
        l_neighbor=np.array(lnb, np.int64), r_neighbor=np.array(rnb, np.int64),
        predecessors=Ragged.from_lists(preds), successors=Ragged.from_lists(succs),
        has_predecessors=np.array(has_p, np.bool_), has_successors=np.array(has_s, np.bool_),
        point_offsets=off, points=arr, has_height=has_height, dense_offsets=dense_off, dense_points=dense,
        boxes=boxes, index=GridIndex.build(boxes, cell_m), spacing_m=float(spacing_m),
    )


def write_vector_map(path: str | os.PathLike[str], lanes: Sequence[LaneSegment]) -> Path:
    """Write lanes as an official-format vector-map XML (atomically). Nodes at identical coordinates are
    shared between lanes, as in the released maps where connected lanes share their end nodes."""
    path = Path(path)
    node_of: dict[tuple[float, ...], int] = {}
    node_lines: list[str] = []
    way_lines: list[str] = []
    for lane in lanes:
        c = np.asarray(lane.centerline, np.float64)
        if c.ndim != 2 or c.shape[1] not in (2, 3) or len(c) < 2:
            raise ValueError(f"lane {lane.id}: centerline must be (N >= 2, 2 or 3), got {c.shape}")
        if lane.turn_direction not in TURN_DIRECTIONS:
            raise ValueError(f"lane {lane.id}: turn_direction {lane.turn_direction!r}")
        refs = []
        for q in c:
            key = tuple(float(v) for v in q)
            if key not in node_of:
                node_of[key] = len(node_of)
                h = f' height="{key[2]!r}"' if len(key) == 3 else ""
                node_lines.append(f' <node id="{node_of[key]}" x="{key[0]!r}" y="{key[1]!r}"{h} />')
            refs.append(node_of[key])
        way_lines.append(f' <way lane_id="{int(lane.id)}">')
        for k, v in (("has_traffic_control", lane.has_traffic_control), ("turn_direction", lane.turn_direction),
                     ("is_intersection", lane.is_intersection), ("l_neighbor_id", lane.l_neighbor_id),
                     ("r_neighbor_id", lane.r_neighbor_id)):
            way_lines.append(f'  <tag k="{k}" v="{v}" />')
        way_lines.extend(f'  <nd ref="{r}" />' for r in refs)
        for k, ids in (("predecessor", lane.predecessors), ("successor", lane.successors)):
            way_lines.extend(f'  <tag k="{k}" v="{int(i)}" />' for i in (ids or ()))
        way_lines.append(" </way>")
    text = "\n".join(['<?xml version="1.0" encoding="UTF-8"?>', "<ArgoverseVectorMap>", *node_lines, *way_lines,
                      "</ArgoverseVectorMap>", ""])
    return write_text(path, text)
