"""Generate a synthetic scene directory: render every view and write every file.

Layout of a scene directory `OUT/` (frame names `frame_00000` ..., training frames first):
    transforms.json              nerfstudio: intrinsics, OpenGL c2w, train/val/test file lists, ply_file_path
    images/NAME.png              RGB, 8-bit
    ids/objects/NAME.png         object id per pixel, 16-bit (0 = room)
    ids/parts/NAME.png           part id per pixel, 16-bit (0 = room)
    depth/NAME.npy               ray-cast z-depth, float32, inf where nothing is hit
    sparse/0/{cameras,images,points3D}.txt   COLMAP text model of the same cameras and surface points
    points3D.ply                 the same surface points with colours
    scene.json                   the tree group -> object -> part, labels, colours, part anchors
    annotations/NAME.json        test frames: prompts with kind, ids, pixel count, box and RLE mask
    labels/lerf-ovs/NAME.json    the same test prompts as LERF-OVS label files (LangSplat's layout)
    labels/scannetpp/NAME.json   ... and as the OpenHype release's ScanNet++ label files (+ masks/NAME/*.png)
The directory is filled in a temporary sibling and renamed at the end (nothing half-written).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from openhype.core.atomic import atomic_dir
from openhype.core.config import SynthConfig
from openhype.core.data.synthetic_info import decode_rle
from openhype.core.data.synthetic_schema import ID_MAP_PATHS, LABEL_FOLDERS, scene_json
from openhype.core.errors import InputError
from openhype.core.labels import LabelledFrame, LabelledPrompt, write_lerf_ovs, write_scannetpp
from openhype.core.progress import progress_bar
from openhype.stages.synth import writers
from openhype.stages.synth.annotate import view_prompts
from openhype.stages.synth.cameras import make_cameras
from openhype.stages.synth.layout import ROOM_HALF_X, ROOM_HALF_Y, ROOM_HEIGHT, default_layout
from openhype.stages.synth.model import SceneModel, build_model
from openhype.stages.synth.points import part_anchor, surface_points
from openhype.stages.synth.render import Renderer


def check_config(config: SynthConfig) -> None:
    """Raise `InputError` naming the field of an unusable setting."""
    checks = [
        (config.train_views >= 1, "synth.train_views must be at least 1"),
        (config.test_views >= 1, "synth.test_views must be at least 1"),
        (config.train_views + config.test_views <= 99999, "synth: at most 99999 views"),
        (16 <= config.width <= 4096, "synth.width must be between 16 and 4096"),
        (16 <= config.height <= 4096, "synth.height must be between 16 and 4096"),
        (10.0 <= config.horizontal_fov_deg <= 150.0, "synth.horizontal_fov_deg must be in [10, 150]"),
        (config.surface_points >= 100, "synth.surface_points must be at least 100"),
        (0.0 < config.object_point_share < 1.0, "synth.object_point_share must be in (0, 1)"),
        (0.0 < config.min_prompt_area < 1.0, "synth.min_prompt_area must be in (0, 1)"),
    ]
    for ok, message in checks:
        if not ok:
            raise InputError(message)


def min_prompt_pixels(config: SynthConfig) -> int:
    """The minimum pixel count of a listed prompt: a fixed share of the image (28 px at 192x144)."""
    return max(4, int(round(config.min_prompt_area * config.width * config.height)))


def generate_scene(out: str | Path, config: SynthConfig, progress: bool = True) -> dict:
    """Write the scene of `config` to `out` (replacing an earlier synthetic scene there).
    Returns a summary: views, objects, parts, points, prompts, seconds."""
    check_config(config)
    out = Path(out)
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not (out / "scene.json").exists())):
        raise InputError(f"{out}: exists and is not a synthetic scene; refusing to overwrite it")
    start = time.perf_counter()
    model = build_model(default_layout(config.seed))
    renderer = Renderer(model)
    train, test = make_cameras(config.train_views, config.test_views, config.width, config.height,
                               config.horizontal_fov_deg, config.seed)
    cameras = train + test
    split = ["train"] * len(train) + ["test"] * len(test)
    names = [f"frame_{index:05d}" for index in range(len(cameras))]
    rng = np.random.default_rng(config.seed + 7)
    interior = (np.array([-ROOM_HALF_X, -ROOM_HALF_Y, 0.0]), np.array([ROOM_HALF_X, ROOM_HALF_Y, ROOM_HEIGHT]))
    points, colors = surface_points(model, renderer, config.surface_points, config.object_point_share,
                                    interior, rng)
    min_pixels = min_prompt_pixels(config)
    prompt_count = 0
    labelled = []  # the test views' prompts, also written as LERF-OVS and ScanNet++ label files
    pictures = {}  # their images, written beside the LERF-OVS files (LangSplat's evaluation draws on them)
    with atomic_dir(out) as folder:
        for name, camera, role in progress_bar(list(zip(names, cameras, split)), desc="synth: rendering",
                                               enabled=progress, unit="view"):
            view = renderer.render(camera)
            writers.write_rgb_png(folder / "images" / f"{name}.png", view.rgb)
            writers.write_id_png(folder / ID_MAP_PATHS["objects"].format(name=name), view.object_ids)
            writers.write_id_png(folder / ID_MAP_PATHS["parts"].format(name=name), view.part_ids)
            writers.write_depth(folder / ID_MAP_PATHS["depth"].format(name=name), view.depth)
            if role == "test":
                prompts = view_prompts(model, view.object_ids, view.part_ids, min_pixels)
                prompt_count += len(prompts)
                writers.write_json(folder / ID_MAP_PATHS["annotations"].format(name=name),
                                   {"frame": name, "width": camera.width, "height": camera.height,
                                    "min_pixels": min_pixels, "prompts": prompts})
                if prompts:
                    labelled.append(labelled_frame(name, camera, prompts))
                    pictures[name] = view.rgb
        image_paths = [f"images/{name}.png" for name in names]
        writers.write_transforms(folder / "transforms.json", cameras, image_paths, split, "points3D.ply")
        writers.write_colmap_text(folder / "sparse" / "0", cameras, [f"{n}.png" for n in names],
                                  points, colors)
        writers.write_points_ply(folder / "points3D.ply", points, colors)
        writers.write_json(folder / "scene.json", scene_description(model, renderer, config, min_pixels))
        # named as LangSplat's evaluation reads them: frame_N.jpg is image N of the scene's, counted from 1
        numbers = {name: place + 1 for place, name in enumerate(sorted(names))}
        write_lerf_ovs(folder / LABEL_FOLDERS["lerf-ovs"], labelled, numbers=numbers, images=pictures)
        write_scannetpp(folder / LABEL_FOLDERS["scannetpp"], labelled)
    seconds = time.perf_counter() - start
    return {"views": len(cameras), "objects": len(model.objects),
            "parts": sum(len(o.parts) for o in model.objects), "points": len(points),
            "prompts": prompt_count, "seconds": seconds}


def labelled_frame(name: str, camera, prompts: list[dict]) -> LabelledFrame:
    """A test view's prompts as label-file frames (masks and boxes as annotated)."""
    labelled = [LabelledPrompt(p["prompt"], p["kind"], decode_rle(p["mask"]), (tuple(p["box"]),)) for p in prompts]
    intrinsics = {"fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy}
    return LabelledFrame(name, f"{name}.png", camera.height, camera.width, tuple(labelled),
                         camera={**intrinsics, "camera_to_world": camera.camera_to_world.tolist()})


def scene_description(model: SceneModel, renderer: Renderer, config: SynthConfig, min_pixels: int) -> dict:
    """scene.json (`openhype.core.data.synthetic_schema`): the tree with labels, colours, part anchors and boxes."""
    objects = []
    for entry in model.objects:
        parts = []
        for part in entry.parts:
            vertices = np.concatenate([p.mesh.vertices for p in model.part_pieces(part.id)])
            parts.append(dataclasses.replace(part, anchor=tuple(part_anchor(model, renderer, part.id)),
                                             bounds_min=tuple(vertices.min(axis=0)),
                                             bounds_max=tuple(vertices.max(axis=0))))
        objects.append(dataclasses.replace(entry, parts=parts))
    extras = {"config": dataclasses.asdict(config),
              "room": {"half_x": ROOM_HALF_X, "half_y": ROOM_HALF_Y, "height": ROOM_HEIGHT, "id": 0}}
    return scene_json(objects, model.groups, min_pixels, extras)
