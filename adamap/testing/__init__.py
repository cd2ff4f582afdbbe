"""A testing kit shipped with adamap: free ports, an in-memory bus, a fake clock, a router fixture.

The project's tests and its users' tests use the same kit:

    from adamap.testing import free_port, MemoryBus, FakeClock
    pytest_plugins = ["adamap.testing.fixtures"]   # the `zenoh_router` fixture
"""

from adamap.testing.bus import MemoryBus
from adamap.testing.clock import FakeClock
from adamap.testing.ports import free_port, loopback_endpoint

__all__ = ["FakeClock", "MemoryBus", "free_port", "loopback_endpoint"]
