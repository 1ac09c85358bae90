"""3DGS PLY export with per-Gaussian features (read back, like every splat file, by `formats.read_splat_file`).

Convention (INRIA 3DGS, what splat viewers read): one `vertex` element, binary little-endian,
float32 properties in this order: x, y, z, nx, ny, nz, f_dc_0..2, f_rest_0..(3(K-1)-1)
(channel-major: all bands of R, then G, then B), opacity (logit), scale_0..2 (log), rot_0..3
(wxyz, unnormalised), then this project's f_hyp_0..f_hyp_{D-1}. Metadata (e.g. curvature, feature
model) is stored as header comment lines `comment openhype <key>=<value>`; viewers ignore them.
The file is written by the project's one PLY writer (`representations.ply`), where the caller says
(callers that need atomic files write to a temporary path: `openhype.core.atomic`).
"""

from __future__ import annotations

from pathlib import Path
from typing import BinaryIO

import numpy as np
import torch

from representations.ply import FEATURE_PREFIX, vertex_table, write_ply
from representations.splat.gaussians import Gaussians


def property_names(sh_degree: int, feature_dim: int) -> list[str]:
    """The vertex property names in file order."""
    n_rest = 3 * ((sh_degree + 1) ** 2 - 1)
    return (["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
            + [f"f_rest_{i}" for i in range(n_rest)] + ["opacity", "scale_0", "scale_1", "scale_2"]
            + [f"rot_{i}" for i in range(4)] + [f"{FEATURE_PREFIX}{i}" for i in range(feature_dim)])


def splat_table(gaussians: Gaussians) -> np.ndarray:
    """The vertex table of `gaussians` in the INRIA layout plus f_hyp_* (see the module docstring)."""
    n = len(gaussians)
    rest = gaussians.shN.detach().cpu().float().transpose(1, 2).reshape(n, -1)  # (N, 3 (K-1)) channel-major
    columns = torch.cat([
        gaussians.means.detach().cpu().float(), torch.zeros(n, 3),
        gaussians.sh0.detach().cpu().float().reshape(n, 3), rest,
        gaussians.opacity_logits.detach().cpu().float()[:, None],
        gaussians.log_scales.detach().cpu().float(), gaussians.quats.detach().cpu().float(),
        gaussians.features.detach().cpu().float(),
    ], dim=1).numpy()
    names = property_names(gaussians.sh_degree, gaussians.features.shape[1])
    return vertex_table({name: columns[:, index] for index, name in enumerate(names)})


def write_splat_ply(target: str | Path | BinaryIO, gaussians: Gaussians,
                    comments: dict[str, object] | None = None) -> None:
    """Write `gaussians` to `target` (a path or binary stream); `comments` values are stored as text."""
    try:
        write_ply(target, splat_table(gaussians), comments)
    except ValueError as error:
        raise ValueError(f"Gaussians: {error}") from None
