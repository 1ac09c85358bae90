"""What the project's synthetic scenes know beyond images and cameras: the tree, ids, depth, prompts.

Convention: the scene tree is `openhype.core.data.synthetic_schema`'s; 0 in an id map is the room
(floor, walls, ceiling) or nothing. Id maps are 16-bit PNGs, depth is `.npy` z-depth (OpenCV camera
z, inf where no hit). Labels: objects "[OBJ]" ("red chair", colour only where a class has several
instances), parts "[PART] of the [OBJ]" ("legs of the red chair"). Boxes are inclusive pixel bounds
(x0, y0, x1, y1); annotation masks are COCO uncompressed RLE in the files.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
from PIL import Image

from openhype.core.data.frame import Frame
from openhype.core.data.synthetic_schema import SCENE_FORMAT, GroupInfo, ObjectInfo, PartInfo, parse_scene_json
from openhype.core.errors import InputError


@dataclasses.dataclass(frozen=True)
class PromptAnnotation:
    prompt: str
    kind: str  # "object" | "part"
    object_id: int
    part_id: int | None
    mask: np.ndarray  # (H, W) bool
    box: tuple[int, int, int, int]  # inclusive (x0, y0, x1, y1)


def decode_rle(rle: dict) -> np.ndarray:
    """(H, W) bool mask of a COCO uncompressed RLE (column-major runs, zeros first)."""
    height, width = (int(v) for v in rle["size"])
    counts = np.asarray(rle["counts"], dtype=np.int64)
    if counts.sum() != height * width or (counts < 0).any():
        raise ValueError(f"RLE counts sum to {counts.sum()}, expected {height * width}")
    values = np.arange(len(counts)) % 2 == 1
    return np.repeat(values, counts).reshape((width, height)).T


@dataclasses.dataclass
class SyntheticInfo:
    root: Path
    objects: list[ObjectInfo]
    groups: list[GroupInfo]
    min_prompt_pixels: int
    paths: dict[str, str]  # "objects" | "parts" | "depth" | "annotations" -> template with {name}

    def object(self, object_id: int) -> ObjectInfo:
        for entry in self.objects:
            if entry.id == object_id:
                return entry
        raise KeyError(f"no object with id {object_id}")

    def part(self, part_id: int) -> PartInfo:
        """The part with `part_id` (its `object_id` names its object)."""
        for entry in self.objects:
            for part in entry.parts:
                if part.id == part_id:
                    return part
        raise KeyError(f"no part with id {part_id}")

    @property
    def parts(self) -> list[PartInfo]:
        return [part for entry in self.objects for part in entry.parts]

    def group(self, group_id: int) -> GroupInfo:
        for group in self.groups:
            if group.id == group_id:
                return group
        raise KeyError(f"no group with id {group_id}")

    def _path(self, key: str, frame: Frame) -> Path:
        return self.root / self.paths[key].format(name=frame.name)

    def _id_map(self, key: str, frame: Frame) -> np.ndarray:
        path = self._path(key, frame)
        if not path.is_file():
            raise InputError(f"{path}: id map not found")
        try:
            with Image.open(path) as image:
                ids = np.asarray(image).astype(np.int32)
        except (OSError, SyntaxError, ValueError) as error:
            raise InputError(f"{path}: not a readable id map ({error})") from None
        if ids.shape != (frame.camera.height, frame.camera.width):
            raise InputError(f"{path}: id map is {ids.shape[1]}x{ids.shape[0]}, its camera says "
                             f"{frame.camera.width}x{frame.camera.height}")
        return ids

    def load_ids(self, frame: Frame) -> tuple[np.ndarray, np.ndarray]:
        """(object_ids, part_ids), each (H, W) int32, 0 = room or nothing."""
        return self._id_map("objects", frame), self._id_map("parts", frame)

    def load_depth(self, frame: Frame) -> np.ndarray:
        """(H, W) float32 ray-cast z-depth, inf where no hit."""
        path = self._path("depth", frame)
        try:
            depth = np.load(path).astype(np.float32)
        except FileNotFoundError:
            raise InputError(f"{path}: depth map not found") from None
        except (OSError, ValueError) as error:
            raise InputError(f"{path}: not a readable depth map ({error})") from None
        if depth.shape != (frame.camera.height, frame.camera.width):
            raise InputError(f"{path}: depth map has shape {depth.shape}")
        return depth

    def annotations(self, frame: Frame) -> list[PromptAnnotation]:
        """The prompts visible in a test frame (none for a training frame)."""
        if frame.split != "test":
            return []
        path = self._path("annotations", frame)
        if not path.is_file():
            raise InputError(f"{path}: annotation file not found")
        try:
            data = json.loads(path.read_text())
            prompts = []
            for item in data["prompts"]:
                mask = decode_rle(item["mask"])
                if mask.shape != (frame.camera.height, frame.camera.width):
                    raise ValueError(f"mask of {item['prompt']!r} has shape {mask.shape}")
                if item["kind"] not in ("object", "part"):
                    raise ValueError(f"kind {item['kind']!r}")
                part_id = None if item["part_id"] is None else int(item["part_id"])
                prompts.append(PromptAnnotation(str(item["prompt"]), item["kind"], int(item["object_id"]),
                                                part_id, mask, tuple(int(v) for v in item["box"])))
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
            raise InputError(f"{path}: malformed annotation file ({error!r})") from None
        return prompts


def load_synthetic_info(root: Path) -> SyntheticInfo:
    """Read `root/scene.json`; `InputError` naming the file if it is malformed."""
    path = root / "scene.json"
    try:
        objects, groups, paths, min_pixels = parse_scene_json(json.loads(path.read_text()))
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError, AttributeError) as error:
        raise InputError(f"{path}: malformed synthetic scene description ({error!r})") from None
    return SyntheticInfo(root, objects, groups, min_pixels, paths)


def is_synthetic(root: Path) -> bool:
    """Whether `root` holds a scene.json of the project's synthetic format."""
    path = root / "scene.json"
    if not path.is_file():
        return False
    try:
        return json.loads(path.read_text()).get("format") == SCENE_FORMAT
    except (json.JSONDecodeError, UnicodeDecodeError, AttributeError):
        return False
