"""The downlink of the map updates: one broadcast per cell, at what its farthest vehicle can receive.

The edge's map update goes to every vehicle, so a cell sends it once (a point-to-multipoint
transmission, as 5G broadcast and SC-PTM do) and its vehicles receive it together. The channel is
the uplink model turned around (`downlink_config`): the same path loss, LOS state and shadowing
processes, fast fading, CQI mapping, slots and HARQ, with the base station's power over the
downlink bandwidth, the UE's noise figure and a scheduling delay without request and grant. Each
vehicle's reception is routed on its own link (its own streams, independent of its uplink), and
the broadcast is through when the last of the cell's vehicles has it: its delay is that vehicle's,
and it is lost only when no vehicle received it.

Vehicles join a cell's audience when the emulator routes their reports (`see`), and leave it when
they have sent nothing for LISTENER_TIMEOUT_S; a vehicle's position and speed are those of its
latest report.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from adamap.channel.model import ChannelModel, Delivery, Message
from adamap.config import ChannelConfig

DOWNLINK_SEED_OFFSET = 2**31
"""Added to the channel seed for the downlink's streams, so they differ from every UE's uplink streams."""


LISTENER_TIMEOUT_S = 2.0
"""A vehicle whose latest report was sent longer ago than this before a broadcast is gone (20 frames at 10 Hz)."""


def downlink_config(config: ChannelConfig) -> ChannelConfig:
    """The channel model's configuration of the downlink broadcast (dedicated: each vehicle's
    reception on its own link over the broadcast bandwidth)."""
    return dataclasses.replace(
        config, mode="dedicated", bandwidth_hz=config.downlink_bandwidth_hz, ue_power_dbm=config.downlink_power_dbm,
        noise_figure_db=config.ue_noise_figure_db, access_delay_ms=config.downlink_access_delay_ms,
        seed=config.seed + DOWNLINK_SEED_OFFSET, loss_rate=0.0, downlink=False,
    )


@dataclass(frozen=True)
class Broadcast:
    """One cell's broadcast of one map update."""

    cell_id: int
    """The cell that sent it."""
    vehicles: int
    """Vehicles of the cell it was sent to."""
    delivery: Delivery
    """The reception of the last vehicle to have it (of a vehicle that lost it, if all did)."""
    lost: bool
    """Whether no vehicle of the cell received it."""


@dataclass
class _Listener:
    position_m: tuple[float, float]
    speed_mps: float
    cell_id: int
    seen_s: float


class CellBroadcasts:
    """The downlink of every cell: who listens where, and each map update's broadcasts."""

    def __init__(self, config: ChannelConfig):
        self.config = downlink_config(config)
        self.model = ChannelModel(self.config)
        self._listeners: dict[int, _Listener] = {}

    def see(self, vehicle_id: int, *, position_m, speed_mps: float, cell_id: int, sent_s: float) -> None:
        """A report of `vehicle_id` sent at `sent_s` was routed from `position_m` through cell `cell_id`."""
        self._listeners[vehicle_id] = _Listener((float(position_m[0]), float(position_m[1])), float(speed_mps), int(cell_id),
                                                float(sent_s))

    def listeners(self, cell_id: int) -> list[int]:
        """The vehicles a broadcast of `cell_id` goes to, by id."""
        return sorted(v for v, listener in self._listeners.items() if listener.cell_id == cell_id)

    def send(self, size_bytes: int, *, sent_s: float) -> list[Broadcast]:
        """Broadcast a map update of `size_bytes` sent at `sent_s` in every cell that has listeners
        (cells by id; one model call for every reception). Vehicles not heard from for LISTENER_TIMEOUT_S
        before `sent_s` are no longer listening."""
        for vehicle in [v for v, listener in self._listeners.items() if listener.seen_s < sent_s - LISTENER_TIMEOUT_S]:
            del self._listeners[vehicle]
        cells = sorted({listener.cell_id for listener in self._listeners.values()})
        audience = [(cell, v) for cell in cells for v in self.listeners(cell)]
        messages = [Message(ue_id=v, size_bytes=size_bytes, position_m=self._listeners[v].position_m,
                            speed_mps=self._listeners[v].speed_mps, sent_s=sent_s) for _, v in audience]
        received = self.model.deliver_batch(messages, sent_s) if messages else []
        out = []
        for cell in cells:
            mine = [d for (c, _), d in zip(audience, received) if c == cell]
            through = [d for d in mine if not d.lost]
            last = max(through or mine, key=lambda d: d.deliver_at_s)
            out.append(Broadcast(cell_id=cell, vehicles=len(mine), delivery=last, lost=not through))
        return out
