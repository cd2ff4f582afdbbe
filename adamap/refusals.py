"""Refused messages: counted, logged with the key they came on, and written to the run folder.

Every process decodes what it receives through `Refusals.decode`; a malformed message is
refused with the schema's reason and the process goes on.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from pathlib import Path

from adamap.records import REFUSED, JsonLines
from adamap.schema import Envelope, SchemaError

log = logging.getLogger("adamap.refused")


class Refusals:
    """Decode-or-refuse for one process; `counts` by key family."""

    def __init__(self, process: str, run_dir: str | Path | None = None):
        self.process = process
        self.counts: Counter[str] = Counter()
        self._file = JsonLines(Path(run_dir) / REFUSED) if run_dir else None

    def decode(self, message_type: type[Envelope], key: str, payload: bytes, **options):
        """The decoded message, or None after refusing it (`options` go to the decoder)."""
        try:
            return message_type.decode(payload, **options)
        except SchemaError as error:
            self.refuse(key, str(error), size_bytes=len(payload))
            return None

    def refuse(self, key: str, reason: str, *, size_bytes: int = 0) -> None:
        self.counts[key] += 1
        log.warning("%s refused a message on %s (%d bytes): %s", self.process, key, size_bytes, reason)
        if self._file is not None:
            self._file.write({"process": self.process, "key": key, "reason": reason,
                              "size_bytes": size_bytes, "wall_time_s": time.time()})

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
