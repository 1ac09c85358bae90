"""Multi-resolution hash-grid encoding (Instant-NGP) with a hand-written trilinear lookup.

Convention: input positions are `(N, 3)` in the unit cube [0, 1]^3 (values outside are clamped);
the output is `(N, num_levels * features_per_level)`, level-major. Level l has resolution
`floor(base * growth**l)` cells per axis; a level whose (res + 1)^3 vertices fit in the table is
indexed densely (one entry per vertex), a finer one through the spatial hash of Teschner et al.
(primes 1, 2654435761, 805459861) masked to the power-of-two table size.

The lookup is plain tensor indexing (measured 4x faster than `grid_sample` on the CPU) and
compiles well with `torch.compile`; see `maybe_compile` for the guarded use.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

_PRIMES = (1, 2654435761, 805459861)


class HashGridEncoding(torch.nn.Module):
    """positions (N, 3) in [0, 1] -> features (N, num_levels * features_per_level)."""

    def __init__(self, num_levels: int = 12, features_per_level: int = 2, log2_table_size: int = 17,
                 base_resolution: int = 16, max_resolution: int = 512, init_scale: float = 1e-4,
                 compile: bool = False):
        super().__init__()
        if num_levels < 1 or features_per_level < 1:
            raise ValueError("a hash grid needs at least one level and one feature per level")
        self.num_levels = num_levels
        self.features_per_level = features_per_level
        self.output_dim = num_levels * features_per_level
        table_size = 2 ** log2_table_size
        growth = math.exp((math.log(max_resolution) - math.log(base_resolution)) / max(num_levels - 1, 1))
        resolutions, sizes, dense = [], [], []
        for level in range(num_levels):
            resolution = int(math.floor(base_resolution * growth ** level))
            vertices = (resolution + 1) ** 3
            resolutions.append(resolution)
            dense.append(vertices <= table_size)
            sizes.append(min(vertices, table_size))
        offsets = [0]
        for size in sizes[:-1]:
            offsets.append(offsets[-1] + size)
        # One flat table for all levels, so the whole lookup is a single gather.
        self.table = torch.nn.Parameter(
            (torch.rand(sum(sizes), features_per_level) * 2 - 1) * init_scale)
        self.register_buffer("resolutions", torch.tensor(resolutions, dtype=torch.float32), persistent=False)
        self.register_buffer("level_sizes", torch.tensor(sizes, dtype=torch.int64), persistent=False)
        self.register_buffer("level_offsets", torch.tensor(offsets, dtype=torch.int64), persistent=False)
        self.register_buffer("level_dense", torch.tensor(dense), persistent=False)
        corners = torch.tensor([[(c >> 0) & 1, (c >> 1) & 1, (c >> 2) & 1] for c in range(8)])
        self.register_buffer("corner_offsets", corners, persistent=False)  # (8, 3) in {0, 1}

        self._lookup = CompiledOrEager(hash_grid_lookup, enabled=compile)

    def forward(self, positions: torch.Tensor) -> torch.Tensor:
        return self._lookup(positions, self.table, self.resolutions, self.level_sizes,
                                self.level_offsets, self.level_dense, self.corner_offsets)


def hash_grid_lookup(positions: torch.Tensor, table: torch.Tensor, resolutions: torch.Tensor,
                     level_sizes: torch.Tensor, level_offsets: torch.Tensor, level_dense: torch.Tensor,
                     corner_offsets: torch.Tensor) -> torch.Tensor:
    """Trilinear interpolation of every level's table; a pure function so it can be compiled.

    positions (N, 3) in [0, 1]; table (T_total, F); per-level tensors (L,); corner_offsets (8, 3)
    (kept in the signature; the corners are built per axis). Returns (N, L * F).
    """
    count, levels = positions.shape[0], resolutions.shape[0]
    res = resolutions.view(1, -1, 1)                                   # (1, L, 1)
    scaled = positions.clamp(0.0, 1.0).unsqueeze(1) * res              # (N, L, 3)
    cell = torch.floor(scaled).clamp(max=res - 1)                      # x = 1 stays in the last cell
    frac = scaled - cell                                               # (N, L, 3) in [0, 1]
    # Per axis the two vertex coordinates (N, L, 2); the 8 corners are their broadcast
    # (z, y, x) -> corner c = x + 2y + 4z. int32 and per-axis terms: the (N, L, 8, 3) int64
    # tensor of a direct version made the lookup memory bound (measured 1.7x slower).
    x, y, z = torch.stack([cell, cell + 1], dim=-1).to(torch.int32).unbind(2)
    # Levels are dense first, then hashed (resolution grows): each kind is indexed only its way.
    dense_levels = int(level_dense.sum())
    side = (resolutions[:dense_levels].to(torch.int32) + 1).view(1, -1, 1)  # vertices per axis
    xd, yd, zd = x[:, :dense_levels], y[:, :dense_levels], z[:, :dense_levels]
    dense = xd[..., None, None, :] + (yd * side)[..., None, :, None] + (zd * side * side)[..., :, None, None]
    # The hash keeps the low log2(size) bits; primes reduced modulo the (power-of-two) size give
    # the same bits without int32 overflow.
    size = table_size_of(level_sizes)
    p0, p1, p2 = (prime % size for prime in _PRIMES)
    xh, yh, zh = x[:, dense_levels:] * p0, y[:, dense_levels:] * p1, z[:, dense_levels:] * p2
    hashed = (xh[..., None, None, :] ^ yh[..., None, :, None] ^ zh[..., :, None, None]) & (size - 1)
    index = torch.cat([dense, hashed], dim=1) + level_offsets.view(1, -1, 1, 1, 1).to(torch.int32)
    axis = torch.stack([1.0 - frac, frac], dim=-1)                     # (N, L, 3, 2)
    weights = axis[:, :, 2, :, None, None] * axis[:, :, 1, None, :, None] * axis[:, :, 0, None, None, :]
    features = _WeightedGather.apply(table, index.reshape(count * levels, 8).long(),
                                     weights.reshape(count * levels, 8))  # (N * L, F)
    return features.reshape(count, levels * table.shape[1])


def table_size_of(level_sizes: torch.Tensor) -> int:
    """The hashed levels' table size: the largest level size (a power of two)."""
    return int(level_sizes.max())


class _WeightedGather(torch.autograd.Function):
    """table (T, F), index (B, 8), weights (B, 8) -> (B, F) = sum_c weights[:, c] table[index[:, c]].

    The gradient flows to the table only (positions are not optimised). Forward by embedding_bag,
    backward by one index_add: autograd's own backward of table[index] (a sorting scatter) was
    measured 2x slower on the CPU."""

    @staticmethod
    def forward(ctx, table, index, weights):
        ctx.save_for_backward(index, weights)
        ctx.rows = table.shape[0]
        return torch.nn.functional.embedding_bag(index, table, per_sample_weights=weights, mode="sum")

    @staticmethod
    def backward(ctx, grad_output):
        index, weights = ctx.saved_tensors
        contributions = (grad_output.unsqueeze(1) * weights.unsqueeze(-1)).reshape(-1, grad_output.shape[-1])
        grad_table = grad_output.new_zeros(ctx.rows, grad_output.shape[-1])
        grad_table.index_add_(0, index.reshape(-1), contributions)
        return grad_table, None, None


class CompiledOrEager:
    """Calls `torch.compile(function)` and falls back to `function` for good if the first call
    (where compilation happens) raises; a field stays usable where no C++ compiler exists.

    Only calls with gradients (training) are compiled: no-grad calls (whole-image renders, grid
    updates) would need a second compilation, and on this CPU a compiled no-grad render was
    measured far slower than eager (209 s against about 8 s for a 192x144 view)."""

    def __init__(self, function: Callable, enabled: bool):
        self.function = function
        self.compiled: Callable | None = None
        self.state = "pending" if enabled else "eager"
        self.error: str | None = None

    def __call__(self, *args, **kwargs):
        if not torch.is_grad_enabled():
            return self.function(*args, **kwargs)
        if self.state == "pending":
            try:
                self.compiled = torch.compile(self.function, dynamic=True)
                result = self.compiled(*args, **kwargs)
                self.state = "compiled"
                return result
            except Exception as error:  # compilation failures come in many types
                self.error = f"{type(error).__name__}: {error}"
                self.state = "eager"
        if self.state == "compiled":
            return self.compiled(*args, **kwargs)
        return self.function(*args, **kwargs)
