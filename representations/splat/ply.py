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


def splat_table(gaussians: Gaussians, extra: dict[str, np.ndarray] | None = None) -> np.ndarray:
    """The vertex table of `gaussians` in the INRIA layout plus f_hyp_* (see the module docstring), then the
    `extra` columns (name -> (N,) array, its dtype kept). The columns are views of the Gaussians' tensors: no
    (N, properties) copy beside the table (at 3M Gaussians, SH degree 3: 1.1 GB each)."""
    n = len(gaussians)

    def values(tensor: torch.Tensor) -> np.ndarray:
        return tensor.detach().cpu().float().reshape(n, -1).numpy()

    shN = gaussians.shN.detach().cpu().float()  # (N, K-1, 3); f_rest is channel-major: R bands, then G, then B
    blocks = [values(gaussians.means), np.zeros((n, 3), np.float32), values(gaussians.sh0),
              *[shN[:, :, channel].numpy() for channel in range(3)], values(gaussians.opacity_logits),
              values(gaussians.log_scales), values(gaussians.quats), values(gaussians.features)]
    names = property_names(gaussians.sh_degree, gaussians.features.shape[1])
    columns = dict(zip(names, (block[:, index] for block in blocks for index in range(block.shape[1]))))
    extra = extra or {}
    return vertex_table({**columns, **extra}, dtypes={name: value.dtype.str for name, value in extra.items()})


def write_splat_ply(target: str | Path | BinaryIO, gaussians: Gaussians,
                    comments: dict[str, object] | None = None) -> None:
    """Write `gaussians` to `target` (a path or binary stream); `comments` values are stored as text."""
    try:
        write_ply(target, splat_table(gaussians), comments)
    except ValueError as error:
        raise ValueError(f"Gaussians: {error}") from None
