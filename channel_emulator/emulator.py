"""The channel emulator's routing logic, apart from the transport: report bytes in, DeliveredReport bytes out."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

from adamap import keys
from adamap.channel.downlink import CellBroadcasts
from adamap.channel.model import ChannelModel, Delivery, Message
from adamap.config import ChannelConfig
from adamap.records import JsonLines
from adamap.refusals import Refusals
from adamap.schema import DeliveredMapUpdate, DeliveredReport, EgoStates, MapUpdate, SchemaError
from channel_emulator.routing import RoutingFields, routing_fields


@dataclass
class Routed:
    """One admitted report between the channel model and its delivered key."""

    deliver_at_s: float
    """When it reaches the edge, on the clock of `sent_s`."""
    key: str
    """The delivered key it goes out on."""
    vehicle_id: int
    """The sending vehicle."""
    frame: int
    """The report's frame."""
    payload: bytes
    """The report's bytes, forwarded untouched."""
    delivery: Delivery
    """What the channel model did to it."""
    sent_s: float
    """When it entered the radio."""
    wire: bytes | None = None
    """The encoded DeliveredReport, once `Emulator.finish` made it."""
    logged: bool = False
    """Whether `Emulator.log` wrote its line."""


class Cast(NamedTuple):
    """One cell's broadcast of a map update, ready to go out."""

    deliver_at_s: float
    """When the last of the cell's vehicles has it (the clock of its send time)."""
    key: str
    """The delivered downlink key of the cell."""
    wire: bytes
    """The encoded DeliveredMapUpdate."""
    cell_id: int
    """The cell."""
    lost: bool
    """Whether no vehicle of the cell received it."""


@dataclass
class Emulator:
    """The routing logic, apart from the transport: report bytes in, DeliveredReport bytes out.

    `admit_batch` does what the delivery times of reports that arrived together depend on: their
    headers, checked as `VehicleReport.decode_header` checks them (`check`, see `routing`; the
    edge reads the descriptors), the ego position of each (dead-reckoned, `egos`, where a report
    leaves it out), and one channel-model call.
    `finish` encodes a report's DeliveredReport and `log` writes its line, which the real-time
    loop does while the report is held, or after it went out. `admit` is `admit_batch` of one
    report; `route` is admit, finish and log at once.
    """

    model: ChannelModel
    refusals: Refusals
    messages: JsonLines | None = None
    downlink: CellBroadcasts | None = None
    """The downlink of the map updates (`[channel] downlink`; None: the edge's updates go straight to the vehicles)."""
    downlink_messages: JsonLines | None = None
    """The downlink's log: one line per cell and map update."""
    delivered: int = 0
    lost: int = 0
    broadcasts: int = 0
    """Map updates broadcast (each in every cell with vehicles)."""
    egos: EgoStates = field(default_factory=EgoStates, repr=False)
    """Each vehicle's last ego pose and velocity, for the reports that leave them to dead reckoning."""
    _keys: dict = field(default_factory=dict, repr=False)
    """Raw and delivered keys by vehicle and cell, spelled once (`keys` validates each segment)."""
    _frame_in_s: dict = field(default_factory=dict, repr=False)
    """Lock-step: by frame, when its latest routed report reached the edge."""

    def route(self, key: str, payload: bytes, *, sent_s: float | None = None) -> tuple[float, str, bytes] | None:
        """(deliver_at_s, delivered key, delivered bytes) for one raw report, or None if refused.

        `sent_s` None (lock-step): the report enters the radio when its vehicle's compute is
        done, at its sensing stamp plus its measured compute time.
        """
        routed = self.admit(key, payload, sent_s=sent_s)
        if routed is None:
            return None
        wire = self.finish(routed)
        self.log(routed)
        return routed.deliver_at_s, routed.key, wire

    def admit(self, key: str, payload: bytes, *, sent_s: float | None = None) -> Routed | None:
        """Check the header and run the channel model; None (refused and counted) if bad."""
        return self.admit_batch([(key, payload, sent_s)])[0]

    def admit_batch(self, items: list[tuple[str, bytes, float | None]], fields: list | None = None) -> list[Routed | None]:
        """`admit` for reports (key, payload, sent_s) that arrived together: one channel-model call.

        The result is what admitting them one by one in this order gives (see `ChannelModel.deliver_batch`).
        `fields` are the items' `check` results if they were checked already (None: checked here).
        """
        if fields is None:
            fields = [self.check(key, payload) for key, payload, _ in items]
        valid = [i for i, f in enumerate(fields) if f is not None]
        messages = []
        for i in valid:
            f, sent_s = fields[i], items[i][2]
            messages.append(Message(ue_id=f.vehicle_id, size_bytes=len(items[i][1]), position_m=f.position_m, speed_mps=f.speed_mps,
                                    sent_s=sent_time_s(f.stamp_ns, f.compute_ms) if sent_s is None else sent_s))
        routed: list[Routed | None] = [None] * len(items)
        for i, message, delivery in zip(valid, messages, self.model.deliver_batch(messages, 0.0) if messages else []):
            self.lost += delivery.lost
            self.delivered += not delivery.lost
            if self.downlink is not None:
                self.downlink.see(delivery.ue_id, position_m=message.position_m, speed_mps=message.speed_mps, cell_id=delivery.cell_id,
                                  sent_s=message.sent_s)
                if items[i][2] is None:  # lock-step: when the frame's reports are in, for its map update's send time
                    frame = fields[i].frame
                    self._frame_in_s[frame] = max(self._frame_in_s.get(frame, 0.0), delivery.deliver_at_s)
            routed[i] = Routed(delivery.deliver_at_s, self._key(keys.delivered_uplink, delivery.cell_id, delivery.ue_id),
                               delivery.ue_id, fields[i].frame, items[i][1], delivery, message.sent_s)
        return routed

    def broadcast(self, key: str, payload: bytes, *, sent_s: float | None = None) -> list[Cast]:
        """The edge's map update `payload` through the downlink: a `Cast` for each cell with vehicles,
        or nothing if refused.

        `sent_s` None (lock-step): the update leaves the edge when the frame's latest report reached
        it (of those routed here) plus the edge's work on the frame (`MapUpdate.edge_ms`).
        """
        update = self.refusals.decode(MapUpdate, key, payload)
        if update is None:
            return []
        lockstep = sent_s is None
        if lockstep:
            sent_s = max(self._frame_in_s.get(update.frame, 0.0), update.stamp_ns * 1e-9) + update.edge_ms * 1e-3
            for frame in [f for f in self._frame_in_s if f < update.frame - 100]:
                del self._frame_in_s[frame]
        out = []
        self.broadcasts += 1
        for cast in self.downlink.send(len(payload), sent_s=sent_s):
            d = cast.delivery
            wire = DeliveredMapUpdate(
                cell_id=cast.cell_id, frame=update.frame, size_bytes=len(payload), delay_ms=d.delay_ms, delay_parts_ms=_parts(d),
                sinr_db=float(d.sinr_db), rate_bps=float(min(d.rate_bps, 1e12)), vehicles=cast.vehicles, lost=cast.lost,
                update=b"" if cast.lost else payload, ready_ns=round(d.deliver_at_s * 1e9) if lockstep else 0,
            ).encode()
            if self.downlink_messages is not None:
                self.downlink_messages.write({
                    "cell_id": cast.cell_id, "frame": update.frame, "size_bytes": len(payload), "sent_s": sent_s,
                    "vehicles": cast.vehicles, "last_vehicle_id": d.ue_id, "sinr_db": d.sinr_db,
                    "rate_bps": min(d.rate_bps, 1e12), "delay_ms": d.delay_ms, **_parts(d), "lost": cast.lost,
                })
            out.append(Cast(d.deliver_at_s, self._key(keys.delivered_map_updates, cast.cell_id), wire, cast.cell_id, cast.lost))
        return out

    def check(self, key: str, payload: bytes) -> RoutingFields | None:
        """The report's routing fields, or None (refused and counted)."""
        try:
            fields = routing_fields(payload)
        except SchemaError as error:
            self.refusals.refuse(key, str(error), size_bytes=len(payload))
            return None
        if self._key(keys.vehicle_descriptors, fields.vehicle_id) != key:
            self.refusals.refuse(key, f"report of vehicle {fields.vehicle_id} on another vehicle's key", size_bytes=len(payload))
            return None
        try:
            return fields.with_ego(self.egos)
        except SchemaError as error:
            self.refusals.refuse(key, str(error), size_bytes=len(payload))
            return None

    def _key(self, spell, *segments) -> str:
        key = self._keys.get((spell, *segments))
        if key is None:
            key = self._keys[(spell, *segments)] = spell(*segments)
        return key

    def finish(self, routed: Routed) -> bytes:
        """The DeliveredReport bytes of `routed` (made once)."""
        if routed.wire is None:
            delivery = routed.delivery
            routed.wire = DeliveredReport(
                vehicle_id=routed.vehicle_id, frame=routed.frame, size_bytes=len(routed.payload),
                delay_ms=delivery.delay_ms, delay_parts_ms=_parts(delivery), sinr_db=float(delivery.sinr_db),
                rate_bps=float(min(delivery.rate_bps, 1e12)), lost=delivery.lost,
                report=b"" if delivery.lost else routed.payload, cell_id=delivery.cell_id,
            ).encode()
        return routed.wire

    def log(self, routed: Routed) -> None:
        """Write the message's line to the message log (once)."""
        if self.messages is None or routed.logged:
            return
        routed.logged = True
        delivery = routed.delivery
        self.messages.write({
            "vehicle_id": routed.vehicle_id, "frame": routed.frame, "size_bytes": len(routed.payload),
            "sent_s": routed.sent_s, "sinr_db": delivery.sinr_db, "rate_bps": min(delivery.rate_bps, 1e12),
            "delay_ms": delivery.delay_ms, **_parts(delivery), "lost": delivery.lost,
            "cell_id": delivery.cell_id, "los": delivery.los,
        })


def make_emulator(channel: ChannelConfig, refusals: Refusals, messages_path: str | None = None,
                  downlink_path: str | None = None) -> Emulator:
    """The routing logic of `channel` (with its downlink if `channel.downlink`), writing its logs where given."""
    return Emulator(ChannelModel(channel), refusals, JsonLines(messages_path) if messages_path else None,
                    downlink=CellBroadcasts(channel) if channel.downlink else None,
                    downlink_messages=JsonLines(downlink_path) if downlink_path else None)


def _parts(delivery: Delivery) -> dict[str, float]:
    return {
        "access_ms": float(delivery.access_ms), "queue_ms": float(delivery.queue_ms),
        "transmission_ms": float(delivery.transmission_ms), "harq_ms": float(delivery.harq_ms),
        "backhaul_ms": float(delivery.backhaul_ms),
    }


def sent_time_s(report_stamp_ns: int, compute_ms: float) -> float:
    """Lock-step: a report enters the radio when its vehicle's compute is done."""
    return report_stamp_ns * 1e-9 + compute_ms * 1e-3
