"""Free loopback ports for tests."""

from __future__ import annotations

import socket


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def loopback_endpoint(port: int | None = None) -> str:
    """A Zenoh TCP endpoint on 127.0.0.1 (a free port when none is given)."""
    return f"tcp/127.0.0.1:{port or free_port()}"
