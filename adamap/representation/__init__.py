"""The VAE with early-exit tunnels, its losses, training, profile dataset and latent codec.

Modules (imported on demand, so that `codec` stays free of torch):

- `frames`: `to_box_frame`, `from_box_frame`, `resample` (object clouds in the box frame).
- `model`: `TunnelVAE` (PointNet base encoder, tails, heads, FC base decoder), `set_stage`.
- `losses`: `chamfer_l1` (torch), `emd_train` (exact assignment on a subsample), `emd_exact`.
- `runtime`: `Representation.load()`, batched `encode(clouds, rfs)` / `decode(latents, rfs)` /
  `decode_points` (the strided points the edge fuses), in float32 or bfloat16 each side
  (`encode_dtype`, `decode_dtype`; `warm_up_encoding`, `warm_up_decoding`).
- `scan`: `snap_box_clouds` (decoded clouds moved onto the rays of the LiDAR that saw them, as
  the edge does with `[representation] snap_to_rays`), `lidar_from_box`.
- `codec`: `latent_size_bytes`, `encode_latent`, `decode_latent` (float16 / int8 wire format).
- `profile`: `ProfileLevel`, `Profile`, `load_profile()` (the offline profile dataset D).
- `dataset`, `train`, `release`: town object clouds, stage-wise `train_vae`, `train_release`.
- `bench`: `bench_representation()` beside zstd and Draco.
"""
