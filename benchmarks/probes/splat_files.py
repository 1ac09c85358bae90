"""Splat files as other tools write them, from a field's Gaussians: gsplat's own exporter (an independent
writer of the 3DGS PLY, antimatter15's .splat and SuperSplat's compressed PLY) and nerfstudio's export in its
dataparser frame (x -> s (R x + t), the map kept in `dataparser_transforms.json`): the import's inputs for its
benchmark and its tests.

Convention: `gaussians` are the raw parameters as `SplatField.gaussians` holds them (means, log_scales, quats
w-first, opacity_logits, sh0 (N, 1, 3), shN (N, K, 3)); gsplat and scipy are imported inside the writers.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

FORMATS = {"3dgs-ply": ("ply", "splat.ply"), "compressed-ply": ("ply_compressed", "splat.compressed.ply"),
           "splat": ("splat", "splat.splat")}
# the dataparser map of the nerfstudio variant: a turn about every axis, a shift and a scale, as nerfstudio's
# orientation, centring and scaling make
NERFSTUDIO_EULER_DEGREES = (100.0, -20.0, 35.0)
NERFSTUDIO_TRANSLATION = (0.3, -1.2, 0.5)
NERFSTUDIO_SCALE = 0.37


def write_with_gsplat(gaussians: dict, path: Path, gsplat_format: str) -> None:
    """`gaussians` (raw parameters as the field holds them) written by gsplat's exporter."""
    from gsplat.exporter import export_splats

    g = {name: value.detach().float().cpu() for name, value in gaussians.items()}
    export_splats(g["means"], g["log_scales"], g["quats"], g["opacity_logits"], g["sh0"], g["shN"],
                  format=gsplat_format, save_to=str(path))


def write_nerfstudio_export(gaussians: dict, folder: Path, euler_degrees=NERFSTUDIO_EULER_DEGREES,
                            translation=NERFSTUDIO_TRANSLATION, scale: float = NERFSTUDIO_SCALE) -> tuple[Path, Path]:
    """The splat as nerfstudio exports it, in its dataparser frame x -> scale (R x + t) (rotations composed with
    scipy's, the PLY by gsplat's exporter), and that frame's dataparser_transforms.json; their paths."""
    import torch
    from scipy.spatial.transform import Rotation

    from representations.sh import sh_rotation

    g = {name: value.detach().double().cpu() for name, value in gaussians.items()}
    rotation = Rotation.from_euler("xyz", euler_degrees, degrees=True).as_matrix()
    shift = np.asarray(translation, dtype=np.float64)
    quats = g["quats"].numpy() / np.linalg.norm(g["quats"].numpy(), axis=1, keepdims=True)
    turned = (Rotation.from_matrix(rotation) * Rotation.from_quat(quats[:, [1, 2, 3, 0]])).as_quat()[:, [3, 0, 1, 2]]
    degree = round(math.sqrt(g["shN"].shape[1] + 1)) - 1
    # the colour seen along d in the new frame is the old colour along R^T d
    coefficients = torch.einsum("jk,nkc->njc", sh_rotation(torch.from_numpy(rotation).T, degree),
                                torch.cat([g["sh0"], g["shN"]], dim=1))
    moved = {"means": torch.from_numpy(scale * (g["means"].numpy() @ rotation.T + shift)),
             "log_scales": g["log_scales"] + math.log(scale), "quats": torch.from_numpy(turned),
             "opacity_logits": g["opacity_logits"], "sh0": coefficients[:, :1], "shN": coefficients[:, 1:]}
    ply, transforms = folder / "nerfstudio-splat.ply", folder / "dataparser_transforms.json"
    write_with_gsplat(moved, ply, "ply")
    transforms.write_text(json.dumps({"transform": np.concatenate([rotation, shift[:, None]], 1).tolist(),
                                      "scale": scale}, indent=2))
    return ply, transforms
