"""The map updates of a run, as a file in its run folder: `map-updates.msgpack`.

The file is a concatenation of records, each a 4-byte little-endian length and then that many
bytes of one encoded `MapUpdate`. A torn last record (a run that was killed) is ignored.
"""

from __future__ import annotations

import struct
from pathlib import Path

MAP_UPDATES = "map-updates.msgpack"
"""File name of the map-update log inside a run folder."""
_LENGTH = struct.Struct("<I")


class MapUpdateLog:
    """Appends encoded `MapUpdate` bytes to a file (length-prefixed), flushed per record."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "ab")
        self.count = 0

    def append(self, payload: bytes) -> None:
        """Write one encoded update."""
        self._file.write(_LENGTH.pack(len(payload)) + bytes(payload))
        self._file.flush()
        self.count += 1

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()

    def __enter__(self) -> MapUpdateLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_map_updates(path: str | Path) -> list[bytes]:
    """Every whole record of a map-update log, in order (encoded `MapUpdate` bytes)."""
    data = Path(path).read_bytes()
    records, offset = [], 0
    while offset + _LENGTH.size <= len(data):
        (length,) = _LENGTH.unpack_from(data, offset)
        start = offset + _LENGTH.size
        if start + length > len(data):
            break
        records.append(data[start:start + length])
        offset = start + length
    return records
