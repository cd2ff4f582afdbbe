"""Shared cell: round robin divides slots equally; proportional fair rides the fading peaks."""

import numpy as np

from adamap.channel.model import ChannelModel
from adamap.config import ChannelConfig

NUM_UES = 8


def _load_cell(scheduler, *, distances_m, bandwidth_hz=20e6, seed=0):
    """Every UE sends one large message at t = 0; returns the cell and the deliveries."""
    config = ChannelConfig(mode="shared", scheduler=scheduler, bandwidth_hz=bandwidth_hz, seed=seed, target_bler=0.0)
    model = ChannelModel(config)
    positions = [
        (distance * np.cos(2 * np.pi * ue / len(distances_m)), distance * np.sin(2 * np.pi * ue / len(distances_m)))
        for ue, distance in enumerate(distances_m)
    ]
    for ue, position in enumerate(positions):
        model.attach(ue_id=ue, position_m=position, speed_mps=10.0)
    deliveries = []
    for ue, position in enumerate(positions):
        deliveries.append(model.deliver(ue_id=ue, size_bytes=400_000, position_m=position, speed_mps=10.0, now_s=0.0))
    return model.cell(0), deliveries


def test_round_robin_gives_equal_slot_shares():
    cell, deliveries = _load_cell("round_robin", distances_m=np.linspace(40, 300, NUM_UES))
    slots = np.array([cell.granted_slots[ue] for ue in range(NUM_UES)])
    assert slots.max() - slots.min() <= 1
    # equal slots, so the UE with the worse channel needs more time for the same payload
    times = [d.transmission_ms for d in deliveries]
    assert times[-1] > times[0]


def test_proportional_fair_shares_slots_evenly_and_carries_more_than_round_robin():
    distances = np.full(NUM_UES, 150.0)
    totals = {}
    for scheduler in ("round_robin", "proportional_fair"):
        cell, _ = _load_cell(scheduler, distances_m=distances, seed=1)
        totals[scheduler] = cell
    pf, rr = totals["proportional_fair"], totals["round_robin"]
    pf_slots = np.array([pf.granted_slots[ue] for ue in range(NUM_UES)])
    share = pf_slots / pf_slots.sum()
    assert np.all(np.abs(share - 1 / NUM_UES) < 0.4 / NUM_UES)
    pf_bits_per_slot = sum(pf.granted_bits.values()) / pf_slots.sum()
    rr_bits_per_slot = sum(rr.granted_bits.values()) / sum(rr.granted_slots.values())
    assert pf_bits_per_slot > 1.05 * rr_bits_per_slot


def test_proportional_fair_gives_a_better_channel_more_bits_but_not_the_whole_cell():
    distances = np.array([40.0, 40.0, 40.0, 40.0, 350.0, 350.0, 350.0, 350.0])
    cell, _ = _load_cell("proportional_fair", distances_m=distances, seed=2)
    bits = np.array([cell.granted_bits[ue] for ue in range(NUM_UES)])
    slots = np.array([cell.granted_slots[ue] for ue in range(NUM_UES)])
    assert bits[:4].mean() > bits[4:].mean()
    assert slots[4:].min() > 0.5 * slots.mean()


def test_handover_moves_the_ue_to_the_new_cell():
    config = ChannelConfig(mode="shared", bandwidth_hz=5e6, bs_positions=((0.0, 0.0), (400.0, 0.0)))
    model = ChannelModel(config)
    model.deliver(ue_id=0, size_bytes=1000, position_m=(10.0, 0.0), speed_mps=10.0, now_s=0.0)
    assert model.cell(0).ue_ids == [0]
    moved = model.deliver(ue_id=0, size_bytes=1000, position_m=(390.0, 0.0), speed_mps=10.0, now_s=1.0)
    assert moved.cell_id == 1 and model.cell(0).ue_ids == [] and model.cell(1).ue_ids == [0]
