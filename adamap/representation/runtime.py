"""The trained representation module as vehicles and the edge use it: batched encode and decode.

Weights live in an .npz: every parameter and buffer of a TunnelVAE (float16 for the shipped
file) and, under ``__shape__``, the ModelShape as JSON. No pickle is involved in loading.
"""

from __future__ import annotations

import copy
import json
from dataclasses import asdict
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from adamap.representation.model import ModelShape, TunnelVAE

WEIGHTS_DIR = Path(__file__).parent / "weights"
DEFAULT_WEIGHTS = WEIGHTS_DIR / "vae.npz"
POINT_CHUNK = 8 * 1024
"""Points per call of the encoder's per-point layers: 8192 points of 256 features fit the cache
(about 2x faster than 64 clouds of 1024 at once)."""

def save_weights(model: TunnelVAE, path: str | Path, *, dtype=np.float16) -> Path:
    """Write `model`'s state (floating tensors as `dtype`) and shape to an .npz."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {}
    for name, tensor in model.state_dict().items():
        value = tensor.detach().cpu().numpy()
        arrays[name] = value.astype(dtype) if value.dtype.kind == "f" else value
    shape = asdict(model.shape)
    arrays["__shape__"] = np.array(json.dumps(shape))
    np.savez(path, **arrays)
    return path


def load_model(path: str | Path | None = None) -> TunnelVAE:
    """A TunnelVAE in eval mode from weights written by `save_weights` (default: the shipped ones)."""
    path = Path(path) if path else DEFAULT_WEIGHTS
    with np.load(path, allow_pickle=False) as data:
        raw = json.loads(str(data["__shape__"]))
        raw.setdefault("bound", 0.0)  # written before the decoder's output was bounded: a linear output
        raw.setdefault("tunnel_hidden", 0)  # written before the tunnels' hidden width was set: their ends' widths
        shape = ModelShape(**{key: tuple(value) if isinstance(value, list) else value for key, value in raw.items()})
        model = TunnelVAE(shape)
        state = {}
        for name, reference in model.state_dict().items():
            state[name] = torch.from_numpy(np.array(data[name])).to(reference.dtype)
    model.load_state_dict(state)
    return model.eval()


class Representation:
    """Batched encode/decode at any mix of RFs with a trained TunnelVAE (eval mode, no gradients)."""

    def __init__(self, model: TunnelVAE):
        self.model = copy.deepcopy(model).eval()
        self.model.encoder.fuse_norms()
        for parameter in self.model.parameters():
            parameter.requires_grad_(False)

    @classmethod
    def load(cls, path: str | Path | None = None, *, threads: int | None = 1) -> "Representation":
        """The module from weights at `path` (default: the shipped ones); torch on `threads` threads."""
        if threads is not None:
            torch.set_num_threads(threads)
        return cls(load_model(path))

    @property
    def rfs(self) -> tuple[int, ...]:
        return self.model.shape.rfs

    @property
    def num_points(self) -> int:
        return self.model.shape.num_points

    def latent_dim(self, rf: int) -> int:
        return self.model.shape.latent_dims[self.model.tunnel_of(rf)]

    def _tunnels(self, rfs: Sequence[int], count: int) -> np.ndarray:
        if len(rfs) != count:
            raise ValueError(f"got {len(rfs)} RFs for {count} objects")
        return np.array([self.model.tunnel_of(int(rf)) for rf in rfs], dtype=np.int64)

    def _features(self, clouds: Sequence[np.ndarray]) -> torch.Tensor:
        """Base-encoder features (B, F) of clouds with any number of points each: the per-point
        layers over all points at once, then the max over each cloud's own rows."""
        counts = [len(c) for c in clouds]
        points = torch.from_numpy(np.concatenate(clouds).astype(np.float32, copy=False))
        chunks = [self.model.encoder.point_features(points[i : i + POINT_CHUNK]) for i in range(0, len(points), POINT_CHUNK)]
        # one amax per cloud: faster here than np.maximum.reduceat (13x), torch.segment_reduce (9x) or index_reduce (3x)
        return torch.stack([part.amax(dim=0) for part in torch.cat(chunks).split(counts)])

    @torch.inference_mode()
    def encode(self, clouds: np.ndarray, rfs: Sequence[int]) -> list[np.ndarray]:
        """Latent means, one (1024 / rf,) float32 per cloud of `clouds` (B, N, 3) box frame."""
        clouds = np.asarray(clouds, dtype=np.float32)
        if clouds.ndim != 3 or clouds.shape[1:] != (self.num_points, 3):
            raise ValueError(f"clouds must be (B, {self.num_points}, 3), got {clouds.shape}")
        tunnels = self._tunnels(rfs, len(clouds))
        if len(clouds) == 0:
            return []
        return self._tails(self._features(list(clouds)), tunnels)

    @torch.inference_mode()
    def encode_points(self, clouds: Sequence[np.ndarray], rfs: Sequence[int]) -> list[np.ndarray]:
        """Latent means of box-frame clouds (M_i, 3) of 1 to `num_points` points each, without
        resampling them to `num_points`.

        The encoder pools with a max over points, so a cloud gives the same latent as its
        resampling to `num_points` whenever that holds every point at least once, as `resample`
        does when M_i < num_points: the repeated points change nothing but the work (an object
        of 200 points costs a fifth of one of 1024).
        """
        clouds = [np.asarray(c, dtype=np.float32).reshape(-1, 3) for c in clouds]
        tunnels = self._tunnels(rfs, len(clouds))
        if not clouds:
            return []
        counts = [len(c) for c in clouds]
        if min(counts) < 1 or max(counts) > self.num_points:
            raise ValueError(f"each cloud needs 1 to {self.num_points} points, got {min(counts)} to {max(counts)}")
        return self._tails(self._features(clouds), tunnels)

    def _tails(self, current: torch.Tensor, tunnels: np.ndarray) -> list[np.ndarray]:
        """Each object's latent mean after the tails up to its tunnel, from features (B, F)."""
        latents: list[np.ndarray | None] = [None] * len(current)
        pending = np.arange(len(current))
        for k in range(int(tunnels.max()) + 1):
            current = self.model.tails[k](current)[0]
            done = tunnels[pending] == k
            for row in np.flatnonzero(done):
                latents[pending[row]] = current[row].numpy().copy()
            keep = torch.from_numpy(~done)
            current, pending = current[keep], pending[~done]
        return latents

    @torch.inference_mode()
    def decode(self, latents: Sequence[np.ndarray], rfs: Sequence[int]) -> np.ndarray:
        """Box-frame clouds (B, N, 3) float32 from latents sent at `rfs`."""
        tunnels = self._tunnels(rfs, len(latents))
        if len(latents) == 0:
            return np.zeros((0, self.num_points, 3), np.float32)
        dims = self.model.shape.latent_dims
        order: list[int] = []
        current = None
        for k in range(int(tunnels.max()), -1, -1):
            rows = np.flatnonzero(tunnels == k)
            if len(rows):
                new = np.stack([np.asarray(latents[i], np.float32).reshape(-1) for i in rows])
                if new.shape[1] != dims[k]:
                    raise ValueError(f"RF {self.rfs[k]} latents must have {dims[k]} entries, got {new.shape[1]}")
                new = torch.from_numpy(new)
                current = new if current is None else torch.cat([current, new])
                order.extend(rows.tolist())
            if current is not None:
                current = self.model.heads[k](current)
        clouds = self.model.decoder(current).numpy()
        result = np.empty_like(clouds)
        result[np.array(order)] = clouds
        return result
