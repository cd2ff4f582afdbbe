"""Shared fault-test fixtures: VAE weights and one clean reference run of the small fleet."""

import pytest

from harness import Drive, drive, fault_config, running_fleet, shipped_weights

BASELINE_FRAMES = 6


@pytest.fixture(scope="session")
def weights():
    return shipped_weights()


@pytest.fixture(scope="session")
def baseline(tmp_path_factory, weights):
    """A clean run of the 3-CAV fleet: (config, run folder, what the clock saw)."""
    config = fault_config(tmp_path_factory.mktemp("baseline"), weights, frames=BASELINE_FRAMES)
    with running_fleet(config, label="baseline") as (fleet, bus, clock):
        seen: Drive = drive(clock, range(BASELINE_FRAMES))
    return config, fleet.run_dir, seen, fleet
