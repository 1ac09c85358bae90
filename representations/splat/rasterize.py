"""`rasterize`: one camera, N Gaussians -> colour channels, alpha and depth in one pass.

A stateless function in the style of `gsplat.rasterization`: activated inputs, quaternions wxyz,
world-to-camera `viewmat (4, 4)` (OpenCV convention), intrinsics `K (3, 3)` with pixel centres at
+0.5. `colors (N, C)` may carry any channel count (RGB + D features = 35 by default). The torch
path (`projection.py` + `composite.py`) runs on any device; with CUDA tensors and gsplat
importable, `backend="auto"` (or "gsplat") calls `gsplat.rasterization` with the same constants.
"""

from __future__ import annotations

import torch

from representations.settings import choices
from representations.splat.composite import composite, pixel_box, visibility
from representations.splat.config import SplatConfig
from representations.splat.projection import EPS2D, NEAR_PLANE, project_gaussians

BACKENDS = choices(SplatConfig, "backend")


def _check_inputs(means, quats, scales, opacities, colors, viewmat, K, width, height) -> None:
    n = means.shape[0] if means.ndim == 2 else -1
    expected = {"means": (means, (n, 3)), "quats": (quats, (n, 4)), "scales": (scales, (n, 3)),
                "opacities": (opacities, (n,)), "viewmat": (viewmat, (4, 4)), "K": (K, (3, 3))}
    for name, (tensor, shape) in expected.items():
        if tuple(tensor.shape) != shape:
            raise ValueError(f"rasterize: {name} must have shape {shape} (N = {n}), got {tuple(tensor.shape)}")
    if colors.ndim != 2 or colors.shape[0] != n:
        raise ValueError(f"rasterize: colors must have shape (N={n}, C), got {tuple(colors.shape)}")
    if int(width) <= 0 or int(height) <= 0:
        raise ValueError(f"rasterize: image size must be positive, got {width}x{height}")
    for name, tensor in (("means", means), ("quats", quats), ("scales", scales),
                         ("opacities", opacities), ("colors", colors), ("viewmat", viewmat), ("K", K)):
        # A finite sum means every entry is finite (NaN and inf propagate; inf - inf is NaN); only a sum
        # that is not finite (or overflowed) needs the element test. One pass, no (N, C) mask per step.
        if not torch.isfinite(tensor.detach().sum()) and not torch.isfinite(tensor).all():
            raise ValueError(f"rasterize: {name} contains NaN or infinite values")
    if (scales < 0).any() or (opacities < 0).any() or (opacities > 1).any():
        raise ValueError("rasterize: scales must be >= 0 and opacities in [0, 1] (activated values)")


def uses_gsplat(backend: str, device: torch.device) -> bool:
    if backend not in BACKENDS:
        raise ValueError(f"rasterize: backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "torch" or device.type != "cuda":
        if backend == "gsplat":
            raise ValueError("rasterize: the gsplat backend needs CUDA tensors")
        return False
    try:
        import gsplat  # noqa: F401  (optional `gpu` extra; imported only here)
    except ImportError:
        if backend == "gsplat":
            raise ImportError("the gsplat backend needs gsplat: pip install 'openhype[gpu]'") from None
        return False
    return True


def rasterize(means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor, opacities: torch.Tensor,
              colors: torch.Tensor, viewmat: torch.Tensor, K: torch.Tensor, width: int, height: int,
              *, backend: str = "auto", geometry_channels: int | None = None, rows: tuple[int, int] | None = None,
              visibility: bool = False, projected: dict[str, torch.Tensor] | None = None
              ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict]:
    """Render one image.

    means (N, 3), quats (N, 4), scales (N, 3), opacities (N,), colors (N, C), viewmat (4, 4),
    K (3, 3) -> image (H, W, C), alpha (H, W), depth (H, W) (accumulated camera z, i.e. the
    alpha-weighted sum; divide by alpha for the expected depth), meta with means2d (N, 2) (keep its
    gradient for densification), radii (N, 2), depths (N,), width, height. With `geometry_channels`
    = G, only the first G colour channels (and depth) move the geometry; the others (features) are
    composited with the geometry detached, as the paper's language field detaches positions. With `rows` =
    (start, stop) only those rows of the image are composited (H = stop - start; the torch path): exactly those
    rows of the whole image, for a bounded pair list (`row_bands`), from the band's M Gaussians only (meta's projection
    is theirs, "kept" (M,) their indices: `band_projection`). With `visibility` (the torch path), meta
    also holds "visibility" (N,): `rasterize_visibility` of the same pass. `projected` (the torch path): the whole
    image's `project_gaussians` of these means, quats and scales, taken instead of projecting them again (the bands
    of one view share one projection; a detached one moves no geometry).
    """
    _check_inputs(means, quats, scales, opacities, colors, viewmat, K, width, height)
    width, height = int(width), int(height)
    if geometry_channels is not None and not 0 <= geometry_channels <= colors.shape[1]:
        raise ValueError(f"rasterize: geometry_channels must be in 0..{colors.shape[1]}, got {geometry_channels}")
    if uses_gsplat(backend, means.device) and rows is None and not visibility and projected is None:
        return _rasterize_gsplat(means, quats, scales, opacities, colors, viewmat, K, width, height,
                                 geometry_channels)
    if projected is None:
        projected = project_gaussians(means, quats, scales, viewmat, K, width, height)
    kept = None
    if rows is not None:  # only the band's Gaussians are composited: its work and memory are the band's
        (projected, kept), height = band_projection(projected, rows, height), rows[1] - rows[0]
        opacities, colors = opacities.index_select(0, kept), colors.index_select(0, kept)
    image, alpha, depth, stats = _composite_projected(projected["means2d"], projected["conics"], projected["depths"],
                                                      opacities, colors, projected["radii"], width, height,
                                                      geometry_channels, visibility)
    if kept is not None and visibility:
        stats["visibility"] = _spread(stats["visibility"], kept, means.shape[0])
    meta = {**projected, **stats, "width": width, "height": height, **({} if kept is None else {"kept": kept})}
    return image, alpha, depth, meta


def _spread(values: torch.Tensor, kept: torch.Tensor, count: int) -> torch.Tensor:
    """(M,) values of the band's Gaussians -> (count,), zero for the others."""
    return torch.zeros(count, dtype=values.dtype, device=values.device).index_copy_(0, kept, values)


def _composite_projected(means2d, conics, depths, opacities, colors, radii, width, height, geometry_channels=None,
                         visibility=False):
    """The compositing half of `rasterize` (the torch path), from one projection's tensors: image (H, W, C),
    alpha (H, W), depth (H, W) and the pair statistics."""
    channels = torch.cat([colors, depths[:, None].to(colors.dtype)], dim=-1)
    moving = None
    if geometry_channels is not None:  # the first G colours and the depth channel (last)
        moving = torch.cat([torch.arange(geometry_channels, device=colors.device),
                            torch.tensor([channels.shape[1] - 1], device=colors.device)])
    image, alpha, stats = composite(means2d, conics, opacities, channels, depths, radii, width, height, moving,
                                    visibility)
    return image[..., :-1], alpha, image[..., -1], stats


class _Bands(torch.autograd.Function):
    """The whole image composited band by band with gradients, each band's pair list held only while that band is
    composited: the forward keeps no band's pairs, the backward composites each band again (the same pairs: the
    same projection and rows) and takes its gradient before the next. Inputs are one projection's tensors (its
    graph outside, run once) and the opacities and colours; outputs image (H, W, C), alpha (H, W), depth (H, W)."""

    @staticmethod
    def forward(ctx, bands, width, height, geometry_channels, means2d, conics, depths, opacities, colors, radii):
        ctx.bands, ctx.size, ctx.geometry_channels = bands, (width, height), geometry_channels
        ctx.save_for_backward(means2d, conics, depths, opacities, colors, radii)
        pieces = [_Bands._band(bands_rows, width, height, geometry_channels, means2d, conics, depths, opacities,
                               colors, radii) for bands_rows in bands]
        return tuple(torch.cat([piece[k] for piece in pieces]) for k in range(3))

    @staticmethod
    def _band(rows, width, height, geometry_channels, means2d, conics, depths, opacities, colors, radii):
        band, kept = band_projection({"means2d": means2d, "conics": conics, "depths": depths, "radii": radii}, rows,
                                     height)
        return _composite_projected(band["means2d"], band["conics"], band["depths"], opacities.index_select(0, kept),
                                    colors.index_select(0, kept), band["radii"], width, rows[1] - rows[0],
                                    geometry_channels)[:3]

    @staticmethod
    def backward(ctx, grad_image, grad_alpha, grad_depth):
        saved = ctx.saved_tensors
        inputs = [tensor.detach().requires_grad_(needs) for tensor, needs in zip(saved[:5], ctx.needs_input_grad[4:9])]
        grads = [torch.zeros_like(tensor) if tensor.requires_grad else None for tensor in inputs]
        width, height = ctx.size
        for rows in ctx.bands:
            with torch.enable_grad():
                outputs = _Bands._band(rows, width, height, ctx.geometry_channels, *inputs, saved[5])
            wanted = [tensor for tensor in inputs if tensor.requires_grad]
            upstream = [grad[rows[0]:rows[1]] for grad in (grad_image, grad_alpha, grad_depth)]
            for total, part in zip([g for g in grads if g is not None],
                                   torch.autograd.grad(outputs, wanted, upstream, allow_unused=True)):
                if part is not None:
                    total += part
            del outputs
        return (None, None, None, None, *grads, None)


def rasterize_bands(means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor, opacities: torch.Tensor,
                    colors: torch.Tensor, viewmat: torch.Tensor, K: torch.Tensor, width: int, height: int,
                    bands: list[tuple[int, int]], projected: dict[str, torch.Tensor],
                    geometry_channels: int | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict]:
    """`rasterize` of the whole image (the torch path) for training: the same image, alpha, depth and gradients,
    composited in `bands` (`row_bands`) from `projected`, the whole image's `project_gaussians` of these means,
    quats and scales *with* its graph (run once; its means2d's gradient, for densification, is the whole image's).
    Only one band's pair list is held at a time, in the forward and the backward, for one more compositing pass
    (each band is composited again in the backward)."""
    _check_inputs(means, quats, scales, opacities, colors, viewmat, K, width, height)
    width, height = int(width), int(height)
    if geometry_channels is not None and not 0 <= geometry_channels <= colors.shape[1]:
        raise ValueError(f"rasterize: geometry_channels must be in 0..{colors.shape[1]}, got {geometry_channels}")
    image, alpha, depth = _Bands.apply([tuple(rows) for rows in bands], width, height, geometry_channels,
                                       projected["means2d"], projected["conics"], projected["depths"], opacities,
                                       colors, projected["radii"])
    return image, alpha, depth, {**projected, "width": width, "height": height, "bands": len(bands)}


def band_projection(projected: dict[str, torch.Tensor], rows: tuple[int, int], height: int
                    ) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    """The projection of the whole image (its frustum clamp, boxes and culling) seen from rows start..stop-1:
    the M Gaussians whose box meets those rows, `kept` (M,) their indices among the N (in order, so the depth
    order and the pairs are those of the whole image), with their means shifted up by `start`. Returns the band's
    projection (every tensor (M, ...)) and `kept`."""
    start, stop = int(rows[0]), int(rows[1])
    if not 0 <= start < stop <= height:
        raise ValueError(f"rasterize: rows must satisfy 0 <= start < stop <= {height}, got {rows}")
    means2d, radii = projected["means2d"], projected["radii"]
    y, ry = means2d[:, 1].detach(), radii[:, 1].to(means2d.dtype)
    meets = (radii > 0).all(-1) & (y + ry > start) & (y - ry < stop)
    kept = torch.nonzero(meets)[:, 0]
    band = {key: value.index_select(0, kept) for key, value in projected.items()}
    band["means2d"] = band["means2d"] - torch.tensor([0.0, float(start)], dtype=means2d.dtype, device=means2d.device)
    return band, kept


# Candidate (pixel, Gaussian) pairs one band of rows may hold (`row_bands`): the torch compositor (the CPU's, and the
# visibility's on any device) holds its image's whole pair list (with the backward's columns), tens of bytes a pair;
# 3M Gaussians at 960 x 720 hold far more than 24 GB of them in one image. A band composites only its own Gaussians,
# so smaller bands cost little: one lift view of a 3M-Gaussian splat at 960 x 720 peaked 3.6 GiB above the
# process at 2^26 (6 bands), 1.8 at 2^24 (21), 0.9 at 2^23, no slower (docs/results/hundreds-of-views.md); the
# demo's largest image (4.8M candidates) stays one band.
MAX_BAND_PAIRS = 1 << 24


def row_bands(projected: dict[str, torch.Tensor], width: int, height: int, max_pairs: int | None = None
              ) -> list[tuple[int, int]]:
    """Row ranges [start, stop) covering one image, chosen from its projection (`project_gaussians` of the whole
    image, the one its bands then composite from: `rasterize(rows=..., projected=...)`), each with at most
    `max_pairs` candidate pairs (the pixels of the projected boxes that fall in its rows; one row at least), in
    order: an image composited band by band holds one band's pairs at a time. `max_pairs` None: `MAX_BAND_PAIRS`."""
    width, height = int(width), int(height)
    max_pairs = MAX_BAND_PAIRS if max_pairs is None else max_pairs
    visible = (projected["radii"] > 0).all(-1)
    x0, x1, y0, y1 = pixel_box(projected["means2d"].detach()[visible], projected["radii"][visible], width, height)
    first, last = y0.long(), y1.long() + 1  # last: one past the box's last row
    across = x1 - x0 + 1
    across = torch.where(last > first, across.clamp_min(0), torch.zeros_like(across))
    change = torch.zeros(height + 1, dtype=torch.float64, device=first.device)
    change.index_add_(0, first, across).index_add_(0, last, -across)
    per_row = torch.cumsum(change[:height], 0).cpu().numpy()
    bands, start, held = [], 0, 0.0
    for row, pairs in enumerate(per_row):
        if row > start and held + pairs > max_pairs:
            bands.append((start, row))
            start, held = row, 0.0
        held += pairs
    return bands + [(start, height)]


@torch.no_grad()
def rasterize_visibility(means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor, opacities: torch.Tensor,
                         viewmat: torch.Tensor, K: torch.Tensor, width: int, height: int,
                         rows: tuple[int, int] | None = None, projected: dict[str, torch.Tensor] | None = None
                         ) -> torch.Tensor:
    """(N,) each Gaussian's visibility in one image: its largest compositing weight alpha * T over the image's
    pixels (inputs as `rasterize`; `rows`: over those rows only; `projected`: the whole image's projection, as
    `rasterize`'s). The torch path on any device (gsplat's kernels keep no per-pair weights): the same pairs,
    the same weights."""
    _check_inputs(means, quats, scales, opacities, means[:, :0], viewmat, K, width, height)
    if projected is None:
        projected = project_gaussians(means, quats, scales, viewmat, K, int(width), int(height))
    if rows is None:
        return visibility(projected["means2d"], projected["conics"], opacities, projected["depths"],
                          projected["radii"], int(width), int(height))
    band, kept = band_projection(projected, rows, int(height))
    return _spread(visibility(band["means2d"], band["conics"], opacities.index_select(0, kept), band["depths"],
                              band["radii"], int(width), rows[1] - rows[0]), kept, means.shape[0])


def _rasterize_gsplat(means, quats, scales, opacities, colors, viewmat, K, width, height, geometry_channels=None):
    import gsplat

    def call(means, quats, scales, opacities, colors):
        return gsplat.rasterization(means, quats, scales, opacities, colors, viewmats=viewmat[None], Ks=K[None],
                                    width=width, height=height, near_plane=NEAR_PLANE, eps2d=EPS2D, packed=False,
                                    render_mode="RGB+D", rasterize_mode="classic", radius_clip=0.0)

    if geometry_channels is None or geometry_channels == colors.shape[1]:
        image, alphas, meta = call(means, quats, scales, opacities, colors)
    else:  # the features again with the geometry detached (gsplat has no per-channel switch)
        image, alphas, meta = call(means, quats, scales, opacities, colors[:, :geometry_channels])
        detached, _, _ = call(means.detach(), quats.detach(), scales.detach(), opacities.detach(),
                              colors[:, geometry_channels:])
        image = torch.cat([image[..., :-1], detached[..., :-1], image[..., -1:]], dim=-1)
    radii = meta["radii"][0]
    if radii.ndim == 1:  # older gsplat: one radius per Gaussian
        radii = radii[:, None].expand(-1, 2)
    out_meta = {"means2d": meta["means2d"], "radii": radii, "depths": meta["depths"][0],
                "width": width, "height": height}
    return image[0, ..., :-1], alphas[0, ..., 0], image[0, ..., -1], out_meta
