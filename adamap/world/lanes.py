"""The lane graph of a layout: lane edges along roads and connector edges through intersections.

Every edge is a polyline with its arc length; a vehicle's route is a chain of edges. Connectors of
one intersection that could bring two vehicles into contact are marked as conflicting, so that the
traffic model lets only compatible movements into an intersection at a time.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from adamap.world.layout import CROSSWALK_M, LANE_WIDTH_M, Layout

STRAIGHT_CLEARANCE_M = 3.4
"""Smallest distance between two straight connectors that may be used at the same time."""
TURN_CLEARANCE_M = 4.2
"""Smallest distance between connectors (one of them turning) that may be used at the same time."""


@dataclass
class Edge:
    """A directed piece of lane: `points` (K, 2) world xy, `cum_m` (K,) arc length at each point."""

    edge_id: int
    kind: str
    points: np.ndarray
    cum_m: np.ndarray
    start_node: tuple[int, int]
    end_node: tuple[int, int]
    lane: int = 0
    lanes: int = 1
    movement: str = "straight"
    next_ids: list[int] = field(default_factory=list)
    conflicts: set[int] = field(default_factory=set)

    @property
    def length_m(self) -> float:
        return float(self.cum_m[-1])

    def position(self, s_m: np.ndarray | float) -> np.ndarray:
        """World xy at arc length(s) `s_m` (extrapolated linearly beyond the ends)."""
        s = np.atleast_1d(np.asarray(s_m, dtype=np.float64))
        seg = np.clip(np.searchsorted(self.cum_m, s, side="right") - 1, 0, len(self.cum_m) - 2)
        start, stop = self.points[seg], self.points[seg + 1]
        span = (self.cum_m[seg + 1] - self.cum_m[seg])[:, None]
        fraction = (s - self.cum_m[seg])[:, None] / span
        return start + fraction * (stop - start)


def _polyline(points: np.ndarray) -> np.ndarray:
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def _bezier(p: np.ndarray, c: np.ndarray, q: np.ndarray, *, step_m: float = 0.7) -> np.ndarray:
    rough = np.linalg.norm(c - p) + np.linalg.norm(q - c)
    t = np.linspace(0.0, 1.0, max(int(rough / step_m), 4) + 1)[:, None]
    return (1 - t) ** 2 * p + 2 * (1 - t) * t * c + t**2 * q


@dataclass
class LaneGraph:
    """All edges of a town, by id, and the lane edges (not connectors) for spawning."""

    edges: list[Edge]

    @property
    def lane_ids(self) -> list[int]:
        return [edge.edge_id for edge in self.edges if edge.kind == "lane"]


def _lane_edges(layout: Layout) -> list[Edge]:
    """Both directions of every road segment, every lane; lane 0 is the outer (rightmost) one."""
    xs, ys = layout.xs, layout.ys
    hx = [road.half_width_m + CROSSWALK_M for road in layout.ns_roads]
    hy = [road.half_width_m + CROSSWALK_M for road in layout.ew_roads]
    edges: list[Edge] = []

    def add(points, start, end, lane, lanes):
        points = np.asarray(points, dtype=np.float64)
        edges.append(Edge(len(edges), "lane", points, _polyline(points), start, end, lane, lanes))

    for i, road in enumerate(layout.ns_roads):
        for j in range(len(ys) - 1):
            if not layout.ns_segment[i, j]:
                continue
            y0, y1 = ys[j] + hy[j], ys[j + 1] - hy[j + 1]
            for k in range(road.lanes):
                off = (road.lanes - k - 0.5) * LANE_WIDTH_M
                add([[xs[i] + off, y0], [xs[i] + off, y1]], (i, j), (i, j + 1), k, road.lanes)
                add([[xs[i] - off, y1], [xs[i] - off, y0]], (i, j + 1), (i, j), k, road.lanes)
    for j, road in enumerate(layout.ew_roads):
        for i in range(len(xs) - 1):
            if not layout.ew_segment[j, i]:
                continue
            x0, x1 = xs[i] + hx[i], xs[i + 1] - hx[i + 1]
            for k in range(road.lanes):
                off = (road.lanes - k - 0.5) * LANE_WIDTH_M
                add([[x0, ys[j] - off], [x1, ys[j] - off]], (i, j), (i + 1, j), k, road.lanes)
                add([[x1, ys[j] + off], [x0, ys[j] + off]], (i + 1, j), (i, j), k, road.lanes)
    return edges


def _heading(edge: Edge, *, at_end: bool) -> np.ndarray:
    a, b = (edge.points[-2], edge.points[-1]) if at_end else (edge.points[0], edge.points[1])
    d = b - a
    return d / np.linalg.norm(d)


def _movement(d_in: np.ndarray, d_out: np.ndarray) -> str:
    cross = d_in[0] * d_out[1] - d_in[1] * d_out[0]
    if abs(cross) < 1e-6:
        return "straight" if d_in @ d_out > 0 else "uturn"
    return "left" if cross > 0 else "right"


def _allowed(lane: int, lanes: int, available: set[str]) -> set[str]:
    """Lane discipline: outer lane straight or right, inner lane straight or left."""
    if lanes == 1:
        wanted = {"straight", "left", "right"}
    elif lane == 0:
        wanted = {"straight", "right"}
    else:
        wanted = {"straight", "left"}
    return (wanted & available) or available


def _target_lane(movement: str, lane: int, lanes_out: int) -> int:
    if movement == "right":
        return 0
    if movement == "left":
        return lanes_out - 1
    return min(lane, lanes_out - 1)


def _control_point(p, d_in, q, d_out) -> np.ndarray:
    """Where the entry line meets the exit line."""
    matrix = np.stack([d_in, -d_out], axis=1)
    t = np.linalg.solve(matrix, q - p)
    return p + t[0] * d_in


def _connect(edges: list[Edge]) -> None:
    """Add the connectors of every intersection and link lanes to them."""
    lanes = list(edges)
    by_start: dict[tuple[int, int], list[Edge]] = {}
    for edge in lanes:
        by_start.setdefault(edge.start_node, []).append(edge)
    for incoming in lanes:
        node = incoming.end_node
        d_in = _heading(incoming, at_end=True)
        arms: dict[str, list[Edge]] = {}
        for out in by_start.get(node, []):
            movement = _movement(d_in, _heading(out, at_end=False))
            if movement != "uturn":
                arms.setdefault(movement, []).append(out)
        for movement in sorted(_allowed(incoming.lane, incoming.lanes, set(arms))):
            outs = arms[movement]
            target = _target_lane(movement, incoming.lane, outs[0].lanes)
            out = next(edge for edge in outs if edge.lane == target)
            p, q = incoming.points[-1], out.points[0]
            d_out = _heading(out, at_end=False)
            if movement == "straight":
                points = np.linspace(p, q, max(int(np.linalg.norm(q - p) / 2.0), 1) + 1)
            else:
                points = _bezier(p, _control_point(p, d_in, q, d_out), q)
            connector = Edge(len(edges), "connector", points, _polyline(points), node, node,
                             movement=movement, next_ids=[out.edge_id])
            edges.append(connector)
            incoming.next_ids.append(connector.edge_id)


def _mark_conflicts(edges: list[Edge]) -> None:
    """Connectors of one intersection conflict when they share an entry or exit or come close."""
    feeds = {c: e.edge_id for e in edges for c in e.next_ids if edges[c].kind == "connector"}
    by_node: dict[tuple[int, int], list[Edge]] = {}
    for edge in edges:
        if edge.kind == "connector":
            by_node.setdefault(edge.start_node, []).append(edge)
    for connectors in by_node.values():
        for a_index, a in enumerate(connectors):
            for b in connectors[a_index + 1:]:
                if _conflict(a, b, feeds):
                    a.conflicts.add(b.edge_id)
                    b.conflicts.add(a.edge_id)


def _conflict(a: Edge, b: Edge, feeds: dict[int, int]) -> bool:
    if feeds[a.edge_id] == feeds[b.edge_id] or a.next_ids[0] == b.next_ids[0]:
        return True
    clearance = STRAIGHT_CLEARANCE_M if a.movement == b.movement == "straight" else TURN_CLEARANCE_M
    pa, pb = _dense(a), _dense(b)
    gaps = np.linalg.norm(pa[:, None, :] - pb[None, :, :], axis=2)
    return bool(gaps.min() < clearance)


def _dense(edge: Edge, *, step_m: float = 0.5) -> np.ndarray:
    return edge.position(np.arange(0.0, edge.length_m + step_m, step_m))


def build_lane_graph(layout: Layout) -> LaneGraph:
    """Lane edges, connectors and their conflicts for `layout`."""
    edges = _lane_edges(layout)
    _connect(edges)
    _mark_conflicts(edges)
    return LaneGraph(edges)
