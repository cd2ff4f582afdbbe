"""Random valid wire messages, for tests, fuzzing and benchmarks."""

from __future__ import annotations

import numpy as np

from adamap.schema import LABELS, MapObject, MapUpdate, ObjectDescriptor, VehicleReport, VehicleState


def sample_descriptor(rng: np.random.Generator, *, rf: int = 16, stamp_ns: int = 10**9) -> ObjectDescriptor:
    """A plausible descriptor with a float16 latent of RF `rf`."""
    covariance = np.diag(rng.uniform(0.01, 1.0, 4))
    return ObjectDescriptor(
        track_id=int(rng.integers(0, 10_000)),
        center_m=rng.uniform(-200, 200, 3),
        yaw_rad=float(rng.uniform(-np.pi, np.pi)),
        size_m=rng.uniform(1.0, 12.0, 3),
        label=str(rng.choice(LABELS)),
        label_probability=float(rng.uniform()),
        existence_probability=float(rng.uniform()),
        velocity_mps=rng.uniform(-20, 20, 3),
        kalman_covariance=covariance,
        shape_codec="vae-float16",
        rf=rf,
        shape=rng.standard_normal(1024 // rf).astype("<f2").tobytes(),
        num_points=int(rng.integers(0, 5000)),
        stamp_ns=stamp_ns,
    )


def sample_report(rng: np.random.Generator, *, objects: int = 10, vehicle_id: int = 0, frame: int = 0) -> VehicleReport:
    """A plausible report with `objects` descriptors."""
    stamp_ns = (frame + 1) * 100_000_000
    return VehicleReport(
        vehicle_id=vehicle_id,
        frame=frame,
        stamp_ns=stamp_ns,
        ego_pose=np.concatenate([rng.uniform(-200, 200, 3), rng.uniform(-0.1, 0.1, 2), rng.uniform(-3, 3, 1)]),
        ego_velocity_mps=rng.uniform(-15, 15, 3),
        timings_ms={"localize_ms": 1.5, "encode_ms": 2.0, "compute_ms": 3.5},
        compute_clock="thread_cpu",
        policy="adamap",
        objects=[sample_descriptor(rng, rf=int(rng.choice([4, 8, 16, 32, 64])), stamp_ns=stamp_ns) for _ in range(objects)],
    )


def sample_update(rng: np.random.Generator, *, objects: int = 5, kind: str = "snapshot") -> MapUpdate:
    """A plausible map update."""
    return MapUpdate(
        frame=int(rng.integers(0, 1000)),
        stamp_ns=10**9,
        kind=kind,
        cell_id=0,
        objects=[
            MapObject(
                object_id=i,
                center_m=rng.uniform(-200, 200, 3),
                yaw_rad=0.5,
                size_m=np.array([4.5, 1.8, 1.5]),
                label="sedan",
                state="confirmed",
                viewers=[1, 2],
                shape_points=rng.uniform(-1, 1, (64, 3)).astype(np.float16),
            )
            for i in range(objects)
        ],
        removed=[99],
        vehicles=[VehicleState(vehicle_id=1, pose=np.zeros(6), frame=0, transmission_ms=12.0, edge_ms=3.0, size_bytes=900, rate_bps=1e6)],
    )
