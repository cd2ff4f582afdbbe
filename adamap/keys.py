"""Every Zenoh key expression of adamap; no other module spells a key.

Uplink raw:        adamap/vehicle/{vehicle_id}/descriptors      (vehicle -> emulator, or edge)
Uplink delivered:  adamap/cell/{cell_id}/uplink/{vehicle_id}    (emulator -> edge of that cell)
Downlink:          adamap/map/updates                           (edge -> vehicles, viewer; the emulator, with [channel] downlink)
Downlink delivered: adamap/cell/{cell_id}/downlink/map/updates  (emulator -> vehicles of that cell, with [channel] downlink)
Snapshot query:    adamap/cell/{cell_id}/map/snapshot           (queryable of the edge)
Clock:             adamap/clock                                 (lock-step ticks)
Frame done:        adamap/clock/done/{agent}                    (vehicle agents -> clock)
Presence:          adamap/presence/vehicle/{vehicle_id}         (liveliness token per vehicle)
                   adamap/presence/edge/{cell_id}               (liveliness token per edge)
                   adamap/presence/emulator                     (liveliness token of the channel emulator)
Run records:       adamap/records/{process}                     (latency records, for viewers)

The raw and the delivered uplink differ in their second segment (`vehicle` against `cell`), so a
subscription to one can never receive a sample of the other.
"""

from __future__ import annotations

ROOT = "adamap"
_FORBIDDEN = set("/*$?# ")


def _segment(value: int | str, name: str) -> str:
    text = str(value)
    if not text or _FORBIDDEN & set(text):
        raise ValueError(f"{name} {value!r} cannot be a key segment")
    return text


def vehicle_descriptors(vehicle_id: int | str) -> str:
    """Raw uplink of one vehicle: where it puts its `VehicleReport`."""
    return f"{ROOT}/vehicle/{_segment(vehicle_id, 'vehicle_id')}/descriptors"


def all_vehicle_descriptors() -> str:
    """Subscription to every vehicle's raw uplink."""
    return f"{ROOT}/vehicle/*/descriptors"


def delivered_uplink(cell_id: int | str, vehicle_id: int | str) -> str:
    """A report forwarded by the channel emulator to the edge of `cell_id`."""
    return f"{ROOT}/cell/{_segment(cell_id, 'cell_id')}/uplink/{_segment(vehicle_id, 'vehicle_id')}"


def cell_delivered_uplink(cell_id: int | str) -> str:
    """Subscription of one cell's edge to every delivered report of its cell."""
    return f"{ROOT}/cell/{_segment(cell_id, 'cell_id')}/uplink/*"


def all_delivered_uplink() -> str:
    """Subscription to every cell's delivered reports (benchmarks, multi-cell viewers)."""
    return f"{ROOT}/cell/*/uplink/*"


def map_updates() -> str:
    """The edge's map updates (delta and snapshot)."""
    return f"{ROOT}/map/updates"


def delivered_map_updates(cell_id: int | str) -> str:
    """The map updates as the emulated downlink delivers them to the vehicles of `cell_id` (`[channel] downlink`)."""
    return f"{ROOT}/cell/{_segment(cell_id, 'cell_id')}/downlink/map/updates"


def all_delivered_map_updates() -> str:
    """Subscription to every cell's delivered map updates."""
    return f"{ROOT}/cell/*/downlink/map/updates"


def map_snapshot(cell_id: int | str = 0) -> str:
    """Queryable of a cell's edge that answers with a full snapshot."""
    return f"{ROOT}/cell/{_segment(cell_id, 'cell_id')}/map/snapshot"


def clock() -> str:
    """Lock-step frame ticks."""
    return f"{ROOT}/clock"


def frame_done(agent: str) -> str:
    """A vehicle agent's word that it published a frame."""
    return f"{ROOT}/clock/done/{_segment(agent, 'agent')}"


def all_frame_done() -> str:
    """Subscription of the clock to every agent's frame-done word."""
    return f"{ROOT}/clock/done/*"


def vehicle_presence(vehicle_id: int | str) -> str:
    """Liveliness token of one vehicle."""
    return f"{ROOT}/presence/vehicle/{_segment(vehicle_id, 'vehicle_id')}"


def all_vehicle_presence() -> str:
    """Liveliness subscription to every vehicle."""
    return f"{ROOT}/presence/vehicle/*"


def emulator_presence() -> str:
    """Liveliness token of the channel emulator (a vehicle that sees it come up sends its pose:
    a new emulator has none to dead-reckon from)."""
    return f"{ROOT}/presence/emulator"


def edge_presence(cell_id: int | str = 0) -> str:
    """Liveliness token of a cell's edge."""
    return f"{ROOT}/presence/edge/{_segment(cell_id, 'cell_id')}"


def records(process: str) -> str:
    """Latency records a process publishes for viewers."""
    return f"{ROOT}/records/{_segment(process, 'process')}"


def all_records() -> str:
    """Subscription to every process's records."""
    return f"{ROOT}/records/*"


def vehicle_id_of(key: str) -> int:
    """The vehicle id in a raw-uplink, delivered-uplink or presence key."""
    parts = str(key).split("/")
    if len(parts) == 4 and parts[1] == "vehicle" and parts[3] == "descriptors":
        return int(parts[2])
    if len(parts) == 4 and parts[1] == "presence" and parts[2] == "vehicle":
        return int(parts[3])
    if len(parts) == 5 and parts[1] == "cell" and parts[3] == "uplink":
        return int(parts[4])
    raise ValueError(f"no vehicle id in key {key!r}")
