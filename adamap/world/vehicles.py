"""Vehicle bodies: type, dimensions and the axle spacing the traffic model steers by."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from adamap.world.source import VEHICLE_TYPES

# per type: (share of the fleet, length range, width range, height range, wheel radius range)
_BODY_RANGES_M = {
    "sedan": (0.40, (4.3, 5.0), (1.75, 1.90), (1.40, 1.52), (0.31, 0.34)),
    "suv": (0.25, (4.4, 5.0), (1.85, 2.00), (1.65, 1.85), (0.35, 0.39)),
    "van": (0.13, (4.8, 5.6), (1.90, 2.05), (1.95, 2.30), (0.33, 0.36)),
    "truck": (0.14, (5.3, 7.5), (2.00, 2.45), (1.85, 3.20), (0.38, 0.48)),
    "bus": (0.08, (10.0, 12.0), (2.50, 2.55), (3.00, 3.20), (0.48, 0.52)),
}
PARKED_TYPES = ("sedan", "suv", "van")
"""Types that park along the kerbs."""


@dataclass(frozen=True)
class VehicleSpec:
    """One vehicle's body. Sizes in metres; `axle_m` is half the distance between the axles."""

    vehicle_id: int
    type_code: int
    length_m: float
    width_m: float
    height_m: float
    wheel_radius_m: float

    @property
    def type_name(self) -> str:
        return VEHICLE_TYPES[self.type_code]

    @property
    def axle_m(self) -> float:
        share = 0.34 if self.type_name == "bus" else 0.32
        return share * self.length_m

    @property
    def size(self) -> np.ndarray:
        return np.array([self.length_m, self.width_m, self.height_m])


def sample_spec(rng: np.random.Generator, vehicle_id: int, *, types=VEHICLE_TYPES) -> VehicleSpec:
    """A vehicle of a random type among `types` (by fleet share) with random dimensions."""
    shares = np.array([_BODY_RANGES_M[name][0] for name in types])
    name = types[int(rng.choice(len(types), p=shares / shares.sum()))]
    _, length, width, height, wheel = _BODY_RANGES_M[name]
    length_m = float(rng.uniform(*length))
    height_m = float(rng.uniform(*height))
    if name == "truck" and length_m < 6.0:  # a pickup: low
        height_m = min(height_m, 1.95)
    return VehicleSpec(
        vehicle_id=vehicle_id,
        type_code=VEHICLE_TYPES.index(name),
        length_m=length_m,
        width_m=float(rng.uniform(*width)),
        height_m=height_m,
        wheel_radius_m=float(rng.uniform(*wheel)),
    )
