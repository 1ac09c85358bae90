"""`load_scene(path)`: detect the format of a scene folder and load it.

Detection order: a path to a `.json` file is a nerfstudio transforms file; a folder with a
`scene.json` of the synthetic format is a synthetic scene (its nerfstudio files, plus ids and
prompts); a folder with `transforms.json` is nerfstudio; otherwise a COLMAP model in `sparse/0`,
`sparse` or the folder itself.
"""

from __future__ import annotations

from pathlib import Path

from openhype.core.data import colmap, nerfstudio
from openhype.core.data.scene import Scene
from openhype.core.data.synthetic_info import is_synthetic, load_synthetic_info
from openhype.core.errors import InputError


def load_scene(path: str | Path, check_images: bool = True) -> Scene:
    """The scene at `path`. With `check_images`, every image is checked now (exists, readable,
    size matches its camera), so bad input stops before any work starts."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: scene not found")
    if path.is_file():
        if path.suffix != ".json":
            raise InputError(f"{path}: expected a scene folder or a transforms.json file")
        frames, points, colors = nerfstudio.load_transforms(path, check_images)
        return Scene(path.parent, "nerfstudio", frames, points, colors)
    if is_synthetic(path):
        info = load_synthetic_info(path)
        frames, points, colors = nerfstudio.load_transforms(path / "transforms.json", check_images)
        return Scene(path, "synthetic", frames, points, colors, synthetic=info)
    if (path / "transforms.json").is_file():
        frames, points, colors = nerfstudio.load_transforms(path / "transforms.json", check_images)
        return Scene(path, "nerfstudio", frames, points, colors)
    model = colmap.find_model(path)
    if model is None:
        for folder in (path / "sparse" / "0", path / "sparse"):
            if folder.is_dir():
                raise InputError(f"{folder}: empty COLMAP folder (no cameras.bin or cameras.txt)")
        raise InputError(f"{path}: no scene found (expected transforms.json, a synthetic scene.json, "
                         "or a COLMAP model in sparse/0, sparse or the folder itself)")
    frames, points, colors = colmap.load_colmap(model, check_images)
    return Scene(path, "colmap", frames, points, colors)
