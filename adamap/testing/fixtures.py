"""Pytest fixtures: a real Zenoh router on a free loopback port, and client buses to it.

Enable with `pytest_plugins = ["adamap.testing.fixtures"]` in a conftest.
"""

from __future__ import annotations

import pytest

from adamap.config import TransportConfig
from adamap.testing.ports import loopback_endpoint
from adamap.transport import Bus


@pytest.fixture
def zenoh_router():
    """A Python Zenoh router listening on tcp/127.0.0.1:<free port>; yields its endpoint."""
    endpoint = loopback_endpoint()
    with Bus(TransportConfig(mode="router", listen=(endpoint,))):
        yield endpoint


@pytest.fixture
def client_bus(zenoh_router):
    """A factory of client buses connected to the router; every bus is closed at the end."""
    opened: list[Bus] = []

    def open_bus() -> Bus:
        bus = Bus(TransportConfig(mode="client", connect=(zenoh_router,)))
        opened.append(bus)
        return bus

    yield open_bus
    for bus in opened:
        bus.close()
