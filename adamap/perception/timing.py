"""How perception measures its own compute: thread CPU time, with every library on one thread.

Thread CPU time is what one vehicle's work costs even on a machine that several agents share
(the lock-step time model, README "How it works"); it is only honest when the work does not fan out to other threads, so
`single_thread()` pins torch, OpenBLAS and OpenMP to one thread first.
"""

from __future__ import annotations

import ctypes
import glob
import os
import time

CLOCK = "thread_cpu"
"""Name of the clock the perception timings use, recorded beside them."""


def now_ms() -> float:
    """The calling thread's CPU time in milliseconds."""
    return time.thread_time_ns() * 1e-6


def single_thread() -> list[str]:
    """Pin the compute libraries to one thread; returns what was pinned."""
    pinned = []
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(name, "1")
    try:
        import torch

        torch.set_num_threads(1)
        pinned.append("torch")
    except ImportError:
        pass
    pinned += _pin_openblas()
    return pinned


def _pin_openblas() -> list[str]:
    import numpy

    pinned = []
    libs = os.path.join(os.path.dirname(os.path.dirname(numpy.__file__)), "*.libs", "*openblas*.so*")
    for path in glob.glob(libs):
        library = ctypes.CDLL(path)
        for symbol in ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads", "openblas_set_num_threads"):
            setter = getattr(library, symbol, None)
            if setter is not None:
                setter(1)
                pinned.append(os.path.basename(path))
                break
    return pinned
