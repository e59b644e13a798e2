"""The per-link collision-depth network: Linear(1854 -> 256, no bias) -> LayerNorm -> GELU -> head.

The paper's head is a KAN with widths [256, 128, 64, 8]; `head="mlp"` swaps in an MLP of the
same widths. `KANLinear` follows the efficient-kan formulation: out = SiLU(x) @ W_base +
B(x) @ (W_spline * scale), with B the B-spline bases of order k on a uniform grid over
`grid_range`, extended by k knots on each side.

A KAN layer is one matmul of [SiLU(x), B(x)] with the fused base and spline weights; the
bases come in closed form on the uniform grid, where only k + 1 are non-zero (the tests check
them, and their gradients, against the Cox-de Boor recursion). FastNet fuses the weights once.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import torch
import torch.nn.functional as F
from torch import nn

from armfilter.errors import ArmfilterError

HEADS = ("kan", "mlp")


@dataclass(frozen=True)
class NetConfig:
    """The network's shape. input_dim and the last width are a feature layout's (1854 inputs
    and 8 bodies: the Panda's and the xArm7's); `for_layout` sets them for another robot's
    (train does, from its dataset)."""

    input_dim: int = 1854
    projection: int = 256
    widths: tuple[int, ...] = (256, 128, 64, 8)
    head: str = "mlp"
    """"mlp" (what the shipped models use: 4.5x faster to train) or "kan" (the paper's)."""
    grid_size: int = 4
    spline_order: int = 2

    def __post_init__(self):
        if self.head not in HEADS:
            raise ArmfilterError(f"head must be one of {HEADS}, got {self.head!r}")
        if self.widths[0] != self.projection:
            raise ArmfilterError(f"the head's first width {self.widths[0]} must equal the projection {self.projection}")

    def for_layout(self, layout) -> NetConfig:
        """This config with the inputs and outputs of `layout` (a FeatureLayout)."""
        return replace(self, input_dim=layout.dim, widths=(*self.widths[:-1], len(layout.bodies)))

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict) -> NetConfig:
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})


class KANLinear(nn.Module):
    def __init__(self, in_features: int, out_features: int, grid_size: int = 4, spline_order: int = 2,
                 grid_range: tuple[float, float] = (-1.0, 1.0)):
        super().__init__()
        self.in_features, self.out_features = in_features, out_features
        self.grid_size, self.spline_order = grid_size, spline_order
        h = (grid_range[1] - grid_range[0]) / grid_size
        knots = torch.arange(-spline_order, grid_size + spline_order + 1, dtype=torch.float32) * h + grid_range[0]
        self.register_buffer("knots", knots)
        self.step, self.start = h, grid_range[0] - spline_order * h
        n_basis = grid_size + spline_order
        self.base_weight = nn.Parameter(torch.empty(out_features, in_features))
        self.spline_weight = nn.Parameter(torch.randn(out_features, in_features, n_basis) * (0.1 / n_basis))
        self.spline_scale = nn.Parameter(torch.empty(out_features, in_features))
        nn.init.kaiming_uniform_(self.base_weight, a=5**0.5)
        nn.init.kaiming_uniform_(self.spline_scale, a=5**0.5)

    def bases(self, x: torch.Tensor) -> torch.Tensor:
        """(B, in) -> (B, in, grid_size + order) B-spline bases. On a uniform grid only k + 1 are
        non-zero at any x, in closed form in x's offset t within its knot interval (a local de
        Boor recursion), and scattered into place: several times cheaper to run and to
        differentiate than the Cox-de Boor recursion over all knots, and equal to it."""
        k, n_basis = self.spline_order, self.grid_size + self.spline_order
        u = (x - self.start) / self.step
        interval = torch.floor(u)
        t = u - interval
        values = [torch.ones_like(t)]  # values[m]: the basis (interval - k + m), m = 0..k
        for p in range(1, k + 1):
            nxt = []
            for m in range(p + 1):
                left = (t + p - m) * values[m - 1] if m >= 1 else 0.0
                right = (m + 1 - t) * values[m] if m < p else 0.0
                nxt.append((left + right) / p)
            values = nxt
        index = interval.long().unsqueeze(-1) - k + torch.arange(k + 1, device=x.device)
        inside = (index >= 0) & (index < n_basis)  # bases beyond the grid's ends add zero at an end
        dense = torch.zeros(*x.shape, n_basis, dtype=x.dtype, device=x.device)
        return dense.scatter_add(-1, index.clamp(0, n_basis - 1), torch.stack(values, dim=-1) * inside)

    def scaled_spline_weight(self) -> torch.Tensor:
        return self.spline_weight * self.spline_scale.unsqueeze(-1)

    def fused_weight(self) -> torch.Tensor:
        """(in * (1 + grid + order), out): the base and spline weights for one matmul."""
        spline = self.scaled_spline_weight().permute(1, 2, 0).reshape(-1, self.out_features)
        return torch.cat([self.base_weight.t(), spline], dim=0).contiguous()

    def forward(self, x: torch.Tensor, weight: torch.Tensor | None = None) -> torch.Tensor:
        """SiLU(x) @ W_base + B(x) @ W_spline as one matmul; `weight`: fused_weight() computed
        once (inference), else from the parameters (training)."""
        features = torch.cat([F.silu(x), self.bases(x).reshape(x.shape[0], -1)], dim=1)
        return features @ (self.fused_weight() if weight is None else weight)


class CollisionDepthNet(nn.Module):
    def __init__(self, config: NetConfig = NetConfig()):
        super().__init__()
        self.config = config
        self.project = nn.Linear(config.input_dim, config.projection, bias=False)
        self.norm = nn.LayerNorm(config.projection)
        pairs = list(zip(config.widths[:-1], config.widths[1:]))
        if config.head == "kan":
            self.head = nn.ModuleList(KANLinear(a, b, config.grid_size, config.spline_order) for a, b in pairs)
        else:
            self.head = nn.ModuleList(nn.Linear(a, b) for a, b in pairs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = F.gelu(self.norm(self.project(x)))
        for i, layer in enumerate(self.head):
            h = layer(h)
            if self.config.head == "mlp" and i < len(self.head) - 1:
                h = F.gelu(h)
        return h


class FastNet:
    """Inference for a trained CollisionDepthNet: fused KAN matmuls, optional bfloat16 matmuls.

    float32 equals the training path to about 1e-6; bfloat16 trades precision for speed on CPUs
    with bf16 matrix units (evaluate it on test data before relying on it).
    """

    def __init__(self, net: CollisionDepthNet, dtype: torch.dtype = torch.float32):
        if dtype not in (torch.float32, torch.bfloat16):
            raise ArmfilterError(f"dtype must be float32 or bfloat16, got {dtype}")
        self.net, self.dtype = net.eval(), dtype
        with torch.no_grad():
            self.weights = [layer.fused_weight() if isinstance(layer, KANLinear) else None for layer in net.head]

    @torch.inference_mode()
    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        net = self.net
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.dtype == torch.bfloat16):
            return self.head(F.gelu(net.norm(net.project(x))))

    @torch.inference_mode()
    def head(self, h: torch.Tensor) -> torch.Tensor:
        """The head on the projection's output h = GELU(LayerNorm(W x)) (N, projection)."""
        layers = self.net.head
        for i, (layer, weight) in enumerate(zip(layers, self.weights)):
            if weight is not None:
                h = layer(h.float(), weight)
            else:
                h = layer(h)
                if i < len(layers) - 1:
                    h = F.gelu(h)
        return h.float()
