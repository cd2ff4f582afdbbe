"""The VAE with early-exit tunnels (paper Sec. 3.2).

    cloud (B, N, 3) -> base encoder (PointNet) -> feature (B, F)
      -> tail[0] -> latent dims[0]  -> tail[1] -> latent dims[1] -> ... (encoding to RF k stops at tail k)
    latent dims[k] -> head[k] -> dims[k-1] -> ... -> head[0] -> (B, F) -> base decoder (FC) -> (B, N, 3)

Tunnel k is the pair (tail[k], head[k]); tunnel 0 is the outermost (largest latent, smallest RF).
Each tail outputs a mean and a log-variance (VAE); the mean is what a vehicle sends and what the
next tail takes as input. Tunnels are trained one after another (`freeze_all`, then train only
the new tunnel); see `train.py`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import nn


INITIAL_LOGVAR = -8.0
"""Initial log-variance of every latent: a small sampling noise at first, so that the decoder
learns to use the latents instead of collapsing to the mean shape (unit noise on a fresh
256-dim latent drowns its mean); the KL term raises it where a dimension is not needed."""


OUTPUT_BOUND = 1.05
"""Half-extent of the box-frame cube the decoder's points are squashed into (tanh). Object points
lie in [-1, 1]; the small margin keeps the surface (+-1) reachable without saturating the tanh.
On 300-step trials here the bounded decoder reached a held-out CD-L1 of 0.16 m against 0.23 m
for a linear output."""


@dataclass(frozen=True)
class ModelShape:
    """Sizes of a TunnelVAE; stored beside the weights so that `load` rebuilds the same model."""

    num_points: int = 1024
    rfs: tuple[int, ...] = (4, 8, 16, 32, 64)
    conv: tuple[int, ...] = (64, 128, 256)
    decoder: tuple[int, ...] = (512,)
    tunnel_hidden: int = 256
    """Hidden width of every tail and head: at least this (and at least the wider of its ends; 0: the ends only)."""
    bound: float = OUTPUT_BOUND
    """The decoder's outputs are `bound * tanh(.)`: box-frame points stay within the box (0: unbounded)."""

    @property
    def latent_dims(self) -> tuple[int, ...]:
        return tuple(self.num_points // rf for rf in self.rfs)

    @property
    def feature_dim(self) -> int:
        return self.conv[-1]


class PointNetEncoder(nn.Module):
    """Shared per-point layers (a 1x1 convolution written as Linear) with batch norm, then max
    pooling: (B, N, 3) -> (B, F)."""

    def __init__(self, channels: tuple[int, ...]):
        super().__init__()
        self.linears = nn.ModuleList()
        self.norms = nn.ModuleList()
        width = 3
        for out in channels:
            self.linears.append(nn.Linear(width, out))
            self.norms.append(nn.BatchNorm1d(out))
            width = out

    def forward(self, clouds: torch.Tensor) -> torch.Tensor:
        batch, count, _ = clouds.shape
        return self.point_features(clouds.reshape(batch * count, 3)).view(batch, count, -1).amax(dim=1)

    def point_features(self, points: torch.Tensor) -> torch.Tensor:
        """The per-point layers alone: (P, 3) -> (P, F), before the pooling."""
        features = points
        for linear, norm in zip(self.linears, self.norms):
            features = torch.relu(norm(linear(features)))
        return features

    def fuse_norms(self) -> None:
        """Fold eval-mode batch norm into the linear layers (inference only; same outputs)."""
        for linear, norm in zip(self.linears, self.norms):
            scale = norm.weight / torch.sqrt(norm.running_var + norm.eps)
            with torch.no_grad():
                linear.weight.mul_(scale[:, None])
                linear.bias.copy_((linear.bias - norm.running_mean) * scale + norm.bias)
        self.norms = nn.ModuleList(nn.Identity() for _ in self.norms)


class Tail(nn.Module):
    """One tail layer: input (B, in) -> mean (B, out), log-variance (B, out)."""

    def __init__(self, width_in: int, width_out: int, *, hidden: int = 0):
        super().__init__()
        width = max(width_in, hidden)
        self.hidden = nn.Sequential(nn.Linear(width_in, width), nn.ReLU())
        self.mean = nn.Linear(width, width_out)
        self.logvar = nn.Linear(width, width_out)
        nn.init.zeros_(self.logvar.weight)
        nn.init.constant_(self.logvar.bias, INITIAL_LOGVAR)

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        hidden = self.hidden(features)
        return self.mean(hidden), self.logvar(hidden).clamp(-12.0, 8.0)


def head(width_in: int, width_out: int, *, hidden: int = 0) -> nn.Sequential:
    """One head layer: latent (B, in) -> (B, out), the input of the next head out or the decoder."""
    width = max(width_out, hidden)
    return nn.Sequential(nn.Linear(width_in, width), nn.ReLU(), nn.Linear(width, width_out))


class FCDecoder(nn.Module):
    """Fully connected base decoder: (B, F) -> (B, N, 3) box-frame points, `bound * tanh` (bound > 0)."""

    def __init__(self, feature_dim: int, hidden: tuple[int, ...], num_points: int, *, bound: float = 0.0):
        super().__init__()
        layers, width = [], feature_dim
        for out in hidden:
            layers += [nn.Linear(width, out), nn.ReLU()]
            width = out
        layers.append(nn.Linear(width, num_points * 3))
        self.layers = nn.Sequential(*layers)
        self.num_points = num_points
        self.bound = bound

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        points = self.layers(features).view(-1, self.num_points, 3)
        return self.bound * torch.tanh(points) if self.bound > 0 else points


class TunnelVAE(nn.Module):
    """Base encoder, tails, heads and base decoder; latents of `shape.latent_dims` per RF."""

    def __init__(self, shape: ModelShape = ModelShape()):
        super().__init__()
        self.shape = shape
        dims = shape.latent_dims
        widths = (shape.feature_dim, *dims)
        self.encoder = PointNetEncoder(shape.conv)
        self.tails = nn.ModuleList(Tail(widths[k], widths[k + 1], hidden=shape.tunnel_hidden) for k in range(len(dims)))
        self.heads = nn.ModuleList(head(widths[k + 1], widths[k], hidden=shape.tunnel_hidden) for k in range(len(dims)))
        self.decoder = FCDecoder(shape.feature_dim, shape.decoder, shape.num_points, bound=shape.bound)

    def tunnel_of(self, rf: int) -> int:
        """Index of the tunnel of representation factor `rf`."""
        if rf not in self.shape.rfs:
            raise ValueError(f"RF {rf} is not one of {self.shape.rfs}")
        return self.shape.rfs.index(rf)

    def tails_from(self, features: torch.Tensor, start: int, stop: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Run tails start..stop (inclusive) on `features`, the input of tail `start`; (mu, logvar)."""
        mu, logvar = self.tails[start](features)
        for k in range(start + 1, stop + 1):
            mu, logvar = self.tails[k](mu)
        return mu, logvar

    def heads_to(self, latent: torch.Tensor, start: int, stop: int) -> torch.Tensor:
        """Run heads start, start-1, ..., stop on a latent of tunnel `start`."""
        for k in range(start, stop - 1, -1):
            latent = self.heads[k](latent)
        return latent

    def encode(self, clouds: torch.Tensor, *, rf: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and log-variance (B, 1024 / rf) of clouds (B, N, 3)."""
        return self.tails_from(self.encoder(clouds), 0, self.tunnel_of(rf))

    def decode(self, latent: torch.Tensor, *, rf: int) -> torch.Tensor:
        """Box-frame clouds (B, N, 3) from latents (B, 1024 / rf)."""
        return self.decoder(self.heads_to(latent, self.tunnel_of(rf), 0))

    def forward(self, clouds: torch.Tensor, *, rf: int, sample: bool = True):
        """Reconstruction (B, N, 3), mean and log-variance of the RF's latent."""
        mu, logvar = self.encode(clouds, rf=rf)
        z = mu + torch.randn_like(mu) * (0.5 * logvar).exp() if sample else mu
        return self.decode(z, rf=rf), mu, logvar

    def stage_modules(self, tunnel: int) -> list[nn.Module]:
        """The modules trained in stage `tunnel`: base + tunnel 0 first, then one tunnel each."""
        pair = [self.tails[tunnel], self.heads[tunnel]]
        return [self.encoder, self.decoder, *pair] if tunnel == 0 else pair


def freeze(module: nn.Module) -> None:
    """No gradients, and batch norm in eval mode so its running statistics stay put."""
    for parameter in module.parameters():
        parameter.requires_grad_(False)
    module.eval()


def set_stage(model: TunnelVAE, tunnel: int) -> list[nn.Parameter]:
    """Freeze everything but stage `tunnel`'s modules; return the parameters to train."""
    freeze(model)
    trained = model.stage_modules(tunnel)
    for module in trained:
        module.train()
        for parameter in module.parameters():
            parameter.requires_grad_(True)
    return [p for module in trained for p in module.parameters()]


def grows_decoder(old: ModelShape, new: ModelShape) -> bool:
    """Whether `new` is `old` with a base decoder as wide or wider in each of its hidden layers,
    and perhaps more of them (each at least as wide as `old`'s last, which must exist): what
    `grow_decoder` takes."""
    if not old.decoder or replace(old, decoder=new.decoder) != new or len(new.decoder) < len(old.decoder):
        return False  # without a hidden layer there is no ReLU output an added layer could pass through
    carried = old.decoder[-1]
    return all(n >= o for n, o in zip(new.decoder, old.decoder)) and all(n >= carried for n in new.decoder[len(old.decoder):])


def grow_decoder(old: TunnelVAE, new_shape: ModelShape, *, seed: int = 0) -> TunnelVAE:
    """A model of `new_shape` (`grows_decoder(old.shape, new_shape)`) that computes what `old`
    computes, for a fine-tune to train further with a larger base decoder.

    Everything but the decoder is copied. In a widened hidden layer the old units keep their
    weights and ignore the new units of the layer before (zero weights); the new units start at
    random and see every unit before them. An added hidden layer passes the old last layer's units
    through unchanged (identity weights: ReLU outputs are not negative, so ReLU leaves them be), and
    its new units start at random. The output layer reads the old units as before and the new ones
    with zero weights, so that at first they change nothing, and training moves them."""
    if not grows_decoder(old.shape, new_shape):
        raise ValueError(f"a decoder of {new_shape.decoder} does not grow one of {old.shape.decoder} (the rest of the shape alike)")
    torch.manual_seed(seed)
    grown = TunnelVAE(new_shape)
    state = {name: tensor for name, tensor in old.state_dict().items() if not name.startswith("decoder.")}
    old_linears = [m for m in old.decoder.layers if isinstance(m, nn.Linear)]
    new_linears = [m for m in grown.decoder.layers if isinstance(m, nn.Linear)]
    carried = old.shape.decoder[-1]
    with torch.no_grad():
        width_in_old = old.shape.feature_dim
        for k, linear in enumerate(new_linears[:-1]):
            if k < len(old_linears) - 1:
                source = old_linears[k]
                rows, cols = source.weight.shape
                linear.weight[:rows, :] = 0.0
                linear.weight[:rows, :cols] = source.weight
                linear.bias[:rows] = source.bias
            else:
                rows = carried
                linear.weight[:rows, :] = 0.0
                linear.weight[:rows, :rows] = torch.eye(rows)
                linear.bias[:rows] = 0.0
            width_in_old = rows
        source, target = old_linears[-1], new_linears[-1]
        target.weight.zero_()
        target.weight[:, :width_in_old] = source.weight
        target.bias.copy_(source.bias)
    state.update({f"decoder.{name}": tensor for name, tensor in grown.decoder.state_dict().items()})
    grown.load_state_dict(state)
    return grown
