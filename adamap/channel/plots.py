"""Figures of the channel model: path loss and rate against distance, rate of a moving UE."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from adamap.channel import pathloss  # noqa: E402
from adamap.channel.fading import gain_quantiles_db  # noqa: E402
from adamap.channel.grants import slot_bits  # noqa: E402
from adamap.channel.link import noise_dbm  # noqa: E402
from adamap.channel.model import ChannelModel  # noqa: E402
from adamap.config import ChannelConfig  # noqa: E402


def expected_rate_bps(path_loss_db, *, los: bool, config: ChannelConfig):
    """Rate over fast fading at median shadowing for each path loss (array), less HARQ losses."""
    noise = noise_dbm(bandwidth_hz=config.bandwidth_hz, noise_figure_db=config.noise_figure_db)
    sinr = config.ue_power_dbm + config.bs_gain_dbi - np.asarray(path_loss_db) - noise - config.interference_margin_db
    k_linear = 10.0 ** (config.rician_k_db / 10.0) if los else 0.0
    bits = slot_bits(sinr[:, None] + gain_quantiles_db(k_linear)[None, :], config=config).mean(axis=1)
    return bits / (config.slot_ms * 1e-3) * (1.0 - config.target_bler)


def moving_ue_trace(config: ChannelConfig, *, duration_s: float = 60.0, speed_mps: float = 10.0, size_bytes: int = 1000):
    """Times, delivered rates and estimated rates (bit/s) of a UE driving out from the BS and back."""
    model = ChannelModel(config)
    bs = np.asarray(config.bs_positions[0], dtype=float)
    times = np.arange(0.0, duration_s, 0.1)
    half = duration_s / 2
    distance = 20.0 + speed_mps * np.where(times < half, times, 2 * half - times)
    delivered, estimated = [], []
    for t, d in zip(times, distance):
        position = tuple(bs + np.array([d, 0.0]))
        estimated.append(model.link_estimate(0, position, t)[0])
        delivered.append(model.deliver(ue_id=0, size_bytes=size_bytes, position_m=position, speed_mps=speed_mps, now_s=t).rate_bps)
    return times, np.array(delivered), np.array(estimated), distance


def plot_channel(out_dir, config: ChannelConfig | None = None) -> list[Path]:
    """Write channel_pathloss.png, channel_rate.png and channel_moving_ue.png; return their paths."""
    config = config or ChannelConfig()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    kwargs = dict(carrier_hz=config.carrier_hz, bs_height_m=config.bs_height_m, ue_height_m=config.ue_height_m)
    d = np.linspace(10.0, 600.0, 300)
    los_db, nlos_db = pathloss.los_path_loss_db(d, **kwargs), pathloss.nlos_path_loss_db(d, **kwargs)
    paths = []

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(d, los_db, label="LOS")
    ax.plot(d, nlos_db, label="NLOS")
    p_los = pathloss.los_probability(d)
    ax.plot(d, p_los * los_db + (1 - p_los) * nlos_db, "--", label="weighted by P(LOS)")
    ax.set(xlabel="2D distance (m)", ylabel="path loss (dB)", title=f"UMi street canyon, {config.carrier_hz / 1e9:g} GHz")
    ax.grid(alpha=0.3)
    ax.legend()
    paths.append(_save(fig, out_dir / "channel_pathloss.png"))

    fig, ax = plt.subplots(figsize=(6, 4))
    far = np.linspace(10.0, 2000.0, 400)
    for label, los, loss in (("LOS", True, pathloss.los_path_loss_db(far, **kwargs)), ("NLOS", False, pathloss.nlos_path_loss_db(far, **kwargs))):
        ax.plot(far, expected_rate_bps(loss, los=los, config=config) / 1e6, label=label)
    ax.set(xlabel="2D distance (m)", ylabel="rate (Mbit/s)", title=f"uplink rate, {config.bandwidth_hz / 1e3:g} kHz, {config.spectral_efficiency}")
    ax.grid(alpha=0.3)
    ax.legend()
    paths.append(_save(fig, out_dir / "channel_rate.png"))

    times, delivered, estimated, distance = moving_ue_trace(config)
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(times, delivered / 1e6, ".", ms=3, label="delivered (1 kB messages)")
    ax.plot(times, estimated / 1e6, label="link_estimate")
    ax.set(xlabel="time (s)", ylabel="rate (Mbit/s)", title="UE driving out to 320 m and back at 10 m/s")
    twin = ax.twinx()
    twin.plot(times, distance, color="grey", alpha=0.4)
    twin.set_ylabel("distance to BS (m)")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left")
    paths.append(_save(fig, out_dir / "channel_moving_ue.png"))
    return paths


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


