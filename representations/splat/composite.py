"""Front-to-back alpha compositing of projected Gaussians on the CPU (a sparse pair list).

Convention: one camera; pixel (row, col) has flat index `row * width + col` and centre
(col + 0.5, row + 0.5). Gaussians arrive projected (see `projection.py`): means2d (N, 2),
conics (N, 3), activated opacities (N,), depths (N,) for the order, radii (N, 2) (0 = culled),
and colours (N, C) with any channel count C. Constants follow gsplat / INRIA 3DGS:
alpha = min(0.99, opacity * exp(-sigma)), pairs with alpha < 1/255 are skipped, and a pixel stops
before the Gaussian after which its transmittance would fall to <= 1e-4.

Design (why it is fast on a CPU): the (pixel, Gaussian) pairs inside every projected box are
enumerated row by row with `repeat_interleave`, pairs below the alpha threshold are dropped, the
rest are stably sorted by pixel (they were generated in depth order, so each pixel's pairs stay
front to back), and transmittances come from a segmented cumulative sum of log(1 - alpha) in
float64. The weights form two sparse CSR matrices (pixel x Gaussian and its transpose), so the
forward pass and the colour gradient are single sparse-dense products over all C channels, and
the per-pair colour/gradient dot products are one sampled matrix product. The backward pass uses
the closed-form gradient of front-to-back compositing (as gsplat's kernel) instead of autograd
over the pair list, so no (pairs x C) tensor is ever stored.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import torch

ALPHA_MAX = 0.99
ALPHA_MIN = 1.0 / 255.0
TRANSMITTANCE_MIN = 1e-4


def _take(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """values[index] along dim 0 (index_select is much faster than advanced indexing on CPU)."""
    return values.index_select(0, index)


def _csr(crow: torch.Tensor, cols: torch.Tensor, values: torch.Tensor, shape: tuple[int, int]) -> torch.Tensor:
    with warnings.catch_warnings():  # sparse CSR support is flagged "beta" by torch
        warnings.simplefilter("ignore")
        return torch.sparse_csr_tensor(crow, cols, values, size=shape, check_invariants=False)


def _crow(rows: torch.Tensor, n_rows: int) -> torch.Tensor:
    """CSR row pointers (n_rows + 1,) for sorted row indices."""
    counts = torch.bincount(rows, minlength=n_rows)
    return torch.cat([counts.new_zeros(1), counts.cumsum(0)])


def _row_spans(means2d: torch.Tensor, conics: torch.Tensor, opacities: torch.Tensor, radii: torch.Tensor,
               width: int, height: int) -> dict[str, torch.Tensor]:
    """Per (Gaussian, pixel row): the pixel interval where alpha can reach 1/255.

    Inputs are for M Gaussians in depth order; rows come out Gaussian-major. Inside its 3.33-sigma
    box a Gaussian's alpha exceeds the threshold only where sigma <= log(255 * opacity): an ellipse,
    so each row is an interval solved from the quadratic in dx (float64, with a small margin; the
    exact alpha test decides). Returns per row: gauss, pixel index of the first pixel `pix0`,
    `count`, dx0 / dy (offsets of the first pixel centre from the mean) and the coefficients of
    sigma(lx) = qa lx² + qb lx + qc in the within-row index lx = 0..count-1.
    """
    m2 = means2d.double()
    a, b, c = conics.double().unbind(-1)
    limit = torch.log(255.0 * opacities.double().clamp_min(1e-30)) + 1e-6
    det = (a * c - b * b).clamp_min(1e-300)
    # |dy| <= sqrt(2 limit Sigma_yy) bounds the rows of the ellipse; Sigma_yy = a / det.
    y_extent = torch.sqrt((2 * limit.clamp_min(0) * a / det).clamp_min(0))
    my = m2[:, 1]
    ry = radii[:, 1].double()
    y0 = torch.maximum(torch.ceil(my - ry - 0.5), torch.ceil(my - 0.5 - y_extent)).clamp(0, height)
    y1 = torch.minimum(torch.floor(my + ry - 0.5), torch.floor(my - 0.5 + y_extent)).clamp(-1, height - 1)
    box_h = (y1 - y0 + 1).clamp_min(0).long()
    box_h = torch.where(limit > 0, box_h, torch.zeros_like(box_h))
    g = torch.repeat_interleave(torch.arange(means2d.shape[0]), box_h)
    row_start = torch.cumsum(box_h, 0) - box_h
    row_y = _take(y0, g) + (torch.arange(g.numel()) - _take(row_start, g)).double()
    dy = row_y + 0.5 - _take(my, g)
    ga = _take(a, g)
    qa, qb, qc = 0.5 * ga, _take(b, g) * dy, 0.5 * _take(c, g) * dy * dy - _take(limit, g)
    root = torch.sqrt((qb * qb - 4 * qa * qc).clamp_min(0))
    mx = _take(m2[:, 0], g)
    rx = _take(radii[:, 0], g).double()
    # dx = x + 0.5 - mx lies between the roots of qa dx² + qb dx + qc = 0.
    x0 = torch.maximum(torch.ceil(mx - rx - 0.5), torch.ceil(mx - 0.5 + (-qb - root) / (2 * qa)))
    x1 = torch.minimum(torch.floor(mx + rx - 0.5), torch.floor(mx - 0.5 + (-qb + root) / (2 * qa)))
    x0, x1 = x0.clamp(0, width), x1.clamp(-1, width - 1)
    count = (x1 - x0 + 1).clamp_min(0).long()
    dx0 = x0 + 0.5 - mx
    qc = qc + _take(limit, g)  # back to sigma itself
    return {
        "gauss": g, "pix0": (row_y * width + x0).long(), "x0": x0.long(), "y": row_y.long(), "count": count,
        "dx0": dx0, "dy": dy,
        # sigma(dx0 + lx) expanded in lx, so a pair needs only its row's coefficients.
        "qa": qa, "qb": 2 * qa * dx0 + qb, "qc": (qa * dx0 + qb) * dx0 + qc,
    }


def _alive_rows(rows: dict, select: torch.Tensor, done: torch.Tensor, width: int, height: int) -> torch.Tensor:
    """Indices of the rows in `select` that still cover a pixel whose compositing has not stopped."""
    alive = (~done).reshape(height, width).to(torch.int32)
    prefix = torch.nn.functional.pad(torch.cumsum(alive, 1), (1, 0)).reshape(-1)
    y, x0, count = _take(rows["y"], select), _take(rows["x0"], select), _take(rows["count"], select)
    base = y * (width + 1) + x0
    n_alive = _take(prefix, base + count) - _take(prefix, base)
    return _take(select, (n_alive > 0).nonzero().squeeze(1))


def _chunk_pairs(rows: dict, select: torch.Tensor, opacities: torch.Tensor, done: torch.Tensor | None,
                 dtype: torch.dtype) -> dict[str, torch.Tensor]:
    """The pairs of rows `select` with alpha >= 1/255 at pixels not yet stopped, Gaussian-major."""
    count = _take(rows["count"], select)
    first_pair = torch.cumsum(count, 0) - count
    pair_row = torch.repeat_interleave(torch.arange(select.numel()), count)
    lx = torch.arange(pair_row.numel()) - _take(first_pair, pair_row)
    table = torch.stack([_take(rows[k], select) for k in ("qa", "qb", "qc")]
                        + [_take(opacities.double(), _take(rows["gauss"], select))], -1).to(dtype)
    per_pair = _take(table, pair_row)
    lxf = lx.to(dtype)
    sigma = (per_pair[:, 0] * lxf + per_pair[:, 1]) * lxf + per_pair[:, 2]
    vis = torch.exp(-sigma)
    alpha = torch.clamp(per_pair[:, 3] * vis, max=ALPHA_MAX)
    keep = (sigma >= 0) & (alpha >= ALPHA_MIN)
    keep = keep.nonzero().squeeze(1)
    row = _take(select, _take(pair_row, keep))
    lx = _take(lx, keep)
    pix = _take(rows["pix0"], row) + lx
    if done is not None:
        alive = (~_take(done, pix)).nonzero().squeeze(1)
        keep, row, lx, pix = _take(keep, alive), _take(row, alive), _take(lx, alive), _take(pix, alive)
    return {
        "pix": pix, "rank": _take(rows["gauss"], row),
        "floats": torch.stack([_take(alpha, keep), _take(vis, keep),
                               (_take(rows["dx0"], row) + lx.double()).to(dtype),
                               _take(rows["dy"], row).to(dtype)], -1),
    }


def _stable_argsort(keys: torch.Tensor) -> torch.Tensor:
    if keys.device.type == "cpu":
        # numpy's stable sort is a timsort that merges the already sorted runs quickly.
        return torch.from_numpy(np.argsort(keys.numpy(), kind="stable"))
    return torch.sort(keys, stable=True).indices


def build_pair_list(means2d: torch.Tensor, conics: torch.Tensor, opacities: torch.Tensor,
                    depths: torch.Tensor, radii: torch.Tensor, width: int, height: int,
                    chunk_pairs: int | None = None) -> dict:
    """The composited (pixel, Gaussian) pairs of one image, no gradients.

    Gaussians are processed front to back in chunks of about `chunk_pairs` candidate pairs
    (default 4 per pixel); rows and pairs at pixels whose compositing already stopped are skipped,
    which saves most of the work in dense scenes without changing the result.
    Returns `order (M,)` (visible Gaussians front to back; "rank" indexes it) and, for the P pairs
    that contribute (pixel-major, front to back inside a pixel): pix, rank, alpha, transmittance
    before the pair, weight, dx, dy, vis; the same pairs Gaussian-major (`t_rank`, `t_pix`,
    `t_weight`); and `final_transmittance (H*W,)`.
    """
    dtype = means2d.dtype
    n_pixels = width * height
    chunk_pairs = chunk_pairs or 4 * n_pixels
    with torch.no_grad():
        visible = (radii > 0).all(-1).nonzero().squeeze(1)
        order = _take(visible, torch.argsort(_take(depths, visible), stable=True))
        opacities_o = _take(opacities, order)
        rows = _row_spans(_take(means2d, order), _take(conics, order), opacities_o, _take(radii, order),
                          width, height)
        # Chunk boundaries fall between rows (rows are Gaussian-major, so between Gaussians' rows
        # too is not required: a Gaussian split over two chunks keeps its depth rank).
        row_cum = torch.cumsum(rows["count"], 0)
        n_chunks = max(1, -(-int(row_cum[-1]) // chunk_pairs)) if row_cum.numel() else 1
        bounds = torch.searchsorted(row_cum, torch.arange(1, n_chunks) * chunk_pairs).tolist()
        bounds = [0, *bounds, rows["count"].numel()]

        log_t = torch.zeros(n_pixels, dtype=torch.float64)  # after the included pairs so far
        done = torch.zeros(n_pixels, dtype=torch.bool)
        pieces = []
        for start, stop in zip(bounds[:-1], bounds[1:]):
            select = torch.arange(start, stop)
            if pieces:
                select = _alive_rows(rows, select, done, width, height)
            chunk = _chunk_pairs(rows, select, opacities_o, done if pieces else None, dtype)
            perm = _stable_argsort(chunk["pix"])
            pix = _take(chunk["pix"], perm)
            log_keep = torch.log1p(-_take(chunk["floats"][:, 0], perm).double())
            csum = torch.cumsum(log_keep, 0)
            crow = _crow(pix, n_pixels)
            counts = crow[1:] - crow[:-1]
            first = crow[:-1].clamp_max(max(pix.numel() - 1, 0))
            start_value = (_take(csum - log_keep, first) if pix.numel() else log_t) - log_t
            log_t_after = csum - torch.repeat_interleave(start_value, counts)
            included_mask = log_t_after > math.log(TRANSMITTANCE_MIN)
            done[_take(pix, (~included_mask).nonzero().squeeze(1))] = True
            inc = included_mask.nonzero().squeeze(1)
            log_t.index_add_(0, _take(pix, inc), _take(log_keep, inc))
            # Gaussian-major order of this chunk's included pairs (the pre-sort order).
            included_gm = torch.zeros_like(included_mask)
            included_gm[_take(perm, inc)] = True
            pieces.append({
                "pix": chunk["pix"], "rank": chunk["rank"], "floats": chunk["floats"],
                "log_t_before": torch.zeros(perm.numel(), dtype=torch.float64).index_copy_(
                    0, _take(perm, inc), _take(log_t_after - log_keep, inc)),
                "included_gm": included_gm,
            })

        def cat(key):
            return torch.cat([piece[key] for piece in pieces])

        gm = cat("included_gm").nonzero().squeeze(1)
        t_pix, t_rank, t_floats = _take(cat("pix"), gm), _take(cat("rank"), gm), _take(cat("floats"), gm)
        t_log_t = _take(cat("log_t_before"), gm)
        t_weight = t_floats[:, 0] * torch.exp(t_log_t).to(dtype)
        # Pixel-major order: the chunks are depth ordered, so a stable sort by pixel keeps depth.
        perm = _stable_argsort(t_pix)
        floats = _take(t_floats, perm)
        return {
            "order": order, "pix": _take(t_pix, perm), "rank": _take(t_rank, perm),
            "alpha": floats[:, 0], "vis": floats[:, 1], "dx": floats[:, 2], "dy": floats[:, 3],
            "transmittance": torch.exp(_take(t_log_t, perm)).to(dtype), "weight": _take(t_weight, perm),
            "final_transmittance": torch.exp(log_t).to(dtype),
            "t_rank": t_rank, "t_pix": t_pix, "t_weight": t_weight,
            "n_pixels": n_pixels, "width": width,
        }


class _Composite(torch.autograd.Function):
    """colors (M, C) in rank order, means2d (M, 2), conics (M, 3), opacities (M,) ->
    image (H*W, C), alpha (H*W,), for a fixed pair list."""

    @staticmethod
    def forward(ctx, colors, means2d, conics, opacities, pairs):
        n_gauss = colors.shape[0]
        n_pixels = pairs["n_pixels"]
        matrix = _csr(_crow(pairs["pix"], n_pixels), pairs["rank"], pairs["weight"].to(colors.dtype),
                      (n_pixels, n_gauss))
        image = matrix @ colors if n_gauss else colors.new_zeros(n_pixels, colors.shape[1])
        alpha = 1.0 - pairs["final_transmittance"].to(colors.dtype)
        ctx.pairs = pairs
        ctx.matrix = matrix
        ctx.save_for_backward(colors, means2d, conics, opacities)
        return image, alpha

    @staticmethod
    def backward(ctx, grad_image, grad_alpha):
        colors, means2d, conics, opacities = ctx.saved_tensors
        pairs, matrix = ctx.pairs, ctx.matrix
        n_gauss, n_pixels = colors.shape[0], pairs["n_pixels"]
        dtype = colors.dtype
        grad_image = grad_image.contiguous() if grad_image is not None else colors.new_zeros(n_pixels, colors.shape[1])
        grad_alpha = grad_alpha if grad_alpha is not None else colors.new_zeros(n_pixels)
        pix, rank = pairs["pix"], pairs["rank"]
        alpha = pairs["alpha"].to(dtype)
        transmittance = pairs["transmittance"].to(dtype)
        if pix.numel() == 0:
            zeros = torch.zeros_like
            return zeros(colors), zeros(means2d), zeros(conics), zeros(opacities), None

        # d image / d colour_g = sum over g's pairs of weight * grad at the pixel.
        transposed = _csr(_crow(pairs["t_rank"], n_gauss), pairs["t_pix"], pairs["t_weight"].to(dtype),
                          (n_gauss, n_pixels))
        grad_colors = transposed @ grad_image
        # q_k = <grad at pixel of pair k, colour of its Gaussian>, as one sampled product.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            q = torch.sparse.sampled_addmm(matrix, grad_image, colors.T.contiguous(), beta=0.0).values()
        # Compositing gradient: d out/d alpha_i = T_i c_i - (sum_{k>i} w_k c_k) / (1 - alpha_i);
        # d (1 - T_final)/d alpha_i = T_final / (1 - alpha_i).
        weighted = (pairs["weight"].to(torch.float64) * q.double())
        csum = torch.cumsum(weighted, 0)
        crow = _crow(pix, n_pixels)
        last = (crow[1:] - 1).clamp_min(0)
        behind = (_take(_take(csum, last), pix) - csum).to(dtype)
        one_minus = 1.0 - alpha
        grad_pair_alpha = (transmittance * q - behind / one_minus
                           + _take(grad_alpha * pairs["final_transmittance"].to(dtype), pix) / one_minus)

        # alpha = min(0.99, o exp(-sigma)): no gradient where clamped (as gsplat).
        dx, dy, vis = pairs["dx"].to(dtype), pairs["dy"].to(dtype), pairs["vis"].to(dtype)
        a, b, c = _take(conics, rank).unbind(-1)
        opacity = _take(opacities, rank)
        unclamped = (opacity * vis <= ALPHA_MAX).to(dtype)
        grad_opacity_pair = grad_pair_alpha * vis * unclamped
        grad_sigma = -grad_pair_alpha * opacity * vis * unclamped
        per_pair = torch.stack([
            -grad_sigma * (a * dx + b * dy),
            -grad_sigma * (b * dx + c * dy),
            grad_sigma * 0.5 * dx * dx,
            grad_sigma * dx * dy,
            grad_sigma * 0.5 * dy * dy,
            grad_opacity_pair,
        ], dim=-1)
        per_gauss = torch.zeros(n_gauss, 6, dtype=dtype).index_add_(0, rank, per_pair)
        return grad_colors, per_gauss[:, :2], per_gauss[:, 2:5], per_gauss[:, 5], None


def composite(means2d: torch.Tensor, conics: torch.Tensor, opacities: torch.Tensor,
              colors: torch.Tensor, depths: torch.Tensor, radii: torch.Tensor,
              width: int, height: int) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """Alpha-composite N projected Gaussians front to back.

    means2d (N, 2), conics (N, 3), opacities (N,), colors (N, C), depths (N,), radii (N, 2) ->
    image (H, W, C), alpha (H, W), pair statistics. Differentiable w.r.t. means2d, conics,
    opacities and colors (depths only order the Gaussians; give depth as a colour channel to
    render it).
    """
    pairs = build_pair_list(means2d.detach(), conics.detach(), opacities.detach(), depths.detach(),
                            radii, width, height)
    order = pairs["order"]
    image, alpha = _Composite.apply(_take(colors, order), _take(means2d, order), _take(conics, order),
                                   _take(opacities, order), pairs)
    return image.reshape(height, width, -1), alpha.reshape(height, width), {"n_pairs": int(pairs["pix"].numel())}
