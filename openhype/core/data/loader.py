"""`load_scene(path)`: detect the format of a scene folder and load it.

Detection order: a path to a `.json` file is a nerfstudio transforms file; a folder with a
`scene.json` of the synthetic format is a synthetic scene (its nerfstudio files, plus ids and
prompts); a folder with `transforms.json` is nerfstudio; otherwise a COLMAP model in `sparse/0`,
`sparse` or the folder itself. `downscale_factor` N reads nerfstudio's `images_N` folders, or resizes on read
without them (not for the synthetic format, whose id maps and depth exist at one size).
"""

from __future__ import annotations

from pathlib import Path

from openhype.core.data import colmap, nerfstudio
from openhype.core.data.scene import Scene
from openhype.core.data.synthetic_info import is_synthetic, load_synthetic_info
from openhype.core.errors import InputError


def load_scene(path: str | Path, check_images: bool = True, downscale_factor: int = 1) -> Scene:
    """The scene at `path`. With `check_images`, every image is checked now (exists, readable,
    size matches its camera), so bad input stops before any work starts."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: scene not found")
    if isinstance(downscale_factor, bool) or not isinstance(downscale_factor, int) or downscale_factor < 1:
        raise InputError(f"downscale factor must be a positive integer, got {downscale_factor!r}")
    if path.is_file():
        if path.suffix != ".json":
            raise InputError(f"{path}: expected a scene folder or a transforms.json file")
        frames, points, colors, missing = nerfstudio.load_transforms(path, check_images, downscale_factor)
        return Scene(path.parent, "nerfstudio", frames, points, colors, missing=missing,
                     downscale_factor=downscale_factor)
    if is_synthetic(path):
        if downscale_factor != 1:
            raise InputError(f"{path}: a synthetic scene has one size; downscale factor {downscale_factor} "
                             "does not apply")
        info = load_synthetic_info(path)
        frames, points, colors, _ = nerfstudio.load_transforms(path / "transforms.json", check_images,
                                                               skip_missing=False)
        return Scene(path, "synthetic", frames, points, colors, synthetic=info)
    if (path / "transforms.json").is_file():
        frames, points, colors, missing = nerfstudio.load_transforms(path / "transforms.json", check_images,
                                                                     downscale_factor)
        return Scene(path, "nerfstudio", frames, points, colors, missing=missing, downscale_factor=downscale_factor)
    model = colmap.find_model(path)
    if model is None:
        for folder in (path / "sparse" / "0", path / "sparse"):
            if folder.is_dir():
                raise InputError(f"{folder}: empty COLMAP folder (no cameras.bin or cameras.txt)")
        raise InputError(f"{path}: no scene found (expected transforms.json, a synthetic scene.json, "
                         "or a COLMAP model in sparse/0, sparse or the folder itself)")
    frames, points, colors = colmap.load_colmap(model, check_images, downscale_factor)
    return Scene(path, "colmap", frames, points, colors, downscale_factor=downscale_factor)
