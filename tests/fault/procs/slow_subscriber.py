"""A badly behaved map viewer: a raw Zenoh subscriber on the map updates whose callback sleeps.

Usage: slow_subscriber.py ENDPOINT SLEEP_S OUT_JSONL. Each update it gets is logged (wall time)
after the sleep, so the file shows how far behind it fell. Stops on SIGINT.
"""

import json
import sys
import time

import zenoh

from adamap import keys


def main(endpoint: str, sleep_s: float, out: str) -> None:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/timeout_ms", "-1")  # the router may not be up yet
    with open(out, "a", buffering=1) as log, zenoh.open(conf) as session:
        def on_update(sample):
            time.sleep(sleep_s)  # the blocking work a viewer must not do here
            log.write(json.dumps({"bytes": len(sample.payload.to_bytes()), "wall_time_s": time.time()}) + "\n")

        subscriber = session.declare_subscriber(keys.map_updates(), on_update)
        session.liveliness().declare_token(keys.records("slow-viewer"))
        try:
            while True:
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass
        finally:
            subscriber.undeclare()


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]), sys.argv[3])
