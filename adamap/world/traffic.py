"""Traffic: vehicles drive their lanes with the Intelligent Driver Model and turn at intersections.

Each vehicle follows a route (a chain of lane and connector edges, chosen at random at every
intersection from its own seeded generator) and keeps its centre at route position `s`. Its body
rests on two axle points on the route, `s - axle` and `s + axle`, so it cuts corners like a car.
A vehicle may enter an intersection only once it holds a grant for its connector, and a grant is
given only when no vehicle holds a conflicting connector and the exit lane has room; otherwise it
stops at the stop line. Followers keep their distance with IDM and a hard gap clamp, so no two
vehicles ever overlap. Everything is deterministic from the seed.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import numpy as np

from adamap.world.lanes import Edge, LaneGraph
from adamap.world.layout import LANE_WIDTH_M, PARKING_M, Layout
from adamap.world.vehicles import PARKED_TYPES, VehicleSpec, sample_spec

LOOKAHEAD_M = 60.0
"""How far ahead a vehicle looks for a leader or a stop line."""
MIN_GAP_M = 0.8
"""Bumper gap the hard clamp always keeps, metres."""
STARVE_S = 4.0
"""A vehicle that has waited this long at a stop line holds off conflicting movements."""


@dataclass
class Driver:
    """IDM parameters and the moving state of one driving vehicle."""

    spec: VehicleSpec
    rng: np.random.Generator
    desired_speed: float
    max_accel: float
    route: list[int]
    offsets: list[float]
    s: float
    speed: float
    granted: set[int] = field(default_factory=set)
    waited_s: float = 0.0

    @property
    def half_length(self) -> float:
        return self.spec.length_m / 2


@dataclass
class Trajectories:
    """Poses of every vehicle at every simulated frame, vehicles in `specs` order.

    `centers_xy` (F, N, 2) box centre, `yaws` (F, N) heading, `speeds` (F, N) m/s, with
    F = frames simulated so far.
    """

    specs: list[VehicleSpec]
    centers_xy: np.ndarray
    yaws: np.ndarray
    speeds: np.ndarray


class TrafficSim:
    """Driving and parked vehicles of a town; `step()` advances by one frame of `dt_s`."""

    def __init__(self, *, layout: Layout, graph: LaneGraph, num_vehicles: int, num_parked: int,
                 seed: int, dt_s: float):
        self.graph = graph
        self.dt_s = dt_s
        self.holders: dict[int, set[int]] = {}
        self.drivers = _spawn(graph, num_vehicles, seed)
        self.parked = _park(graph, num_parked, seed, first_id=num_vehicles, drivers=self.drivers)

    # --- geometry of one vehicle -------------------------------------------------------------
    def _route_point(self, driver: Driver, x: float) -> np.ndarray:
        index = max(bisect.bisect_right(driver.offsets, x) - 1, 0)
        edge = self.graph.edges[driver.route[index]]
        return edge.position(x - driver.offsets[index])[0]

    def pose(self, driver: Driver) -> tuple[np.ndarray, float]:
        """Box centre xy and yaw from the two axle points."""
        rear = self._route_point(driver, driver.s - driver.spec.axle_m)
        front = self._route_point(driver, driver.s + driver.spec.axle_m)
        d = front - rear
        return (rear + front) / 2, float(np.arctan2(d[1], d[0]))

    # --- one step --------------------------------------------------------------------------------
    def step(self) -> None:
        for driver in self.drivers:
            self._extend_route(driver)
        occupancy = self._occupancy()
        self._grant(occupancy)
        moves = [self._advance(driver, occupancy) for driver in self.drivers]
        for driver, (ds, speed) in zip(self.drivers, moves):
            driver.s += ds
            driver.speed = speed
            driver.waited_s = driver.waited_s + self.dt_s if speed < 0.1 else 0.0
        for driver in self.drivers:
            self._release(driver)
            self._trim(driver)

    def _occupancy(self) -> dict[int, list[tuple[Driver, float]]]:
        """Edge id -> vehicles whose body spans it, with their centre relative to the edge start."""
        occupancy: dict[int, list[tuple[Driver, float]]] = {}
        for driver in self.drivers:
            rear, front = driver.s - driver.half_length, driver.s + driver.half_length
            for edge_id, offset in zip(driver.route, driver.offsets):
                length = self.graph.edges[edge_id].length_m
                if offset <= front and offset + length >= rear:
                    occupancy.setdefault(edge_id, []).append((driver, driver.s - offset))
        return occupancy

    def _next_connector(self, driver: Driver) -> tuple[int, float] | None:
        """The first connector ahead of the vehicle's front, with its route offset."""
        front = driver.s + driver.half_length
        for edge_id, offset in zip(driver.route, driver.offsets):
            if self.graph.edges[edge_id].kind == "connector" and offset >= front - 1e-6:
                return edge_id, offset
        return None

    def _grant(self, occupancy) -> None:
        requests = []
        for driver in self.drivers:
            ahead = self._next_connector(driver)
            if ahead is None or ahead[0] in driver.granted:
                continue
            edge_id, offset = ahead
            distance = offset - (driver.s + driver.half_length)
            if distance < driver.speed**2 / 4.0 + 10.0:
                requests.append((distance, driver.spec.vehicle_id, driver, edge_id, offset))
        held: set[int] = set()
        for distance, _, driver, edge_id, offset in sorted(requests, key=lambda r: (r[0], r[1])):
            connector = self.graph.edges[edge_id]
            if self._may_enter(driver, connector, offset, occupancy, held):
                driver.granted.add(edge_id)
                self.holders.setdefault(edge_id, set()).add(driver.spec.vehicle_id)
            elif driver.waited_s > STARVE_S:
                held |= connector.conflicts

    def _may_enter(self, driver: Driver, connector: Edge, offset: float, occupancy, held) -> bool:
        if connector.edge_id in held:
            return False
        if any(self.holders.get(other) for other in connector.conflicts):
            return False
        lane_index = driver.route.index(connector.edge_id) - 1
        lane_id, lane_offset = driver.route[lane_index], driver.offsets[lane_index]
        for other, rel in occupancy.get(lane_id, []):  # everyone ahead on my lane goes my way
            ahead = lane_offset + rel > driver.s
            if other is not driver and ahead and connector.edge_id not in other.granted:
                return False
        exit_id = connector.next_ids[0]
        room = min((rel - o.half_length for o, rel in occupancy.get(exit_id, [])), default=1e9)
        return room >= driver.spec.length_m + 3.0

    def _leader_gap(self, driver: Driver, occupancy) -> tuple[float, float]:
        """Bumper gap to the nearest obstacle ahead (vehicle or closed stop line) and its speed."""
        gap, lead_speed = 1e9, driver.desired_speed
        front = driver.s + driver.half_length
        for edge_id, offset in zip(driver.route, driver.offsets):
            if offset > front + LOOKAHEAD_M:
                break
            edge = self.graph.edges[edge_id]
            if edge.kind == "connector" and edge_id not in driver.granted and offset >= front - 1e-6:
                stop = offset - front
                if stop < gap:
                    gap, lead_speed = stop, 0.0
                break
            for other, rel in occupancy.get(edge_id, []):
                position = offset + rel
                if other is driver or position <= driver.s:
                    continue
                between = position - driver.s - other.half_length - driver.half_length
                if between < gap:
                    gap, lead_speed = between, other.speed
        return gap, lead_speed

    def _advance(self, driver: Driver, occupancy) -> tuple[float, float]:
        gap, lead_speed = self._leader_gap(driver, occupancy)
        v, v0, a_max, b = driver.speed, driver.desired_speed, driver.max_accel, 2.0
        wanted = 2.0 + v * 1.2 + v * (v - lead_speed) / (2 * np.sqrt(a_max * b))
        accel = a_max * (1 - (v / v0) ** 4 - (max(wanted, 0.0) / max(gap, 0.1)) ** 2)
        accel = max(accel, -9.0)
        speed = max(v + accel * self.dt_s, 0.0)
        ds = (v + speed) / 2 * self.dt_s
        limit = max(gap - MIN_GAP_M, 0.0)
        if ds > limit:
            ds = limit
            speed = min(speed, ds / self.dt_s)
        return ds, speed

    def _release(self, driver: Driver) -> None:
        rear = driver.s - driver.half_length
        for edge_id in list(driver.granted):
            index = driver.route.index(edge_id)
            if driver.offsets[index] + self.graph.edges[edge_id].length_m < rear:
                driver.granted.discard(edge_id)
                self.holders[edge_id].discard(driver.spec.vehicle_id)

    def _extend_route(self, driver: Driver) -> None:
        while driver.offsets[-1] + self.graph.edges[driver.route[-1]].length_m < driver.s + LOOKAHEAD_M + 20:
            last = self.graph.edges[driver.route[-1]]
            options = last.next_ids
            choice = options[int(driver.rng.integers(len(options)))] if len(options) > 1 else options[0]
            driver.offsets.append(driver.offsets[-1] + last.length_m)
            driver.route.append(choice)

    def _trim(self, driver: Driver) -> None:
        rear = driver.s - driver.half_length - 1.0
        while len(driver.route) > 2 and driver.offsets[1] + self.graph.edges[driver.route[1]].length_m < rear:
            if driver.route[0] in driver.granted or driver.route[1] in driver.granted:
                break
            driver.route.pop(0)
            driver.offsets.pop(0)


def _spawn(graph: LaneGraph, count: int, seed: int) -> list[Driver]:
    """`count` vehicles on random lane edges, spaced out, with seeded generators of their own."""
    rng = np.random.default_rng([seed, 202])
    lanes = [graph.edges[i] for i in graph.lane_ids]
    lengths = np.array([edge.length_m for edge in lanes])
    placed: dict[int, list[tuple[float, float]]] = {}
    drivers: list[Driver] = []
    for vehicle_id in range(count):
        spec = sample_spec(rng, vehicle_id)
        for _ in range(200):
            edge = lanes[int(rng.choice(len(lanes), p=lengths / lengths.sum()))]
            half = spec.length_m / 2
            if edge.length_m < spec.length_m + 4:
                continue
            s = float(rng.uniform(half + 1.0, edge.length_m - half - 1.0))
            taken = placed.get(edge.edge_id, [])
            if all(abs(s - other_s) > half + other_half + 6.0 for other_s, other_half in taken):
                break
        else:
            raise ValueError(f"no room left in the town for {count} vehicles; use fewer")
        placed.setdefault(edge.edge_id, []).append((s, half))
        big = spec.type_name in ("bus", "truck")
        desired = float(rng.uniform(8.0, 11.0) if big else rng.uniform(9.5, 13.5))
        to_stop = edge.length_m - s - half
        speed = float(min(0.6 * desired, np.sqrt(max(2 * 2.0 * (to_stop - 3.0), 0.0))))
        drivers.append(Driver(
            spec=spec, rng=np.random.default_rng([seed, 303, vehicle_id]), desired_speed=desired,
            max_accel=1.0 if big else 1.5, route=[edge.edge_id], offsets=[0.0], s=s, speed=speed,
        ))
    return drivers


@dataclass
class ParkedVehicle:
    """A vehicle standing in a parking strip."""

    spec: VehicleSpec
    center_xy: np.ndarray
    yaw: float


def _park(graph: LaneGraph, count: int, seed: int, *, first_id: int, drivers) -> list[ParkedVehicle]:
    """`count` vehicles in the parking strips beside the outer lanes, away from intersections."""
    rng = np.random.default_rng([seed, 404])
    outer = [graph.edges[i] for i in graph.lane_ids if graph.edges[i].lane == 0]
    taken: dict[int, list[tuple[float, float]]] = {}
    parked = []
    for k in range(count):
        spec = sample_spec(rng, first_id + k, types=PARKED_TYPES)
        half = spec.length_m / 2
        for _ in range(200):
            edge = outer[int(rng.integers(len(outer)))]
            if edge.length_m < spec.length_m + 16:
                continue
            s = float(rng.uniform(half + 8.0, edge.length_m - half - 8.0))
            if all(abs(s - o) > half + oh + 1.5 for o, oh in taken.get(edge.edge_id, [])):
                break
        else:
            raise ValueError(f"no room left to park {count} vehicles; use fewer")
        taken.setdefault(edge.edge_id, []).append((s, half))
        d = (edge.points[-1] - edge.points[0]) / edge.length_m
        right = np.array([d[1], -d[0]])
        center = edge.position(s)[0] + right * (LANE_WIDTH_M / 2 + PARKING_M / 2)
        parked.append(ParkedVehicle(spec, center, float(np.arctan2(d[1], d[0]))))
    return parked


class TrafficHistory:
    """The poses of every vehicle, frame by frame, simulated on demand and kept in memory."""

    def __init__(self, sim: TrafficSim):
        self.sim = sim
        self.specs = [d.spec for d in sim.drivers] + [p.spec for p in sim.parked]
        self._centers: list[np.ndarray] = []
        self._yaws: list[np.ndarray] = []
        self._speeds: list[np.ndarray] = []

    def __len__(self) -> int:
        return len(self._centers)

    def extend_to(self, frames: int) -> None:
        """Simulate until `frames` frames are known (frame 0 is the spawn state)."""
        while len(self._centers) < frames:
            if self._centers:
                self.sim.step()
            self._record()

    def _record(self) -> None:
        n = len(self.specs)
        centers, yaws, speeds = np.zeros((n, 2)), np.zeros(n), np.zeros(n)
        for index, driver in enumerate(self.sim.drivers):
            centers[index], yaws[index] = self.sim.pose(driver)
            speeds[index] = driver.speed
        for index, vehicle in enumerate(self.sim.parked, start=len(self.sim.drivers)):
            centers[index], yaws[index] = vehicle.center_xy, vehicle.yaw
        self._centers.append(centers)
        self._yaws.append(yaws)
        self._speeds.append(speeds)

    def at(self, frame: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N, 2) centres, (N,) yaws, (N,) speeds at `frame`."""
        self.extend_to(frame + 1)
        return self._centers[frame], self._yaws[frame], self._speeds[frame]

    def trajectories(self, frames: int) -> Trajectories:
        """The first `frames` frames as arrays."""
        self.extend_to(frames)
        return Trajectories(self.specs, np.stack(self._centers[:frames]),
                            np.stack(self._yaws[:frames]), np.stack(self._speeds[:frames]))


def overlapping_pairs(centers_xy: np.ndarray, sizes: np.ndarray, yaws: np.ndarray) -> list[tuple[int, int]]:
    """Index pairs of oriented footprints (N, 2) centres, (N, >=2) length/width, (N,) yaws that overlap."""
    n = len(centers_xy)
    radius = np.hypot(sizes[:, 0], sizes[:, 1]) / 2
    dist = np.linalg.norm(centers_xy[:, None] - centers_xy[None], axis=2)
    candidates = np.argwhere(np.triu(dist < radius[:, None] + radius[None], k=1))
    corners = [_corners(centers_xy[k], sizes[k], yaws[k]) for k in range(n)]
    return [(int(a), int(b)) for a, b in candidates if _sat_overlap(corners[a], corners[b])]


def _corners(center, size, yaw) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    half = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * np.array(size[:2]) / 2
    return center + half @ np.array([[c, s], [-s, c]])


def _sat_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    for poly in (a, b):
        for k in range(2):
            edge = poly[k + 1] - poly[k]
            axis = np.array([-edge[1], edge[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() <= pb.min() or pb.max() <= pa.min():
                return False
    return True
