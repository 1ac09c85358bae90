"""Ray marching through the scene box with an occupancy grid that skips empty space.

Convention: the box is axis-aligned, `aabb_min, aabb_max (3,)` in world units; the grid divides it
into `resolution^3` cells indexed `[ix, iy, iz]`. Samples lie at a fixed step along every ray
(midpoints `t_near + (k + u) * step`), so skipping a cell only removes samples and never moves the
others: the image with skipping equals the image without it wherever the skipped density is ~0.

A cell is kept occupied (conservatively) if the density seen there, held as a decaying running
maximum over random points per update, could give a sample an alpha above `alpha_threshold`; the
occupied set is then dilated by `dilation` cells, as thin surfaces can fall between sample points.
A grid seeded from surface points only ever prunes inside the seeded cells (`candidates`). The
field drops samples below a render alpha cut-off above the grid's threshold, so a skipped cell
(whose samples all lie below the cut-off) leaves the image unchanged.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import torch
import torch.nn.functional as F


def ray_box_intersection(origins: torch.Tensor, directions: torch.Tensor, aabb_min: torch.Tensor,
                         aabb_max: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """origins, directions (R, 3) -> t_near, t_far (R,) of the slab test; t_far <= t_near is a miss."""
    # Replace zero components so 1/d is a large finite number rather than inf (no nan from 0*inf).
    safe = torch.where(directions.abs() < 1e-12, torch.full_like(directions, 1e-12), directions)
    inverse = 1.0 / safe
    t0 = (aabb_min - origins) * inverse
    t1 = (aabb_max - origins) * inverse
    t_near = torch.minimum(t0, t1).amax(dim=-1)
    t_far = torch.maximum(t0, t1).amin(dim=-1)
    return t_near, t_far


@dataclasses.dataclass
class RaySamples:
    """Samples of R rays on a fixed step; (R, S) arrays, `mask` marks samples to evaluate."""

    t_mid: torch.Tensor       # (R, S) distance of each sample along its ray
    deltas: torch.Tensor      # (R, S) interval length (the step; 0 where masked out)
    mask: torch.Tensor        # (R, S) bool: inside the box and in an occupied cell

    def positions(self, origins: torch.Tensor, directions: torch.Tensor) -> torch.Tensor:
        """(M, 3) world positions of the masked samples, in ray-major order."""
        ray, sample = self.mask.nonzero(as_tuple=True)
        return origins[ray] + directions[ray] * self.t_mid[ray, sample].unsqueeze(-1)


class OccupancyGrid(torch.nn.Module):
    """A boolean grid over the box; `density` and `occupied` are buffers (saved in state_dict)."""

    def __init__(self, aabb_min: torch.Tensor, aabb_max: torch.Tensor, resolution: int = 64,
                 alpha_threshold: float = 1e-3, decay: float = 0.95, dilation: int = 1):
        super().__init__()
        self.resolution = resolution
        self.alpha_threshold = alpha_threshold
        self.decay = decay
        self.dilation = dilation
        self.register_buffer("aabb_min", aabb_min.to(torch.float32).clone())
        self.register_buffer("aabb_max", aabb_max.to(torch.float32).clone())
        # Running maximum density per cell; starts "unknown" (inf), i.e. every cell occupied.
        self.register_buffer("density", torch.full((resolution,) * 3, float("inf")))
        self.register_buffer("occupied", torch.ones((resolution,) * 3, dtype=torch.bool))
        # Cells that may ever be occupied: all, or the (dilated) cells of SceneInit's surface
        # points. Updates only prune inside it: an unseen cell keeps its fresh density (never
        # sampled, never trained), which would otherwise mark free space occupied.
        self.register_buffer("candidates", torch.ones((resolution,) * 3, dtype=torch.bool))

    def cell_indices(self, positions: torch.Tensor) -> torch.Tensor:
        """positions (N, 3) -> (N, 3) integer cell indices, clamped into the grid."""
        unit = (positions - self.aabb_min) / (self.aabb_max - self.aabb_min)
        return (unit * self.resolution).long().clamp(0, self.resolution - 1)

    def is_occupied(self, positions: torch.Tensor) -> torch.Tensor:
        """positions (N, 3) -> (N,) bool."""
        index = self.cell_indices(positions)
        return self.occupied[index[:, 0], index[:, 1], index[:, 2]]

    def mark_points(self, points: torch.Tensor, dilation: int) -> None:
        """Start from surface points (N, 3): only cells holding a point (dilated) are occupied.
        Their running density is set to +inf so they stay occupied until measured."""
        index = self.cell_indices(points)
        seeded = torch.zeros_like(self.occupied)
        seeded[index[:, 0], index[:, 1], index[:, 2]] = True
        seeded = _dilate(seeded, dilation)
        self.density.copy_(torch.where(seeded, float("inf"), 0.0))
        self.occupied.copy_(seeded)
        self.candidates.copy_(seeded)

    @torch.no_grad()
    def update(self, density_fn: Callable[[torch.Tensor], torch.Tensor], step_size: float,
               generator: torch.Generator | None = None, probe_fraction: float = 1.0,
               chunk: int = 65536, points_per_cell: int = 1) -> None:
        """Measure `density_fn (N, 3) -> (N,)` at `points_per_cell` random points in every occupied cell and in a
        random `probe_fraction` of the others, then refresh the occupied set. Unprobed cells keep
        their value (they are empty, and are re-probed within about 1 / probe_fraction updates)."""
        # the generator is a CPU one: draw there, then follow the grid's device
        probe = torch.rand(self.occupied.shape, generator=generator).to(self.occupied.device) < probe_fraction
        probe = (probe & self.candidates) | self.occupied
        cells = probe.nonzero()                                                    # (M, 3)
        # Several random points per cell: the cell's maximum is what matters, and one point
        # underestimates it (measured: pruned cells then moved a pixel's opacity by 1.5e-3).
        cells_rep = cells.repeat(points_per_cell, 1)                              # (P*M, 3)
        jitter = torch.rand(cells_rep.shape, generator=generator).to(cells_rep.device)
        positions = self.aabb_min + (cells_rep + jitter) / self.resolution * (self.aabb_max - self.aabb_min)
        measured = torch.cat([density_fn(positions[i:i + chunk]) for i in range(0, len(positions), chunk)])
        measured = measured.reshape(points_per_cell, -1).amax(dim=0)              # (M,)
        density = torch.where(torch.isinf(self.density), torch.zeros_like(self.density), self.density)
        index = (cells[:, 0], cells[:, 1], cells[:, 2])
        density[index] = torch.maximum(density[index] * self.decay, measured.to(density.dtype))
        self.density.copy_(density)
        # The density at which one sample's alpha reaches the threshold.
        threshold = -math.log(1.0 - self.alpha_threshold) / step_size
        occupied = _dilate(self.density > threshold, self.dilation) & self.candidates
        # A field that is transparent everywhere would get no samples, hence no gradient, and
        # could never recover: keep the previous cells then.
        if bool(occupied.any()):
            self.occupied.copy_(occupied)

    def fill(self) -> None:
        """Mark every cell occupied (rendering then evaluates every sample in the box)."""
        self.density.fill_(float("inf"))
        self.occupied.fill_(True)
        self.candidates.fill_(True)

    @property
    def occupied_fraction(self) -> float:
        return float(self.occupied.float().mean())


def _dilate(mask: torch.Tensor, cells: int) -> torch.Tensor:
    """(G, G, G) bool -> bool grown by `cells` in every direction (a max filter)."""
    if cells <= 0:
        return mask
    size = 2 * cells + 1
    grown = F.max_pool3d(mask[None, None].float(), size, stride=1, padding=cells)
    return grown[0, 0] > 0


def march_rays(origins: torch.Tensor, directions: torch.Tensor, grid: OccupancyGrid | None,
               aabb_min: torch.Tensor, aabb_max: torch.Tensor, step_size: float, near: float,
               offset: torch.Tensor | float = 0.5) -> RaySamples:
    """Fixed-step samples of rays (R, 3) inside the box, skipping unoccupied cells.

    `offset` (R,) or scalar in [0, 1) shifts the samples within a step (jitter in training, 0.5 at
    test). A ray that misses the box, or lies wholly in empty cells, gets no sample.
    """
    t_near, t_far = ray_box_intersection(origins, directions, aabb_min, aabb_max)
    t_near = t_near.clamp(min=near)
    max_steps = max(1, int(math.ceil(float((aabb_max - aabb_min).norm()) / step_size)))
    steps = torch.arange(max_steps, dtype=torch.float32, device=origins.device)
    offset = torch.as_tensor(offset, dtype=torch.float32, device=origins.device).reshape(-1, 1)
    t_mid = t_near.unsqueeze(-1) + (steps.unsqueeze(0) + offset) * step_size     # (R, S)
    mask = t_mid < t_far.unsqueeze(-1)
    # Drop trailing columns where no ray has a sample (most rays are shorter than the diagonal).
    used = int(mask.any(dim=0).nonzero().max()) + 1 if bool(mask.any()) else 1
    t_mid, mask = t_mid[:, :used], mask[:, :used]
    if grid is not None:
        points = origins.unsqueeze(1) + directions.unsqueeze(1) * t_mid.unsqueeze(-1)   # (R, S, 3)
        mask = mask & grid.is_occupied(points.reshape(-1, 3)).reshape(mask.shape)
    deltas = torch.where(mask, torch.full_like(t_mid, step_size), torch.zeros_like(t_mid))
    return RaySamples(t_mid=t_mid, deltas=deltas, mask=mask)
