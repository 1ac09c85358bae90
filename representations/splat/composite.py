"""Front-to-back alpha compositing of projected Gaussians on the CPU (a sparse pair list).

Convention: one camera; pixel (row, col) has flat index `row * width + col` and centre
(col + 0.5, row + 0.5). Gaussians arrive projected (see `projection.py`): means2d (N, 2),
conics (N, 3), activated opacities (N,), depths (N,) for the order, radii (N, 2) (0 = culled),
and colours (N, C) with any channel count C. Constants follow gsplat / INRIA 3DGS:
alpha = min(0.99, opacity * exp(-sigma)), pairs with alpha < 1/255 are skipped, and a pixel stops
before the Gaussian after which its transmittance would fall to <= 1e-4. Every tensor made here
lives on the device of the inputs. Pair maths (sigma, alpha, weights) runs in the inputs' dtype;
row bounds, log-transmittance sums, the running sums behind a pair and the backward's moment sums
in float64. Pixel and Gaussian indices of pairs are int32.

Design (why it is fast on a CPU): the (pixel, Gaussian) pairs inside every projected box are
enumerated row by row (per-row values repeated along the row), pairs below the alpha threshold
are dropped, the rest are stably sorted by pixel (they were generated in depth order, so each
pixel's pairs stay front to back; pixel keys below 2^16 take numpy's radix sort), and
transmittances come from a segmented cumulative sum of log(1 - alpha) in float64. Gaussians go
front to back in chunks, which skips the pairs at pixels that have already stopped; each chunk
writes its included pairs in generation (Gaussian-major) order with their rank inside their
pixel, so the pixel-major list is one scatter, not a second sort. The weights form two sparse CSR
matrices (pixel x Gaussian and its transpose), so the forward pass and the colour gradient are
single sparse-dense products over all C channels, and the per-pair colour/gradient dot products
are one sampled matrix product. The backward pass uses the closed-form gradient of front-to-back
compositing (as gsplat's kernel) instead of autograd over the pair list, so no (pairs x C) tensor
is ever stored; a Gaussian's mean, conic and opacity gradients come from six moments of its
pairs' alpha gradients, one more sparse product. Per-pair data stay 1-D columns (2-D index_select
/ index_add_ over all pairs are several times slower per element on a CPU), and on CPU tensors
numpy's nonzero, repeat and 16-bit sort replace torch's (3-4x faster there). On a CPU the pair list
itself comes from a compiled C kernel when it builds (`compiled.py`, `pairs_kernel.c`: the same pairs
from one front-to-back pass); the chunked torch code is the device-generic path and the fallback.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import torch

from representations.splat import compiled

ALPHA_MAX = 0.99
ALPHA_MIN = 1.0 / 255.0
TRANSMITTANCE_MIN = 1e-4
LOG_TRANSMITTANCE_MIN = math.log(TRANSMITTANCE_MIN)
# numpy's sort / nonzero / repeat for CPU tensors; the torch calls are the device-generic path
# (tests switch this off to check that both give the same pair list).
NUMPY_ON_CPU = True
# The pair list of a CPU image from the compiled kernel (`compiled.py`, the same pairs in one pass of C),
# when it builds; the chunked torch code below is the device-generic path and the fallback.
COMPILED_ON_CPU = True
# Candidate pairs per chunk: 4 per pixel, at least this many. Every chunk costs a few dozen small calls,
# which dominated small images: at 48x36 (the first coarse-to-fine stage of the demo, 61k Gaussians) 56
# chunks took 149 ms forward + backward, 9 chunks of >= 2^17 pairs 115 ms; no change at 192x144.
MIN_CHUNK_PAIRS = 1 << 17


def _kernel_for(coefficients: torch.Tensor):
    """The compiled kernel when it may build this pair list (a CPU tensor of a dtype it has), else None."""
    if not (COMPILED_ON_CPU and coefficients.device.type == "cpu" and compiled.supports(coefficients.dtype)):
        return None
    return compiled.kernel()


def _numpy_ok(tensor: torch.Tensor) -> bool:
    return NUMPY_ON_CPU and tensor.device.type == "cpu"


def _take(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """values[index] along dim 0 (index_select is much faster than advanced indexing on CPU)."""
    return values.index_select(0, index)


def _csr(crow: torch.Tensor, cols: torch.Tensor, values: torch.Tensor, shape: tuple[int, int]) -> torch.Tensor:
    """A CSR matrix; crow takes the index dtype of cols (int32 indices make the products faster)."""
    with warnings.catch_warnings():  # sparse CSR support is flagged "beta" by torch
        warnings.simplefilter("ignore")
        return torch.sparse_csr_tensor(crow.to(cols.dtype), cols, values, size=shape, check_invariants=False)


def _crow(rows: torch.Tensor, n_rows: int) -> torch.Tensor:
    """CSR row pointers (n_rows + 1,) for sorted row indices."""
    return _crow_from_counts(torch.bincount(rows, minlength=n_rows))


def _crow_from_counts(counts: torch.Tensor) -> torch.Tensor:
    return torch.cat([counts.new_zeros(1), counts.cumsum(0)])


def _stable_argsort(keys: torch.Tensor, n_keys: int) -> torch.Tensor:
    """Permutation (K,) int64 that stably sorts integer keys (K,) with values in [0, n_keys)."""
    if _numpy_ok(keys):
        array = keys.numpy()
        if n_keys <= 1 << 16:
            # numpy sorts 16-bit keys stably with a radix sort, ~3x faster than a 64-bit sort.
            array = array.astype(np.uint16)
        return torch.from_numpy(np.argsort(array, kind="stable"))
    return torch.sort(keys, stable=True).indices


def _nonzero(mask: torch.Tensor) -> torch.Tensor:
    """Indices (K,) of the True entries of a 1-D bool mask (numpy's is ~3x faster on a CPU)."""
    if _numpy_ok(mask):
        return torch.from_numpy(np.flatnonzero(mask.numpy()))
    return mask.nonzero().squeeze(1)


def _repeat(values: torch.Tensor, counts: torch.Tensor) -> torch.Tensor:
    """values (R, ...) with entry r repeated counts[r] times along dim 0 (numpy's is ~4x faster
    on a CPU, and repeating the 16-byte rows of a 2-D table costs about as much as one column)."""
    if _numpy_ok(values):
        return torch.from_numpy(np.repeat(values.numpy(), counts.numpy(), axis=0))
    return torch.repeat_interleave(values, counts, dim=0)


def _segment_arange(counts: torch.Tensor) -> torch.Tensor:
    """0..counts[r]-1 for every segment r, concatenated (sum(counts),)."""
    total = int(counts.sum())
    return torch.arange(total, device=counts.device) - _repeat(counts.cumsum(0) - counts, counts)


def pixel_box(means2d: torch.Tensor, radii: torch.Tensor, width: int, height: int
              ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The pixels inside each Gaussian's projected box (its mean ± its radii, means2d (N, 2), radii (N, 2)), clamped
    to the image: first and last column x0 (0..width), x1 (-1..width - 1), first and last row y0 (0..height),
    y1 (-1..height - 1), each (N,) float64; x1 < x0 or y1 < y0 where the box holds no pixel centre of the image."""
    m, r = means2d.double(), radii.double()
    first, last = torch.ceil(m - r - 0.5), torch.floor(m + r - 0.5)
    return (first[:, 0].clamp(0, width), last[:, 0].clamp(-1, width - 1),
            first[:, 1].clamp(0, height), last[:, 1].clamp(-1, height - 1))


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
    box_x0, box_x1, box_y0, box_y1 = pixel_box(m2, radii, width, height)
    y0 = torch.maximum(box_y0, torch.ceil(my - 0.5 - y_extent)).clamp(0, height)
    y1 = torch.minimum(box_y1, torch.floor(my - 0.5 + y_extent)).clamp(-1, height - 1)
    box_h = (y1 - y0 + 1).clamp_min(0).long()
    box_h = torch.where(limit > 0, box_h, torch.zeros_like(box_h))
    g = _repeat(torch.arange(means2d.shape[0], device=means2d.device), box_h)
    row_y = _take(y0, g) + _segment_arange(box_h).double()
    dy = row_y + 0.5 - _take(my, g)
    ga = _take(a, g)
    qa, qb, qc = 0.5 * ga, _take(b, g) * dy, 0.5 * _take(c, g) * dy * dy - _take(limit, g)
    root = torch.sqrt((qb * qb - 4 * qa * qc).clamp_min(0))
    mx = _take(m2[:, 0], g)
    # dx = x + 0.5 - mx lies between the roots of qa dx² + qb dx + qc = 0.
    x0 = torch.maximum(_take(box_x0, g), torch.ceil(mx - 0.5 + (-qb - root) / (2 * qa)))
    x1 = torch.minimum(_take(box_x1, g), torch.floor(mx - 0.5 + (-qb + root) / (2 * qa)))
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
    return _take(select, _nonzero(n_alive > 0))


def _chunk_pairs(rows: dict, select: torch.Tensor, done: torch.Tensor | None) -> tuple[dict, torch.Tensor]:
    """The K candidate pairs of rows `select` (Gaussian-major) and the indices (K',) of those with
    alpha >= 1/255 at pixels not yet stopped.

    Returns per candidate (K,): rank and pix (int32), raw = opacity * exp(-sigma) (alpha before
    the 0.99 clamp) and grad_vis = exp(-sigma) where alpha is not clamped, else 0 (alpha's
    gradient gate); floats in the pair dtype of `rows["floats"]`.
    """
    count = _take(rows["count"], select)
    first = (count.cumsum(0) - count).to(torch.int32)
    gauss, pix0 = _take(rows["ints"], select).unbind(-1)
    # Per-row values repeated along the row (cheaper than a gather per pair): with the pair index
    # k, lx = k - first and pix = k + (pix0 - first). numpy repeats 16-byte rows fastest, so the
    # int table carries a fourth (unused) column.
    ints = _repeat(torch.stack([gauss, pix0 - first, first, first], dim=-1), count)
    floats = _repeat(_take(rows["floats"], select), count)
    qa, qb, qc, opacity = floats.unbind(-1)
    k = torch.arange(ints.shape[0], dtype=torch.int32, device=select.device)
    lx = (k - ints[:, 2]).to(qa.dtype)
    sigma = (qa * lx + qb) * lx + qc
    vis = torch.exp(-sigma)
    raw = opacity * vis
    pix = k + ints[:, 1]
    keep = (sigma >= 0) & (raw >= ALPHA_MIN)  # min(0.99, raw) >= 1/255 exactly when raw >= 1/255
    if done is not None:
        keep &= ~_take(done, pix)
    grad_vis = torch.where(raw <= ALPHA_MAX, vis, torch.zeros_like(vis))
    return {"rank": ints[:, 0], "pix": pix, "raw": raw, "grad_vis": grad_vis}, _nonzero(keep)


def _composite_chunk(candidates: dict, kept: torch.Tensor, log_t: torch.Tensor, done: torch.Tensor,
                     n_included: torch.Tensor, out: dict, offset: int) -> int:
    """Composite one chunk's kept pairs behind all earlier chunks' pairs.

    Updates the per-pixel state (H*W,) in place: log_t (float64 log transmittance after the
    included pairs), done (pixel stopped), n_included (included pairs so far). Writes the chunk's
    I included pairs, in their Gaussian-major order, to out[key][offset:offset + I] (buffers made
    by `_pair_buffers`) and returns I.
    """
    n_pixels, n_kept = log_t.numel(), kept.numel()
    kept_pix = _take(candidates["pix"], kept)
    perm = _stable_argsort(kept_pix, n_pixels)
    pix = _take(kept_pix, perm)
    alpha = torch.clamp(_take(candidates["raw"], _take(kept, perm)), max=ALPHA_MAX)
    log_keep = torch.log1p(-alpha.double())
    csum = torch.cumsum(log_keep, 0)
    counts = torch.bincount(pix, minlength=n_pixels)
    first = (counts.cumsum(0) - counts).clamp_max(n_kept - 1)
    # Segmented sum: subtract each pixel's running total before its first pair, add its state.
    start_value = (_take(csum, first) - _take(log_keep, first)) - log_t
    log_t_after = csum - _take(start_value, pix)
    included = log_t_after > LOG_TRANSMITTANCE_MIN
    # log_t_after falls along a pixel's pairs, so the included pairs are a prefix of them and a
    # pixel stops exactly when its last pair is excluded.
    last = (first + counts - 1).clamp_min(0)
    done |= (counts > 0) & ~_take(included, last)
    # Back to generation order: `at` is where each included pair sits in the pixel-sorted chunk.
    sorted_at = torch.empty_like(perm).scatter_(0, perm, torch.arange(n_kept, device=perm.device))
    gm = _nonzero(_take(included, sorted_at))
    at, source = _take(sorted_at, gm), _take(kept, gm)
    # Written straight into the output buffers (no concatenation at the end).
    piece = {key: value[offset:offset + gm.numel()] for key, value in out.items()}
    torch.index_select(candidates["rank"], 0, source, out=piece["rank"])
    torch.index_select(kept_pix, 0, gm, out=piece["pix"])
    torch.index_select(alpha, 0, at, out=piece["alpha"])
    torch.index_select(candidates["grad_vis"], 0, source, out=piece["grad_vis"])
    piece["transmittance"].copy_(torch.exp(_take(log_t_after - log_keep, at)))
    # Rank in the pixel = included pairs of earlier chunks + position in this chunk's run.
    torch.add(at, _take(n_included - first, piece["pix"]), out=piece["slot"])
    # A pixel's pairs keep their front-to-back order here, so index_add sums them in that order.
    log_t.index_add_(0, piece["pix"], _take(log_keep, at))
    n_included += torch.bincount(piece["pix"], minlength=n_pixels)
    return gm.numel()


def _pair_buffers(capacity: int, dtype: torch.dtype, device: torch.device) -> dict[str, torch.Tensor]:
    """Empty per-pair outputs of the chunks, Gaussian-major: rank, pix (int32), alpha, grad_vis,
    transmittance before the pair (pair dtype) and slot (the pair's front-to-back rank among its
    pixel's included pairs, over all chunks), each (capacity,)."""
    types = {"rank": torch.int32, "pix": torch.int32, "alpha": dtype, "grad_vis": dtype,
             "transmittance": dtype, "slot": torch.long}
    return {key: torch.empty(capacity, dtype=value, device=device) for key, value in types.items()}


def build_pair_list(means2d: torch.Tensor, conics: torch.Tensor, opacities: torch.Tensor,
                    depths: torch.Tensor, radii: torch.Tensor, width: int, height: int,
                    chunk_pairs: int | None = None) -> dict:
    """The composited (pixel, Gaussian) pairs of one image, no gradients.

    Gaussians are processed front to back in chunks of about `chunk_pairs` candidate pairs
    (default 4 per pixel, at least `MIN_CHUNK_PAIRS`); rows and pairs at pixels whose compositing
    already stopped are skipped, which saves most of the work in dense scenes without changing the result.
    Returns `order (M,)` (visible Gaussians front to back; "rank" indexes it), `crow (H*W + 1,)`
    and, for the P pairs that contribute, pixel-major (front to back inside a pixel): pix, rank,
    alpha, transmittance before the pair, weight; Gaussian-major (by rank, then pixel): t_rank,
    t_pix, t_weight, t_grad_vis (see `_chunk_pairs`), t_to_pm (each pair's pixel-major position)
    and `t_crow (M + 1,)`; and `final_transmittance (H*W,)`.
    """
    dtype, device = means2d.dtype, means2d.device
    n_pixels = width * height
    chunk_pairs = chunk_pairs or max(4 * n_pixels, MIN_CHUNK_PAIRS)
    with torch.no_grad():
        visible = _nonzero((radii > 0).all(-1))
        order = _take(visible, torch.argsort(_take(depths, visible), stable=True))
        opacities_o = _take(opacities, order)
        rows = _row_spans(_take(means2d, order), _take(conics, order), opacities_o, _take(radii, order),
                          width, height)
        # Per-row tables: the sigma coefficients and opacity in the pair dtype, rank and first pixel.
        rows["floats"] = torch.stack([rows["qa"], rows["qb"], rows["qc"],
                                      _take(opacities_o.double(), rows["gauss"])], dim=-1).to(dtype)
        functions = _kernel_for(rows["floats"])
        if functions is not None:
            pairs = compiled.pair_list(rows["gauss"], rows["pix0"], rows["count"], rows["floats"], n_pixels,
                                       order.numel(), functions)
            return {**pairs, "order": order, "n_pixels": n_pixels, "width": width}
        rows["ints"] = torch.stack([rows["gauss"], rows["pix0"]], dim=-1).to(torch.int32)
        # Chunk boundaries fall between rows (rows are Gaussian-major, so between Gaussians' rows
        # too is not required: a Gaussian split over two chunks keeps its depth rank).
        row_cum = torch.cumsum(rows["count"], 0)
        n_chunks = max(1, -(-int(row_cum[-1]) // chunk_pairs)) if row_cum.numel() else 1
        bounds = torch.searchsorted(row_cum, torch.arange(1, n_chunks, device=device) * chunk_pairs).tolist()
        bounds = [0, *bounds, rows["count"].numel()]

        log_t = torch.zeros(n_pixels, dtype=torch.float64, device=device)  # after the included pairs so far
        done = torch.zeros(n_pixels, dtype=torch.bool, device=device)
        n_included = torch.zeros(n_pixels, dtype=torch.long, device=device)
        gm = _pair_buffers(int(row_cum[-1]) if row_cum.numel() else 0, dtype, device)
        n_pairs = 0
        for index, (start, stop) in enumerate(zip(bounds[:-1], bounds[1:])):
            select = torch.arange(start, stop, device=device)
            if index:
                select = _alive_rows(rows, select, done, width, height)
            candidates, kept = _chunk_pairs(rows, select, done if index else None)
            if kept.numel():
                n_pairs += _composite_chunk(candidates, kept, log_t, done, n_included, gm, n_pairs)
        return _assemble({key: value[:n_pairs] for key, value in gm.items()}, n_included, log_t, order, width)


def _assemble(gm: dict, n_included: torch.Tensor, log_t: torch.Tensor, order: torch.Tensor, width: int) -> dict:
    """The pair list of `build_pair_list` from the included pairs (Gaussian-major, see `_pair_buffers`)."""
    crow = _crow_from_counts(n_included)
    # A pair's pixel-major position: its pixel's first slot plus its rank inside the pixel.
    to_pm = _take(crow, gm["pix"]) + gm["slot"]

    def pixel_major(values: torch.Tensor) -> torch.Tensor:
        return torch.empty_like(values).scatter_(0, to_pm, values)

    alpha, transmittance = pixel_major(gm["alpha"]), pixel_major(gm["transmittance"])
    return {
        "order": order, "crow": crow, "rank": pixel_major(gm["rank"]), "alpha": alpha,
        "pix": _repeat(torch.arange(log_t.numel(), dtype=torch.int32, device=log_t.device), n_included),
        "transmittance": transmittance, "weight": alpha * transmittance,
        "final_transmittance": torch.exp(log_t).to(gm["alpha"].dtype),
        "t_crow": _crow(gm["rank"], order.numel()), "t_rank": gm["rank"], "t_pix": gm["pix"],
        "t_weight": gm["alpha"] * gm["transmittance"], "t_to_pm": to_pm, "t_grad_vis": gm["grad_vis"],
        "n_pixels": log_t.numel(), "width": width,
    }


class _Composite(torch.autograd.Function):
    """colors (M, C) in rank order, means2d (M, 2), conics (M, 3), opacities (M,) ->
    image (H*W, C), alpha (H*W,), for a fixed pair list."""

    @staticmethod
    def forward(ctx, colors, means2d, conics, opacities, pairs, geometry_channels):
        n_gauss = colors.shape[0]
        n_pixels = pairs["n_pixels"]
        matrix = _csr(pairs["crow"], pairs["rank"], pairs["weight"].to(colors.dtype), (n_pixels, n_gauss))
        image = matrix @ colors if n_gauss else colors.new_zeros(n_pixels, colors.shape[1])
        alpha = 1.0 - pairs["final_transmittance"].to(colors.dtype)
        ctx.pairs = pairs
        ctx.matrix = matrix
        ctx.geometry_channels = geometry_channels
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
        if pairs["pix"].numel() == 0:
            zeros = torch.zeros_like
            return zeros(colors), zeros(means2d), zeros(conics), zeros(opacities), None, None

        # d image / d colour_g = sum over g's pairs of weight * grad at the pixel.
        transposed = _csr(pairs["t_crow"], pairs["t_pix"], pairs["t_weight"].to(dtype), (n_gauss, n_pixels))
        grad_colors = transposed @ grad_image
        if not any(ctx.needs_input_grad[1:4]):  # the geometry is detached (the lift's splat_back): colours only
            return grad_colors, None, None, None, None, None
        # q_k = <grad at pixel of pair k, colour of its Gaussian>, as one sampled product, over the channels
        # that may move the geometry (all of them unless `geometry_channels` says otherwise).
        geometry = ctx.geometry_channels
        if geometry is not None:
            grad_image, colors = grad_image[:, geometry].contiguous(), colors[:, geometry]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            q = torch.sparse.sampled_addmm(matrix, grad_image, colors.T, beta=0.0).values()
        grad_pair_alpha = _take(_grad_pair_alpha(pairs, q, grad_alpha, dtype), pairs["t_to_pm"])
        return (grad_colors, *_grad_gaussians(pairs, grad_pair_alpha, means2d, conics, opacities), None, None)


def _grad_pair_alpha(pairs: dict, q: torch.Tensor, grad_alpha: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """d loss / d alpha (P,) of every pair (pixel-major) from q (P,) and grad_alpha (H*W,).

    Compositing gradient: d out/d alpha_i = T_i c_i - (sum_{k>i} w_k c_k) / (1 - alpha_i);
    d (1 - T_final)/d alpha_i = T_final / (1 - alpha_i).
    """
    alpha, transmittance = pairs["alpha"].to(dtype), pairs["transmittance"].to(dtype)
    # The sum behind a pair is a difference of running sums: float64 keeps it exact enough.
    csum = torch.cumsum(pairs["weight"].to(torch.float64) * q.double(), 0)
    last = (pairs["crow"][1:] - 1).clamp_min(0)
    # behind - grad_alpha T_final = (pixel total - grad_alpha T_final) - running sum: one gather.
    per_pixel = _take(csum, last) - (grad_alpha * pairs["final_transmittance"].to(dtype)).double()
    behind_less_alpha = (_take(per_pixel, pairs["pix"]) - csum).to(dtype)
    return transmittance * q - behind_less_alpha / (1.0 - alpha)


def _pixel_moments(width: int, height: int, like: torch.Tensor) -> torch.Tensor:
    """(H*W, 6) float64 [1, x, y, x², x y, y²] of every pixel centre (x, y) = (col + 0.5, row + 0.5)."""
    y, x = torch.meshgrid(torch.arange(height, dtype=torch.float64, device=like.device) + 0.5,
                          torch.arange(width, dtype=torch.float64, device=like.device) + 0.5, indexing="ij")
    x, y = x.reshape(-1), y.reshape(-1)
    return torch.stack([torch.ones_like(x), x, y, x * x, x * y, y * y], dim=-1)


def _grad_gaussians(pairs: dict, grad_pair_alpha: torch.Tensor, means2d: torch.Tensor, conics: torch.Tensor,
                    opacities: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Gradients of means2d (M, 2), conics (M, 3), opacities (M,) from d loss/d alpha (P,), Gaussian-major.

    alpha = min(0.99, o exp(-sigma)) with sigma = 0.5 (a dx² + c dy²) + b dx dy and (dx, dy) the
    pixel centre minus the mean: per pair d alpha/d o = grad_vis and d alpha/d sigma = -o grad_vis,
    so with u = grad_pair_alpha * grad_vis a Gaussian needs only its sums of u, u dx, u dy, u dx²,
    u dx dy, u dy². Those are central moments of u over its pixels: one sparse product of u with the
    pixels' raw moments (float64, where expanding around the mean loses only a few digits).
    """
    width, n_pixels = pairs["width"], pairs["n_pixels"]
    u = (grad_pair_alpha * pairs["t_grad_vis"].to(grad_pair_alpha.dtype)).double()
    weights = _csr(pairs["t_crow"], pairs["t_pix"], u, (conics.shape[0], n_pixels))
    s, s_x, s_y, s_xx, s_xy, s_yy = (weights @ _pixel_moments(width, n_pixels // width, u)).unbind(-1)
    mx, my = means2d.double().unbind(-1)
    e_x, e_y = s_x - mx * s, s_y - my * s  # sums of u dx, u dy
    e_xx, e_xy, e_yy = s_xx - mx * (s_x + e_x), s_xy - mx * s_y - my * e_x, s_yy - my * (s_y + e_y)
    dtype = grad_pair_alpha.dtype
    e_x, e_y, e_xx, e_xy, e_yy, s = (value.to(dtype) for value in (e_x, e_y, e_xx, e_xy, e_yy, s))
    a, b, c = conics.unbind(-1)
    # d sigma/d mean = -(a dx + b dy, b dx + c dy); d sigma/d conic = (dx²/2, dx dy, dy²/2).
    grad_means = torch.stack([opacities * (a * e_x + b * e_y), opacities * (b * e_x + c * e_y)], dim=-1)
    grad_conics = -opacities[:, None] * torch.stack([0.5 * e_xx, e_xy, 0.5 * e_yy], dim=-1)
    return grad_means, grad_conics, s


def composite(means2d: torch.Tensor, conics: torch.Tensor, opacities: torch.Tensor,
              colors: torch.Tensor, depths: torch.Tensor, radii: torch.Tensor,
              width: int, height: int, geometry_channels: torch.Tensor | None = None, visibility: bool = False
              ) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """Alpha-composite N projected Gaussians front to back.

    means2d (N, 2), conics (N, 3), opacities (N,), colors (N, C), depths (N,), radii (N, 2) ->
    image (H, W, C), alpha (H, W), pair statistics. Differentiable w.r.t. means2d, conics,
    opacities and colors (depths only order the Gaussians; give depth as a colour channel to
    render it). `geometry_channels` (long indices into C): only these channels' gradients reach the
    geometry (means2d, conics, opacities); the others move only their colours (None: all channels).
    With `visibility`, the statistics also hold "visibility" (N,): `visibility` from the same pair list.
    """
    pairs = build_pair_list(means2d.detach(), conics.detach(), opacities.detach(), depths.detach(),
                            radii, width, height)
    order = pairs["order"]
    image, alpha = _Composite.apply(_take(colors, order), _take(means2d, order), _take(conics, order),
                                   _take(opacities, order), pairs, geometry_channels)
    stats = {"n_pairs": int(pairs["pix"].numel())}
    if visibility:
        stats["visibility"] = _visibility_of(pairs, means2d.shape[0], means2d.dtype)
    return image.reshape(height, width, -1), alpha.reshape(height, width), stats


def _visibility_of(pairs: dict, count: int, dtype: torch.dtype) -> torch.Tensor:
    """(count,) each Gaussian's largest weight alpha * T among the pairs, in the Gaussians' own order."""
    order = pairs["order"]
    ranked = torch.zeros(order.numel(), dtype=dtype, device=order.device)
    ranked.scatter_reduce_(0, pairs["t_rank"].long(), pairs["t_weight"].to(dtype), "amax")
    return torch.zeros(count, dtype=dtype, device=order.device).index_copy_(0, order.long(), ranked)


def visibility(means2d: torch.Tensor, conics: torch.Tensor, opacities: torch.Tensor, depths: torch.Tensor,
               radii: torch.Tensor, width: int, height: int) -> torch.Tensor:
    """(N,) each projected Gaussian's visibility in this view: its largest compositing weight alpha * T over the
    image's pixels (0 where it composites into none). No gradients."""
    pairs = build_pair_list(means2d.detach(), conics.detach(), opacities.detach(), depths.detach(), radii,
                            width, height)
    return _visibility_of(pairs, means2d.shape[0], means2d.dtype)
