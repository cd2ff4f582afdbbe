"""The real-time emulator's admission process: the same delays as admitting in the loop, chunks
earliest due first, its failures raised in the loop, its message log."""

import json

import numpy as np
import pytest

from adamap import keys
from adamap.channel.model import ChannelModel
from adamap.config import ChannelConfig
from adamap.refusals import Refusals
from adamap.schema import DeliveredReport
from adamap.testing.messages import sample_report
from channel_emulator.admission import CHUNK_REPORTS, AdmissionError, AdmissionProcess
from channel_emulator.emulator import Emulator


def _batches(seed: int = 1, *, frames: int = 3, vehicles: int = 20):
    """Batches of (key, payload, sent_s): a frame's reports in two batches, vehicle 5 twice in one."""
    rng = np.random.default_rng(seed)
    batches = []
    for frame in range(frames):
        items = [(keys.vehicle_descriptors(v), sample_report(rng, objects=1 + v % 4, vehicle_id=v, frame=frame).encode(),
                  0.1 * frame + 0.0004 * v) for v in range(vehicles)]
        items.append((keys.vehicle_descriptors(5), items[5][1], 0.1 * frame + 0.02))
        batches += [items[: vehicles // 2], items[vehicles // 2:]]
    return batches


def _checked(emulator, batch):
    return [emulator.check(key, payload) for key, payload, _ in batch]


def test_the_admission_process_routes_as_the_loop_would(tmp_path):
    config = ChannelConfig(seed=3)
    here = Emulator(ChannelModel(config), Refusals("emulator"))
    want = []
    for batch in _batches():
        want += [(r.deliver_at_s, r.key, r.vehicle_id, here.finish(r), r.delivery.lost)
                 for r in here.admit_batch(batch) if r is not None]
    got = []
    with AdmissionProcess(config, messages_path=tmp_path / "messages.jsonl") as process:
        batches = _batches()
        for seq, batch in enumerate(batches[:2]):  # one at a time
            process.submit(seq, batch, _checked(here, batch))
            while process.in_flight:
                got += [report for chunk in process.results(wait=True) for report in chunk.reports]
        for seq, batch in enumerate(batches[2:], start=2):  # the rest sent at once: they may be admitted together
            process.submit(seq, batch, _checked(here, batch))
        chunks = []
        while process.in_flight:
            chunks += process.results(wait=True)
        got += [report for chunk in chunks for report in chunk.reports]
    assert chunks[-1].last and chunks[-1].seq == len(batches) - 1
    assert sorted(tuple(r) for r in got) == sorted(want)  # same delivery times, keys and bytes
    lines = [json.loads(line) for line in (tmp_path / "messages.jsonl").read_text().splitlines()]
    assert sorted((row["vehicle_id"], row["frame"], row["delay_ms"]) for row in lines) == sorted(
        (r[2], DeliveredReport.decode(r[3]).frame, DeliveredReport.decode(r[3]).delay_ms) for r in want)


def test_a_call_comes_back_in_chunks_earliest_due_first():
    config = ChannelConfig()
    here = Emulator(ChannelModel(config), Refusals("emulator"))
    batch = [item for items in _batches(2, frames=1, vehicles=3 * CHUNK_REPORTS) for item in items]
    with AdmissionProcess(config) as process:
        process.submit(0, batch, _checked(here, batch))
        chunks = []
        while process.in_flight:
            chunks += process.results(wait=True)
    assert len(chunks) == -(-len(batch) // CHUNK_REPORTS) and [c.last for c in chunks] == [False] * (len(chunks) - 1) + [True]
    times = [report.deliver_at_s for chunk in chunks for report in chunk.reports]
    assert times == sorted(times) and len(times) == len(batch)


def test_a_batch_of_refused_reports_comes_back_as_one_empty_chunk():
    with AdmissionProcess(ChannelConfig()) as process:
        process.submit(0, [(keys.vehicle_descriptors(1), b"junk", 0.0)], [None])
        (chunk,) = process.results(wait=True)
    assert chunk.seq == 0 and chunk.reports == [] and chunk.last


def test_a_failure_in_the_admission_process_is_raised_with_its_traceback():
    with AdmissionProcess(ChannelConfig()) as process:
        process.submit(0, [(keys.vehicle_descriptors(1), b"x", 0.0)], ["not the checked fields"])
        with pytest.raises(AdmissionError, match="failed:\n.*Traceback"):
            process.results(wait=True)
