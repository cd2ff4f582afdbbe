"""A client of the secure profile, for the security tests.

    secure_client.py listen CERT_DIR NAME ENDPOINT KEY   print every sample on KEY as a JSON line
                                                         (after `ready`) until stdin closes
    secure_client.py put CERT_DIR NAME ENDPOINT KEY...   put `NAME KEY` on each KEY a few times,
                                                         then print `done`
    secure_client.py stranger CERT_DIR ENDPOINT KEY      try to connect without a certificate, then
                                                         with one of another CA; print the outcomes
"""

import json
import sys
import time

import zenoh

from adamap import security
from adamap.config import TransportConfig
from adamap.transport import Bus, zenoh_config

PUTS = 5


def listen(certs, name: str, endpoint: str, key: str) -> None:
    with Bus(security.client_transport(certs, name, connect=endpoint)) as bus:
        inbox = bus.subscribe(key)
        print("ready", flush=True)
        while sys.stdin.readline():
            pass
        for item in inbox.drain():
            print(json.dumps({"key": item.key, "payload": item.payload.decode()}), flush=True)


def put(certs, name: str, endpoint: str, put_keys: list[str]) -> None:
    with Bus(security.client_transport(certs, name, connect=endpoint)) as bus:
        time.sleep(0.5)  # let the router's subscriber declarations reach this client
        for count in range(PUTS):
            for key in put_keys:
                bus.put(key, f"{name} {key} {count}".encode())
            time.sleep(0.05)
        time.sleep(0.3)
        print("done", flush=True)


def _try_open(transport: TransportConfig, key: str) -> str:
    conf = zenoh_config(transport)
    conf.insert_json5("connect/timeout_ms", "1500")  # give up instead of retrying for ever
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as error:
        return f"refused: {error}"
    try:
        session.put(key, b"stranger")
        time.sleep(0.3)
    finally:
        session.close()
    return "connected"


def stranger(certs, endpoint: str, key: str) -> None:
    no_certificate = TransportConfig(mode="client", connect=(endpoint,),
                                     tls_root_ca_certificate=str(certs.ca_certificate))
    rogue = security.make_certificates(certs.out_dir / "rogue", vehicle_ids=[1], edges=(), extra=())
    other_ca = security.client_transport(rogue, "vehicle-1", connect=endpoint)
    other_ca = TransportConfig(**{**other_ca.__dict__, "tls_root_ca_certificate": str(certs.ca_certificate)})
    print(json.dumps({"no_certificate": _try_open(no_certificate, key),
                      "other_ca": _try_open(other_ca, key)}), flush=True)


if __name__ == "__main__":
    role, cert_dir, *rest = sys.argv[1:]
    loaded = security.load_certificates(cert_dir)
    if role == "listen":
        listen(loaded, rest[0], rest[1], rest[2])
    elif role == "put":
        put(loaded, rest[0], rest[1], rest[2:])
    else:
        stranger(loaded, rest[0], rest[1])
