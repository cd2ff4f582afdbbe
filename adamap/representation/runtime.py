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

from adamap.config import DTYPES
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


def native_bfloat16() -> bool:
    """Whether this CPU has bfloat16 matrix instructions (AVX-512 BF16 or AMX) for torch's CPU
    kernels; elsewhere bfloat16 is emulated and slower than float32."""
    checks = (getattr(torch.cpu, "_is_avx512_bf16_supported", None), getattr(torch.cpu, "_is_amx_tile_supported", None))
    return any(check is not None and check() for check in checks)


def resolve_dtype(name: str) -> torch.dtype:
    """The torch dtype a `DTYPES` name (`adamap.config`) stands for on this machine: "auto" is
    bfloat16 where the CPU multiplies it natively (`native_bfloat16`), else float32."""
    if name not in DTYPES:
        raise ValueError(f"dtype must be one of {', '.join(DTYPES)}, got {name!r}")
    if name == "auto":
        return torch.bfloat16 if native_bfloat16() else torch.float32
    return getattr(torch, name)


def row_bucket(rows: int) -> int:
    """The batch size a bfloat16 decode pads `rows` rows to: a multiple of 32 up to 512, of 128
    above. oneDNN builds a kernel for every new (rows, in, out) shape of a bfloat16 linear layer
    (about 25 ms a first call here, the call itself well under 1 ms), so a few sizes, built once
    by `Representation.warm_up_decoding`, keep that cost out of the frames."""
    step = 32 if rows <= 512 else 128
    return max(step, -(-rows // step) * step)


POINT_BUCKET = 512
"""A bfloat16 encode pads its last chunk of points to a multiple of this (16 sizes up to
POINT_CHUNK), for the reason of `row_bucket`."""


class Representation:
    """Batched encode/decode at any mix of RFs with a trained TunnelVAE (eval mode, no gradients).

    The encoder's per-point layers run in `encode_dtype` and the decoding side (heads and base
    decoder) in `decode_dtype` (`DTYPES`); the tails, the pooling and what comes out (latents,
    clouds) stay float32. bfloat16 where the CPU has it natively takes about a third of float32's
    time either side, for a held-out CD within 0.1 mm of float32's (weights README)."""

    def __init__(self, model: TunnelVAE, *, encode_dtype: str = "float32", decode_dtype: str = "float32"):
        self.model = copy.deepcopy(model).eval()
        self.model.encoder.fuse_norms()
        for parameter in self.model.parameters():
            parameter.requires_grad_(False)
        self._encode_dtype, self._decode_dtype = resolve_dtype(encode_dtype), resolve_dtype(decode_dtype)
        self._encoder = self.model.encoder if self._encode_dtype == torch.float32 else copy.deepcopy(self.model.encoder).to(self._encode_dtype)
        if self._decode_dtype == torch.float32:
            self._heads, self._decoder = self.model.heads, self.model.decoder.layers
        else:
            self._heads, self._decoder = copy.deepcopy(self.model.heads).to(self._decode_dtype), copy.deepcopy(self.model.decoder.layers).to(self._decode_dtype)
        self._last_layers: dict[tuple[int, int], tuple[torch.Tensor, torch.Tensor]] = {}
        self._warm: set = set()

    @classmethod
    def load(cls, path: str | Path | None = None, *, threads: int | None = 1, encode_dtype: str = "float32",
             decode_dtype: str = "float32") -> "Representation":
        """The module from weights at `path` (default: the shipped ones); torch on `threads`
        threads; the encoder in `encode_dtype`, the decoding side in `decode_dtype`."""
        if threads is not None:
            torch.set_num_threads(threads)
        return cls(load_model(path), encode_dtype=encode_dtype, decode_dtype=decode_dtype)

    @property
    def encode_dtype(self) -> str:
        """The dtype the encoder's per-point layers compute in ("float32" or "bfloat16")."""
        return str(self._encode_dtype).removeprefix("torch.")

    @property
    def decode_dtype(self) -> str:
        """The dtype the decoding side computes in ("float32" or "bfloat16")."""
        return str(self._decode_dtype).removeprefix("torch.")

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
        total = len(points)
        if self._encode_dtype != torch.float32:
            points = points.to(self._encode_dtype)
            last = total % POINT_CHUNK
            if last % POINT_BUCKET:  # zero points after the last cloud, dropped before the pooling
                points = torch.cat([points, points.new_zeros(POINT_BUCKET - last % POINT_BUCKET, 3)])
        chunks = [self._encoder.point_features(points[i : i + POINT_CHUNK]) for i in range(0, len(points), POINT_CHUNK)]
        # one amax per cloud: faster here than np.maximum.reduceat (13x), torch.segment_reduce (9x) or index_reduce (3x)
        return torch.stack([part.amax(dim=0) for part in torch.cat(chunks)[:total].split(counts)]).float()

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
        if len(latents) == 0:
            self._tunnels(rfs, 0)
            return np.zeros((0, self.num_points, 3), np.float32)
        hidden, order = self._hidden(latents, rfs)
        return self._points(self._decoder[-1](hidden), order)

    @torch.inference_mode()
    def decode_points(self, latents: Sequence[np.ndarray], rfs: Sequence[int], *, points: int, offset: int = 0) -> np.ndarray:
        """(B, P, 3) rows of the clouds `decode` gives: every stride-th point from `offset %
        stride`, stride = ceil(num_points / points). Only those outputs of the last layer are
        computed (at 64 of 1024 points, a sixteenth of it)."""
        if len(latents) == 0:
            self._tunnels(rfs, 0)
            return np.zeros((0, len(self.strided_rows(points, offset)), 3), np.float32)
        hidden, order = self._hidden(latents, rfs)
        weight, bias = self._last_layer(points=points, offset=offset)
        return self._points(torch.nn.functional.linear(hidden, weight, bias), order)

    def strided_rows(self, points: int, offset: int = 0) -> np.ndarray:
        """Which of the num_points rows `decode_points(points=..., offset=...)` gives."""
        stride = max(1, -(-self.num_points // points))
        return np.arange(offset % stride, self.num_points, stride)

    def _hidden(self, latents: Sequence[np.ndarray], rfs: Sequence[int]) -> tuple[torch.Tensor, np.ndarray]:
        """The base decoder's last hidden layer for `latents` (B rows, then any `_pad` rows),
        deepest tunnel first, and the order of their rows in it."""
        tunnels = self._tunnels(rfs, len(latents))
        dims = self.model.shape.latent_dims
        order: list[int] = []
        current = None
        for k in range(int(tunnels.max()), -1, -1):
            rows = np.flatnonzero(tunnels == k)
            if len(rows):
                new = np.stack([np.asarray(latents[i], np.float32).reshape(-1) for i in rows])
                if new.shape[1] != dims[k]:
                    raise ValueError(f"RF {self.rfs[k]} latents must have {dims[k]} entries, got {new.shape[1]}")
                new = torch.from_numpy(new).to(self._decode_dtype)
                current = new if current is None else torch.cat([current, new])
                order.extend(rows.tolist())
            if current is not None:
                current = self._heads[k](self._pad(current))[: len(current)]
        return self._decoder[:-1](self._pad(current)), np.array(order)

    def _pad(self, rows: torch.Tensor) -> torch.Tensor:
        """`rows` with zero rows after them up to `row_bucket` when decoding in bfloat16, so that
        few kernel shapes ever run; the callers drop the padding's outputs."""
        count = len(rows)
        if self._decode_dtype == torch.float32 or row_bucket(count) == count:
            return rows
        return torch.cat([rows, rows.new_zeros(row_bucket(count) - count, rows.shape[1])])

    def warm_up_encoding(self) -> None:
        """Run the encoder's per-point layers once at every chunk size a bfloat16 encode uses
        (`POINT_BUCKET` multiples up to `POINT_CHUNK`), so that it builds its kernels here rather
        than in a frame. Once per runtime; nothing to do in float32."""
        if self._encode_dtype == torch.float32 or "encoding" in self._warm:
            return
        with torch.inference_mode():
            for size in range(POINT_BUCKET, POINT_CHUNK + 1, POINT_BUCKET):
                self._encoder.point_features(torch.zeros(size, 3, dtype=self._encode_dtype))
        self._warm.add("encoding")

    def warm_up_decoding(self, *, rows: Sequence[int] | None = None, points: tuple[int, ...] = ()) -> None:
        """Run the decoding side once at the `row_bucket` size of each batch size in `rows`
        (default: every size up to 1,024), the full last layer and its cuts for `decode_points` at
        each of `points`, so that a bfloat16 decode builds its kernels here rather than in a frame.
        Nothing to do in float32."""
        if self._decode_dtype == torch.float32:
            return
        sizes = [size for size in sorted({row_bucket(n) for n in (range(1, 1025) if rows is None else rows)}) if (size, points) not in self._warm]
        self._warm.update((size, points) for size in sizes)
        dims = (self.model.shape.feature_dim, *self.model.shape.latent_dims)
        with torch.inference_mode():
            for size in sizes:
                for k, head in enumerate(self._heads):
                    head(torch.zeros(size, dims[k + 1], dtype=self._decode_dtype))
                hidden = self._decoder[:-1](torch.zeros(size, dims[0], dtype=self._decode_dtype))
                self._decoder[-1](hidden)
                for count in points:
                    torch.nn.functional.linear(hidden, *self._last_layer(points=count, offset=0))

    def _points(self, outputs: torch.Tensor, order: np.ndarray) -> np.ndarray:
        """(B, P, 3) float32 clouds, rows back in the latents' order, from last-layer outputs
        (their padding rows dropped)."""
        outputs = outputs[: len(order)].float()
        bound = self.model.decoder.bound
        if bound > 0:  # the decoder's own output bound (see FCDecoder)
            outputs = bound * torch.tanh(outputs)
        clouds = outputs.view(len(order), -1, 3).numpy()
        result = np.empty_like(clouds)
        result[order] = clouds
        return result

    def _last_layer(self, *, points: int, offset: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The decoder's last layer cut to the outputs of the strided points (cached)."""
        index = self.strided_rows(points, offset)
        key = (len(index), int(index[0]) if len(index) else 0)
        if key not in self._last_layers:
            last = self._decoder[-1]
            select = torch.from_numpy((3 * index[:, None] + np.arange(3)).reshape(-1))
            self._last_layers[key] = (last.weight[select].contiguous(), last.bias[select].contiguous())
        return self._last_layers[key]
