"""Every default of adamap, as typed dataclasses, and the one TOML loader.

Each field carries a docstring (the string literal under it); `field_docs` reads them so that
the CLI and `adamap config show` can explain every setting. Defaults follow the AdaMap paper
and the project's units (ms, m, Hz, bytes in the names). A TOML file may set any subset of the fields, by section:

    [town]
    seed = 3
    [channel]
    bandwidth_hz = 300e3

Unknown sections or keys are refused with a message naming the key and the file.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path

import tomli_w


class ConfigError(ValueError):
    """A configuration file or value that adamap cannot accept."""


@dataclass
class TownConfig:
    """The built-in synthetic town and its traffic."""

    seed: int = 0
    """Seed of the town layout and of the traffic; the same seed gives the same frames."""
    size_m: float = 400.0
    """Side of the square town in metres (CARLA Town05 is about 400 m)."""
    num_vehicles: int = 150
    """Vehicles driving in the town."""
    num_cavs: int = 150
    """How many of the driving vehicles are connected (CAVs); the first ones by vehicle id."""
    num_parked: int = 0
    """Parked vehicles along the kerbs (never CAVs)."""
    num_frames: int = 100
    """Frames of the scenario."""
    rate_hz: float = 10.0
    """Frame rate of the sensors and of the system."""
    slope_max: float = 0.0
    """Largest slope of the ground, rise over run (0 = flat)."""


@dataclass
class LidarConfig:
    """The LiDAR mounted on every CAV."""

    channels: int = 64
    """Vertical channels (laser lines)."""
    azimuth_steps: int = 3750
    """Horizontal steps per revolution; channels x steps rays per scan."""
    fov_up_deg: float = 2.0
    """Upper edge of the vertical field of view, degrees."""
    fov_down_deg: float = -24.8
    """Lower edge of the vertical field of view, degrees."""
    range_m: float = 50.0
    """Maximum range in metres."""
    mount_above_roof_m: float = 1.0
    """Height of the sensor above the vehicle's roof, metres."""
    range_noise_m: float = 0.0
    """Standard deviation of the Gaussian range noise, metres."""
    dropout: float = 0.0
    """Share of returns dropped at random."""
    retain_freed_memory: bool = True
    """Keep freed heap memory mapped in a process that casts scans (glibc only, process-wide):
    a scan's large temporary arrays then reuse it instead of page-faulting fresh memory every
    scan, about a third of a scan's time on these machines. Raises the process's RSS by at most
    128 MiB of freed memory."""


@dataclass
class PerceptionConfig:
    """Hybrid object localization: detector, Kalman tracker and the RLE switch."""

    mode: str = "hybrid"
    """hybrid (RLE switch), detection (detector every frame, the No_Track ablation) or tracking."""
    rle_threshold_m: float = 0.5
    """Relative localization error under which the tracker's output is used next frame."""
    rle_share: float = 0.8
    """Share of the matched objects whose RLE must be under the threshold to use the tracker."""
    cell_m: float = 0.3
    """Cell of the bird's-eye-view grid the clustering joins points on, metres."""
    min_cluster_points: int = 10
    """Fewest scan points of a cluster that becomes a detection."""
    ground_cell_m: float = 4.0
    """Without an HD map: cell of the lowest-point ground estimate, metres."""
    ground_clearance_m: float = 0.25
    """Without an HD map: points this far above the ground estimate or less are ground, metres."""
    max_object_height_m: float = 4.5
    """Without an HD map: points higher above the ground are scenery, metres."""
    ego_half_length_m: float = 2.8
    """Points closer than this ahead of or behind the sensor, and closer than ego_half_width_m
    to its side, are the ego vehicle's own, metres."""
    ego_half_width_m: float = 1.3
    """Half width of the ego vehicle's box around the sensor (see ego_half_length_m), metres."""
    max_floating_m: float = 1.2
    """A cluster whose lowest point is higher above the ground is no vehicle (a tree crown), metres."""
    max_floating_mapped_m: float = 2.5
    """With an HD map (the static scenery, trees included, removed first): the same bound, higher,
    so that a vehicle whose roof alone shows over another vehicle is kept, metres."""
    min_object_height_m: float = 0.6
    """A cluster whose highest point is lower above the ground is no vehicle (a kerb), metres."""
    max_length_m: float = 14.0
    """Longest fitted box that is a vehicle, metres."""
    max_width_m: float = 3.2
    """Widest fitted box that is a vehicle, metres."""
    gate_m: float = 3.0
    """Largest centre distance at which a detection may be associated with a track, metres."""
    confirm_hits: int = 2
    """Detections before a new track is confirmed: reported by the tracker, counted in the RLE."""
    track_max_misses: int = 3
    """Frames a track survives without a detection."""
    report_max_misses: int = 1
    """Hybrid, in a tracking frame: a confirmed track is reported when it went unmatched in at most
    this many frames in a row up to the last one (its prediction coasts over a missed detection)."""
    process_noise: float = 4.0
    """Acceleration noise of the constant-velocity Kalman model, m/s^2."""
    measurement_noise_m: float = 0.15
    """Standard deviation of a detected centre, metres."""
    smoothing: float = 0.3
    """Weight of a new detection in the running box height and yaw of a track."""
    extract_margin_m: float = 0.3
    """Margin around a predicted box within which its points are taken from a new scan, metres."""
    heading_speed_mps: float = 1.5
    """A track faster than this (and past confirm_hits) gives the detector its heading, m/s."""


DTYPES = ("auto", "float32", "bfloat16")
"""What the VAE's encoder and decoding side may compute in (`encode_dtype`, `decode_dtype`)."""


@dataclass
class RepresentationConfig:
    """The VAE with early-exit tunnels and the latent wire format."""

    num_points: int = 1024
    """Points each object cloud is resampled to."""
    rfs: tuple[int, ...] = (4, 8, 16, 32, 64)
    """Representation factors; latent size = num_points / RF."""
    beta: float = 1e-4
    """Weight of the EMD term in the training loss."""
    kl_weight: float = 1e-6
    """Weight of the KL term in the training loss. Small, since the mean is what is sent: a heavier
    KL only raises the sampling noise the decoder trains on (held-out CD-L1 after 300 base steps
    here: 0.164 m at 1e-6, 0.167 m at 1e-4)."""
    precision: str = "float16"
    """Default latent precision on the wire: float16 or int8."""
    weights: str = ""
    """Path of the model weights; empty = the weights shipped with adamap."""
    snap_to_rays: bool = True
    """The edge moves every VAE-decoded point onto the nearest ray of the LiDAR that made the
    report (its ego pose and `[lidar]`), range kept (`representation/scan.py`): mean CD-L1 at RF 4
    over the shipped weights' whole held-out split 0.051 m against the decoder's own 0.071 m."""
    encode_dtype: str = "auto"
    """What the vehicles' encoder (its per-point layers) computes in: float32, bfloat16, or auto
    (bfloat16 where the CPU multiplies it natively, AVX-512 BF16 or AMX, else float32). Latents
    leave it as float32."""
    decode_dtype: str = "auto"
    """What the edge's decoding side (tunnel heads, base decoder) computes in, as `encode_dtype`:
    bfloat16 decodes in about a third of float32's time, for held-out CDs within 0.1 mm."""


@dataclass
class ChannelConfig:
    """The 5G uplink (3GPP TR 38.901 UMi street canyon) and its emulation."""

    seed: int = 0
    """Seed of shadowing, fading and losses."""
    carrier_hz: float = 3.5e9
    """Carrier frequency, Hz."""
    bandwidth_hz: float = 200e3
    """Radio bandwidth per CAV (dedicated) or of the cell (shared), Hz."""
    mode: str = "dedicated"
    """dedicated (each UE has bandwidth_hz) or shared (the cell's bandwidth is scheduled)."""
    scheduler: str = "round_robin"
    """Scheduler of a shared cell: round_robin or proportional_fair."""
    bs_positions: tuple[tuple[float, float], ...] = ((0.0, 0.0),)
    """Base-station positions (x, y) in metres, world frame; the town is centred on (0, 0)."""
    bs_height_m: float = 10.0
    """Base-station antenna height, metres."""
    ue_height_m: float = 1.5
    """UE antenna height, metres."""
    ue_power_dbm: float = 23.0
    """UE transmit power, dBm."""
    bs_gain_dbi: float = 8.0
    """Base-station antenna gain, dBi."""
    noise_figure_db: float = 5.0
    """Base-station receiver noise figure, dB."""
    interference_margin_db: float = 0.0
    """Extra noise rise from other cells, dB."""
    spectral_efficiency: str = "cqi"
    """SINR to spectral efficiency: cqi (TS 38.214 table 5.2.2.1-3) or shannon (truncated)."""
    slot_ms: float = 0.5
    """Slot duration (30 kHz numerology), milliseconds."""
    access_delay_ms: float = 2.0
    """Scheduling request and grant delay before the first slot, milliseconds."""
    backhaul_delay_ms: float = 1.0
    """Base station to edge server delay, milliseconds."""
    target_bler: float = 0.1
    """Block error rate of a transmission; each error costs a HARQ retransmission."""
    harq_rtt_ms: float = 4.0
    """Delay of one HARQ retransmission, milliseconds."""
    max_harq: int = 4
    """Retransmissions before the message is lost."""
    loss_rate: float = 0.0
    """Extra share of reports dropped at random (fault injection)."""
    rician_k_db: float = 9.0
    """Rician K factor of the fast fading in LOS, dB (TR 38.901 Table 7.5-6 UMi); NLOS is Rayleigh."""
    los_corr_m: float = 50.0
    """Correlation distance of the LOS state as a UE moves, metres (TR 38.901 Table 7.6.3.1-2)."""
    sf_corr_los_m: float = 10.0
    """Decorrelation distance of LOS shadow fading, metres (Gudmundson)."""
    sf_corr_nlos_m: float = 13.0
    """Decorrelation distance of NLOS shadow fading, metres (Gudmundson)."""
    environment_speed_mps: float = 1.0
    """Speed of the moving scatterers: the Doppler floor of a UE that stands still, m/s."""
    cqi_gap_db: float = 2.0
    """CQI i is used when SINR >= 10 log10(2^SE_i - 1) + this gap, dB."""
    shannon_attenuation: float = 0.6
    """Attenuation of the truncated Shannon mapping (TR 36.942 A.1)."""
    pf_window_slots: float = 100.0
    """Averaging window of the proportional-fair scheduler's throughput, slots."""
    downlink: bool = False
    """Emulate the downlink too: the emulator carries each map update to every cell's vehicles as one
    broadcast (`adamap.channel.downlink`) on the delivered downlink key."""
    downlink_bandwidth_hz: float = 5e6
    """Bandwidth of a cell's downlink broadcast, Hz."""
    downlink_power_dbm: float = 38.0
    """Base-station transmit power over the downlink bandwidth, dBm (TR 38.901 Table 7.8-1: 44 dBm over 20 MHz)."""
    ue_noise_figure_db: float = 9.0
    """UE receiver noise figure, dB (TR 38.901 Table 7.8-1)."""
    downlink_access_delay_ms: float = 0.5
    """Downlink scheduling delay before the first slot (no request and grant), milliseconds."""
    realtime_priority: int = 10
    """SCHED_RR priority (1-99) a real-time emulator asks for, for itself, its admission process and
    Zenoh's threads, so that it does not wait for a CPU behind the fleet (0: normal scheduling; see
    `channel_emulator.scheduling`). Where that is not permitted it runs normally and logs so."""


@dataclass
class ControlConfig:
    """The control plane: object selection and the RF optimiser (Algorithm 1)."""

    latency_budget_ms: float = 100.0
    """H: the end-to-end latency requirement, milliseconds."""
    percentile: float = 0.99
    """p: the share of frames that must meet H."""
    subspaces: int = 4
    """Sub-spaces each box is split into for the space density (1, 2 or 4: 2 x 2 along length and width)."""
    density_threshold: int = 1024
    """Points per sub-space above which further viewers are redundant."""
    face_samples: int = 2
    """Rays per side-face cell of a sub-space used to predict points and occlusion."""
    blind_spot_points: int = 50
    """Where2comm: an object is a neighbour's blind spot when it would see fewer points than this."""
    blind_spot_cell_m: float = 2.0
    """Where2comm: side of the bird's-eye-view cells whose scan points are sent when they are a neighbour's blind spot."""
    precisions: tuple[str, ...] = ("float16", "int8")
    """Latent precisions the optimiser may choose from (levels are RF x precision)."""
    level_min_gain: float = 0.01
    """A level is on the optimiser's ladder only if its mean loss in D is more than this share
    below that of every cheaper level: smaller gains (RF 4 in float16 against int8, about 0.01 %,
    for twice the bytes) are below what D's 64 held-out objects resolve, and not worth the bytes."""
    samples: int = 16
    """Perturbed samples per gradient step (sample average approximation)."""
    latency_samples: int = 256
    """Rate samples drawn once per decision to estimate Prob(L <= H)."""
    inner_steps: int = 3
    """Gradient steps of the primal subproblem per dual step."""
    outer_steps: int = 4
    """Dual sub-gradient steps on lambda."""
    step_size: float = 0.75
    """Step of the primal gradient ascent, in log2-RF units (the gradient is scaled to max 1)."""
    perturbation: float = 0.3
    """Standard deviation of the random deviation N_o of the RFs, in log2-RF units."""
    dual_step: float = 2.0
    """Step of the dual sub-gradient on lambda, per unit of constraint violation."""
    initial_log2_rf: float = 4.0
    """Start point of the relaxed log2 RF when there is no warm start from the last frame."""
    rate_ewma: float = 0.3
    """Weight of the newest observation in the rate predictor's EWMA of log rate."""
    rate_prior_bps: float = 400e3
    """Predicted wireless rate before any observation or link estimate, bits per second."""
    rate_prior_from_link: bool = True
    """Before its first measured rate, a CAV starts from the channel model's median link at its
    position (path loss with the LOS probability to the base stations, no shadowing or fading
    draw: what a UE knows of the cell's coverage) instead of `rate_prior_bps`."""
    rate_prior_log_std: float = 0.5
    """Standard deviation of log rate before any observation."""
    rate_min_log_std: float = 0.1
    """Floor of the predicted standard deviation of log rate."""
    seed: int = 0
    """Seed of the optimiser's perturbations."""


@dataclass
class MappingConfig:
    """The edge's global map and the vehicles' local maps."""

    match_gate_m: float = 2.5
    """Largest distance between a descriptor and an object's predicted location to match."""
    confirm_hits: int = 2
    """Observations before a tentative object is confirmed."""
    lost_after_s: float = 0.3
    """Seconds unseen after which an object is lost."""
    remove_after_s: float = 1.0
    """Seconds unseen after which an object is removed."""
    snapshot_every_frames: int = 10
    """A full snapshot goes out every this many frames."""
    fused_points: int = 2048
    """Point budget of an object's fused cloud."""
    reuse_max_age_s: float = 10.0
    """A shape that last grew less than this ago may be reused (AdaMap-Reuse): a vehicle's shape
    does not change, only the views of it do."""
    reuse_refresh_s: float = 0.25
    """AdaMap-Reuse sends nothing of an object the map saw less than this ago and already predicts
    within `reuse_position_m` and `reuse_speed_mps` of what the CAV sees (and whose shape it
    holds); below `lost_after_s`, so that such an object stays confirmed. This is for the object's
    lead, the lowest-id CAV among those whose reports the map last saw it in."""
    reuse_position_m: float = 0.5
    """... the largest XY distance between the map's dead-reckoned centre and the CAV's (the
    paper's RLE switch threshold)."""
    reuse_speed_mps: float = 1.0
    """... the largest difference between the map's velocity and the CAV's."""
    reuse_backup_s: float = 0.1
    """How much longer than `reuse_refresh_s` a CAV that is not the object's lead waits before it
    refreshes the object: one frame, so that of several CAVs that see an object one refreshes it,
    and the others do a frame later where the lead no longer sees it (the map may mark the object
    lost for that frame; it keeps it)."""
    reuse_seen_position_m: float = 0.0
    """With more than 0, an object the map saw too long ago goes by its id alone (a report's
    `seen` list, no measurement) where the map predicts it within this (XY, metres) of the CAV's
    estimate, instead of as a 14-byte row. Off by default: at 0.25 m (150 CAVs x 60 frames, seed
    0) it saved 1.5 of 66 bytes a CAV-frame and cost 0.3 % of the map's completeness (98.9 %
    against 99.2 %) and 2 cm of its position error (the map then dead-reckons what it would have
    measured) ..."""
    reuse_seen_speed_mps: float = 0.5
    """... and within this of its velocity; otherwise as a keep-alive row."""
    reuse_min_points: int = 512
    """Fused points (occupied cells of the fusion grid) an object needs before its shape counts as
    good whatever a CAV sees of it. The shipped decoder keeps its points inside the box, so a
    car's fused cloud fills about 500 to 1,000 cells of the 20^3 grid after a few frames."""
    reuse_novel_share: float = 0.5
    """A smaller shape is reused too unless at least this share of the CAV's view of the object
    lies farther than `reuse_novel_m` from it (a side the map has not seen); 0 turns that off."""
    reuse_novel_m: float = 1.0
    """...metres, both placed in the CAV's box of the object."""
    process_noise_mps2: float = 2.0
    """Standard deviation of the white-noise acceleration of the constant-velocity model, m/s^2."""
    min_position_std_m: float = 0.1
    """Floor on a descriptor's position standard deviation (added to its covariance), metres."""
    min_velocity_std_mps: float = 0.3
    """Floor on a descriptor's velocity standard deviation (added to its covariance), m/s."""
    merge_distance_m: float = 1.0
    """Two objects whose updated centres come closer than this are merged (the younger goes)..."""
    merge_velocity_mps: float = 1.0
    """...when their velocities also differ by less than this and no CAV saw both this frame."""
    attribute_smoothing: float = 0.3
    """Weight of a frame's observations in the running size, yaw, height and existence."""
    fuse_grid: int = 20
    """Voxels per axis of the box-frame grid an object's clouds are fused into."""
    fuse_points_per_view: int = 64
    """Points of each received cloud that are fused (evenly strided); bounds the fusion cost."""
    fuse_views_per_object: int = 3
    """Views of one object fused per frame, over all its micro-batches (lowest RF first, CAVs in
    turns); bounds decode and fusion."""
    shape_downlink_points: int = 128
    """Points of the fused cloud sent on the downlink (float16, box frame)."""
    shape_resend_growth: float = 0.15
    """Relative growth of an object's fused point count after which its shape is sent again..."""
    shape_resend_min_s: float = 0.5
    """...but no sooner than this many seconds (of fusion stamps) after it was last sent..."""
    shape_resends_per_delta: int = 16
    """...and at most this many objects' shapes sent again per delta (largest growth first)."""
    delta_shape_stamp_s: float = 0.5
    """A shape stamp that aged less than this is not sent in a delta without its shape, seconds."""
    delta_position_m: float = 0.05
    """A centre or Kalman position that moved less than this is not sent in a delta, metres."""
    delta_velocity_mps: float = 0.1
    """A velocity that changed less than this is not sent in a delta, m/s."""
    delta_seen_s: float = 0.2
    """... unless the map saw the object at least this much later than the subscribers know (a
    sighting without a measurement moves nothing: AdaMap-Reuse's `seen` lists), so that
    the CAVs learn it is still seen, seconds."""
    delta_yaw_rad: float = 0.01
    """A heading that changed less than this is not sent in a delta, radians."""
    delta_size_m: float = 0.02
    """A box size that changed less than this is not sent in a delta, metres."""
    delta_probability: float = 0.02
    """An existence probability that changed less than this is not sent in a delta."""
    delta_covariance_rel: float = 0.25
    """A covariance whose relative (Frobenius) change is below this is not sent in a delta."""
    quality_range_m: float = 50.0
    """Map quality counts the vehicles within this distance of any CAV, metres."""
    quality_match_m: float = 1.0
    """A vehicle counts as in the map when an object lies within this distance, metres."""
    quality_shape_every_frames: int = 10
    """Every this many frames (0: never) map quality also scores the shapes: the CD-L1 between
    each matched object's downlink shape and the vehicle's true outer surface (town source and
    lock-step only: it takes the edge a few hundred ms)."""


@dataclass
class TransportConfig:
    """Zenoh sessions."""

    mode: str = "client"
    """Zenoh mode of an agent: client, peer or router."""
    connect: tuple[str, ...] = ()
    """Endpoints to connect to, e.g. tcp/127.0.0.1:7447."""
    listen: tuple[str, ...] = ()
    """Endpoints to listen on."""
    multicast_scouting: bool = False
    """Multicast scouting; off by default since it fails silently in containers."""
    shared_memory: bool = False
    """Same-host shared memory for large messages."""
    tls_root_ca_certificate: str = ""
    """PEM file of the CA that signed every adamap certificate (TLS and mTLS); empty: no TLS."""
    tls_certificate: str = ""
    """PEM certificate this process presents on tls/ links (router: listen; client: connect)."""
    tls_private_key: str = ""
    """PEM (PKCS#8) private key of `tls_certificate`."""
    tls_mtls: bool = False
    """Mutual TLS: both ends present a certificate signed by the CA; the ACL matches its common name."""
    access_control_file: str = ""
    """Router only: a JSON/JSON5 file holding the Zenoh `access_control` object; empty: no ACL."""


@dataclass
class FleetConfig:
    """A run of the whole system: which processes, how many vehicles, which clock."""

    source: str = "town"
    """Sensor source: town (the built-in synthetic town) or opv2v:PATH."""
    cavs: int = 20
    """CAVs taking part (the first ones of the town)."""
    frames: int = 50
    """Frames to run."""
    vehicles_per_process: int = 0
    """CAVs hosted by one vehicle-agent process; 0: as many processes as CPU cores, the CAVs
    split evenly (in lock-step each process works one vehicle at a time)."""
    clock: str = "lockstep"
    """lockstep (tick per frame, emulated delays) or realtime (10 Hz wall clock)."""
    policy: str = "adamap"
    """The system each vehicle runs (see `adamap policies`)."""
    tick_deadline_ms: float = 30000.0
    """Lock-step: longest wait for a frame's reports and map update before the next tick."""
    realtime_deadline_ms: float = 300.0
    """Real time: how long after its tick the edge waits for a frame's reports before closing it."""
    replay: str = "auto"
    """Sensor replay: "on" makes each vehicle agent compute its vehicles' frames (scans and ground
    truth) before the run and serve them from memory, as a recorded drive is replayed, so that the
    run measures the system and not the LiDAR simulator; "off" computes each frame when its tick
    comes; "auto" is on in real time and off in lock-step (where sensing is not timed)."""
    out_dir: str = "runs"
    """Folder under which each run writes its run folder."""
    router_port: int = 0
    """TCP port of the router on 127.0.0.1; 0 picks a free one."""
    ego_refresh_s: float = 2.0
    """A report leaves out the CAV's ego pose and velocity, for the receivers to dead-reckon from
    the last report that carried them (`adamap.schema.reckon_ego`), while that report is at most
    this old, the map lists the CAV, and the dead-reckoned state is within the tolerances below
    (a report with Where2comm's area points always carries them); 0: every report carries them."""
    ego_tolerance_m: float = 0.5
    """Largest distance between the dead-reckoned and the true ego position of a report without them
    (the map's CAV positions place the viewers of the selection; the channel's path loss and
    cell choice vary over metres; ETSI CAM generation sends on 4 m). 150 CAVs x 60 frames, seed 0,
    AdaMap-Reuse: with 0.2 m and a 1 s refresh 66.1 B a CAV-frame, with 0.5 m and 2 s 63.8 B, the
    map's completeness and position error alike."""
    ego_tolerance_rad: float = 0.01
    """Largest difference between the last sent and the true roll, pitch and yaw of such a report."""
    ego_tolerance_mps: float = 1.0
    """Largest difference between the last sent and the true ego velocity of such a report (the
    channel's fading takes the speed; a velocity off by more soon moves the position off too)."""


@dataclass
class AdaMapConfig:
    """The resolved configuration of a run; saved into every run folder."""

    town: TownConfig = field(default_factory=TownConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    representation: RepresentationConfig = field(default_factory=RepresentationConfig)
    channel: ChannelConfig = field(default_factory=ChannelConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    mapping: MappingConfig = field(default_factory=MappingConfig)
    transport: TransportConfig = field(default_factory=TransportConfig)
    fleet: FleetConfig = field(default_factory=FleetConfig)


def field_docs(cls: type) -> dict[str, str]:
    """The attribute docstrings of a dataclass, by field name."""
    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body
    docs: dict[str, str] = {}
    for node, after in zip(body, body[1:]):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(after, ast.Expr)
            and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)
        ):
            docs[node.target.id] = inspect.cleandoc(after.value.value)
    return docs


def to_dict(config) -> dict:
    """A dataclass config as plain TOML-ready values (tuples become lists)."""
    return _plain(dataclasses.asdict(config))


def _plain(value):
    if isinstance(value, dict):
        return {key: _plain(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(item) for item in value]
    return value


def from_dict(cls, data: dict, *, where: str = "config"):
    """Build dataclass `cls` from `data`, refusing unknown keys and ill-typed values."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a table, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(
            f"{where}: unknown key {unknown[0]!r} (known keys: {', '.join(sorted(names))})"
        )
    values = {}
    for name, raw in data.items():
        values[name] = _coerce(hints[name], raw, where=f"{where}.{name}")
    return cls(**values)


def _coerce(hint, raw, *, where: str):
    if dataclasses.is_dataclass(hint):
        return from_dict(hint, raw, where=where)
    origin = typing.get_origin(hint)
    if origin is tuple:
        if not isinstance(raw, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {raw!r}")
        args = typing.get_args(hint)
        inner = args[0] if len(args) == 2 and args[1] is Ellipsis else None
        if inner is None:
            if len(args) != len(raw):
                raise ConfigError(f"{where}: expected {len(args)} items, got {len(raw)}")
            return tuple(_coerce(a, r, where=where) for a, r in zip(args, raw))
        return tuple(_coerce(inner, r, where=where) for r in raw)
    if hint is float:
        if isinstance(raw, bool) or not isinstance(raw, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {raw!r}")
        return float(raw)
    if hint is int:
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise ConfigError(f"{where}: expected an integer, got {raw!r}")
        return raw
    if hint is bool:
        if not isinstance(raw, bool):
            raise ConfigError(f"{where}: expected true or false, got {raw!r}")
        return raw
    if hint is str:
        if not isinstance(raw, str):
            raise ConfigError(f"{where}: expected a string, got {raw!r}")
        return raw
    raise ConfigError(f"{where}: unsupported type {hint!r}")


def load_config(path: str | Path | None = None) -> AdaMapConfig:
    """The defaults, overridden by the TOML file at `path` (if any)."""
    if path is None:
        return AdaMapConfig()
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{path}: not valid TOML: {error}") from None
    return from_dict(AdaMapConfig, data, where=str(path))


def save_config(config: AdaMapConfig, path: str | Path) -> Path:
    """Write the resolved config as TOML; `load_config` reads it back unchanged."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(tomli_w.dumps(to_dict(config)))
    return path


def replace(config, **changes):
    """A copy of a (nested) config with `section__field=value` changes applied."""
    sections: dict[str, dict] = {}
    for key, value in changes.items():
        section, _, name = key.partition("__")
        sections.setdefault(section, {})[name] = value
    updated = {
        section: dataclasses.replace(getattr(config, section), **fields)
        for section, fields in sections.items()
    }
    return dataclasses.replace(config, **updated)
