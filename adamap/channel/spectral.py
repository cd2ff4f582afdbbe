"""SINR to spectral efficiency: TS 38.214 CQI table 5.2.2.1-3, or a truncated Shannon bound.

The CQI table gives each CQI's efficiency (bit/s/Hz); it names no SINR. CQI i is chosen here
when SINR >= 10 log10(2^SE_i - 1) + gap_db, i.e. when Shannon with an implementation gap of
`gap_db` supports its efficiency; below CQI 1's threshold the link carries nothing (out of range).
The truncated Shannon option follows TR 36.942 A.1: 0 below `min_sinr_db`, attenuation * log2(1 +
SINR) above, capped at the table's top efficiency.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

CQI_TABLE_3 = (
    # (CQI, modulation, code rate x 1024, efficiency bit/s/Hz): TS 38.214 Table 5.2.2.1-3
    (1, "QPSK", 78, 0.1523),
    (2, "QPSK", 193, 0.3770),
    (3, "QPSK", 449, 0.8770),
    (4, "16QAM", 378, 1.4766),
    (5, "16QAM", 490, 1.9141),
    (6, "16QAM", 616, 2.4063),
    (7, "64QAM", 466, 2.7305),
    (8, "64QAM", 567, 3.3223),
    (9, "64QAM", 666, 3.9023),
    (10, "64QAM", 772, 4.5234),
    (11, "64QAM", 873, 5.1152),
    (12, "256QAM", 711, 5.5547),
    (13, "256QAM", 797, 6.2266),
    (14, "256QAM", 885, 6.9141),
    (15, "256QAM", 948, 7.4063),
)
CQI_EFFICIENCY = np.array([row[3] for row in CQI_TABLE_3])
MAX_EFFICIENCY = float(CQI_EFFICIENCY[-1])
SHANNON_MIN_SINR_DB = -10.0


def cqi_thresholds_db(*, gap_db: float) -> np.ndarray:
    """The lowest SINR (dB) of CQI 1..15, shape (15,), increasing."""
    return _thresholds(float(gap_db)).copy()


@lru_cache(maxsize=8)
def _thresholds(gap_db: float) -> np.ndarray:
    return 10.0 * np.log10(2.0**CQI_EFFICIENCY - 1.0) + gap_db


_EFFICIENCY_BY_CQI = np.concatenate([[0.0], CQI_EFFICIENCY])


def cqi_index(sinr_db, *, gap_db: float):
    """The CQI (0 = out of range, 1..15) reported at `sinr_db` (array or scalar)."""
    return np.searchsorted(_thresholds(float(gap_db)), sinr_db, side="right")


def cqi_efficiency(sinr_db, *, gap_db: float):
    """Spectral efficiency (bit/s/Hz) of the CQI chosen at `sinr_db`; 0 below CQI 1."""
    return _EFFICIENCY_BY_CQI[cqi_index(sinr_db, gap_db=gap_db)]


def shannon_efficiency(sinr_db, *, attenuation: float):
    """Truncated Shannon: 0 below -10 dB, attenuation * log2(1 + SINR), at most 7.4063 bit/s/Hz."""
    sinr_db = np.asarray(sinr_db, dtype=float)
    efficiency = attenuation * np.log2(1.0 + 10.0 ** (sinr_db / 10.0))
    return np.where(sinr_db < SHANNON_MIN_SINR_DB, 0.0, np.minimum(efficiency, MAX_EFFICIENCY))


def spectral_efficiency(sinr_db, *, method: str, gap_db: float, attenuation: float):
    """Efficiency (bit/s/Hz) at `sinr_db` by `method`: "cqi" or "shannon"."""
    if method == "cqi":
        return cqi_efficiency(sinr_db, gap_db=gap_db)
    if method == "shannon":
        return shannon_efficiency(sinr_db, attenuation=attenuation)
    raise ValueError(f"spectral_efficiency: unknown method {method!r} (cqi or shannon)")
