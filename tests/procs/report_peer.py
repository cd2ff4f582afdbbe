"""A tiny process for transport tests: `send` puts a sample report, `receive` prints what arrives."""

import hashlib
import json
import sys
import time

import numpy as np

from adamap import keys
from adamap.config import TransportConfig
from adamap.schema import VehicleReport
from adamap.testing.messages import sample_report
from adamap.transport import Bus


def main(role: str, endpoint: str) -> None:
    with Bus(TransportConfig(mode="client", connect=(endpoint,))) as bus:
        if role == "receive":
            inbox = bus.subscribe(keys.all_vehicle_descriptors())
            bus.declare_token(keys.vehicle_presence(999))
            print("ready", flush=True)
            sample = inbox.get(timeout_s=20)
            report = VehicleReport.decode(sample.payload)
            digest = hashlib.sha256(report.encode()).hexdigest()
            print(json.dumps({"key": sample.key, "sha": digest, "objects": len(report.objects),
                              "sha_wire": hashlib.sha256(sample.payload).hexdigest()}), flush=True)
        else:
            presence = bus.watch_presence(keys.vehicle_presence(999))
            presence.get(timeout_s=20)
            time.sleep(0.3)
            report = sample_report(np.random.default_rng(int(sys.argv[3])), objects=12, vehicle_id=5)
            payload = report.encode()
            bus.put(keys.vehicle_descriptors(5), payload)
            print(json.dumps({"sha": hashlib.sha256(payload).hexdigest()}), flush=True)
            time.sleep(0.5)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
