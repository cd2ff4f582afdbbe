"""Logging set-up shared by the processes: one line per event, to stderr and the run folder."""

from __future__ import annotations

import logging
import sys
from pathlib import Path


def setup(process: str, run_dir: str | Path | None = None, *, verbose: bool = False) -> logging.Logger:
    """Configure the root logger for process `process`; returns its logger."""
    handlers: list[logging.Handler] = [logging.StreamHandler(sys.stderr)]
    if run_dir:
        Path(run_dir).mkdir(parents=True, exist_ok=True)
        handlers.append(logging.FileHandler(Path(run_dir) / f"{process}.log"))
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format=f"%(asctime)s {process} %(levelname)s %(name)s: %(message)s",
        handlers=handlers,
        force=True,
    )
    return logging.getLogger(process)
