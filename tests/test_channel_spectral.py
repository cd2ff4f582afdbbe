"""SINR to spectral efficiency: the CQI table's edges and the truncated Shannon option."""

import numpy as np
import pytest

from adamap.channel import spectral


def test_cqi_table_3_efficiencies():
    assert len(spectral.CQI_TABLE_3) == 15
    assert spectral.CQI_EFFICIENCY[0] == 0.1523
    assert spectral.MAX_EFFICIENCY == 7.4063
    assert np.all(np.diff(spectral.CQI_EFFICIENCY) > 0)


def test_cqi_edges():
    gap = 2.0
    thresholds = spectral.cqi_thresholds_db(gap_db=gap)
    below_cqi1 = thresholds[0] - 1e-6
    assert spectral.cqi_efficiency(below_cqi1, gap_db=gap) == 0.0
    assert spectral.cqi_index(below_cqi1, gap_db=gap) == 0
    assert spectral.cqi_efficiency(thresholds[0], gap_db=gap) == 0.1523
    assert spectral.cqi_efficiency(thresholds[-1] - 1e-6, gap_db=gap) == 6.9141
    assert spectral.cqi_efficiency(thresholds[-1], gap_db=gap) == 7.4063
    assert spectral.cqi_efficiency(60.0, gap_db=gap) == 7.4063
    assert spectral.cqi_efficiency(-30.0, gap_db=gap) == 0.0


def test_cqi_mapping_is_monotone_and_below_shannon():
    sinr = np.linspace(-15, 40, 1000)
    efficiency = spectral.cqi_efficiency(sinr, gap_db=2.0)
    assert np.all(np.diff(efficiency) >= 0)
    assert np.all(efficiency <= np.log2(1 + 10 ** (sinr / 10)))


def test_truncated_shannon():
    assert spectral.shannon_efficiency(-10.1, attenuation=0.6) == 0.0
    assert spectral.shannon_efficiency(0.0, attenuation=0.6) == pytest.approx(0.6)
    assert spectral.shannon_efficiency(80.0, attenuation=0.6) == spectral.MAX_EFFICIENCY
    with pytest.raises(ValueError):
        spectral.spectral_efficiency(10.0, method="magic", gap_db=2.0, attenuation=0.6)
