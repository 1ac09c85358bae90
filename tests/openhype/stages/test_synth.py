"""The synthetic scene generator: content, formats, consistency of poses, ids, depth and prompts."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from openhype.cli import main
from openhype.core.config import SynthConfig
from openhype.core.data import load_scene
from openhype.core.data.synthetic_info import decode_rle
from openhype.stages.synth import generate_scene
from openhype.stages.synth.annotate import encode_rle


@pytest.fixture(scope="module")
def scene(generated_scene):
    """A synthetic scene of 6 train and 3 test views, 96x72."""
    return generated_scene(seed=3, train_views=6, test_views=3, width=96, height=72, surface_points=4000)


@pytest.fixture(scope="module")
def scene_dir(scene) -> Path:
    return scene.root


def test_files_are_real_formats(scene_dir):
    names = [f"frame_{i:05d}" for i in range(9)]
    for name in names:
        rgb = Image.open(scene_dir / "images" / f"{name}.png")
        assert rgb.mode == "RGB" and rgb.size == (96, 72)
        for level in ("objects", "parts"):
            ids = Image.open(scene_dir / "ids" / level / f"{name}.png")
            assert ids.mode == "I;16" and ids.size == (96, 72)
        assert np.load(scene_dir / "depth" / f"{name}.npy").shape == (72, 96)
    meta = json.loads((scene_dir / "transforms.json").read_text())
    assert {"fl_x", "fl_y", "cx", "cy", "w", "h", "frames", "train_filenames", "test_filenames"} <= set(meta)
    assert len(meta["train_filenames"]) == 6 and len(meta["test_filenames"]) == 3
    assert not set(meta["train_filenames"]) & set(meta["test_filenames"])
    for stem in ("cameras", "images", "points3D"):
        assert (scene_dir / "sparse" / "0" / f"{stem}.txt").is_file()
    assert sorted(p.stem for p in (scene_dir / "annotations").glob("*.json")) == names[6:]


def test_tree_classes_parts_labels_and_groups(scene):
    info = scene.synthetic
    classes = {o.class_name: [p.name for p in o.parts] for o in info.objects}
    assert classes["table"] == ["top", "legs"]
    assert classes["chair"] == ["seat", "backrest", "legs"]
    assert classes["lamp"] == ["base", "pole", "shade"]
    assert classes["shelf"] == ["boards", "books"]
    assert classes["mug"] == ["body", "handle"]
    assert classes["laptop"] == ["screen", "keyboard"]
    labels = {o.label for o in info.objects}
    assert {"table", "red chair", "blue chair", "yellow mug", "green mug", "laptop", "lamp", "shelf"} == labels
    assert info.object(2).parts[2].label == "legs of the red chair"
    assert [o.id for o in info.objects] == list(range(1, 9))
    part_ids = [p.id for p in info.parts]
    assert part_ids == list(range(1, len(part_ids) + 1))
    assert all(info.part(p.id).object_id == o.id for o in info.objects for p in o.parts)
    dining = next(g for g in info.groups if g.name == "dining set")
    assert {info.object(i).class_name for i in dining.object_ids} == {"table", "chair"}
    for group in info.groups:
        assert all(info.object(i).group_id == group.id for i in group.object_ids)


def test_transforms_and_colmap_give_the_same_cameras(scene_dir, scene):
    colmap = load_scene(scene_dir / "sparse" / "0")
    assert scene.source == "synthetic" and colmap.source == "colmap"
    assert len(colmap.frames) == len(scene.frames) == 9
    for frame in scene.frames:
        other = colmap.frame(frame.name)
        assert other.image_path.resolve() == frame.image_path.resolve()
        a, b = frame.camera, other.camera
        assert np.allclose([a.fx, a.fy, a.cx, a.cy], [b.fx, b.fy, b.cx, b.cy], atol=1e-5)
        assert (a.width, a.height) == (b.width, b.height)
        assert (a.camera_to_world - b.camera_to_world).abs().max().item() < 1e-5
    assert np.allclose(scene.points, colmap.points, atol=1e-5)
    assert np.allclose(scene.colors, colmap.colors, atol=1e-6)


@pytest.mark.parametrize("through", ["transforms", "colmap"])
def test_part_anchors_project_into_their_id_masks(scene_dir, scene, through):
    """Each part's surface anchor, projected with each loaded camera, lands on that part's pixels
    wherever the depth test says it is not occluded."""
    loaded = scene if through == "transforms" else load_scene(scene_dir / "sparse" / "0")
    info = scene.synthetic
    seen = {part.id: 0 for part in info.parts}
    for frame in loaded.frames:
        camera = frame.camera
        _, part_ids = info.load_ids(frame)
        depth = info.load_depth(frame)
        w2c = camera.world_to_camera.numpy().astype(np.float64)
        for part in info.parts:
            x, y, z = w2c[:3, :3] @ np.asarray(part.anchor) + w2c[:3, 3]
            if z <= 0.05:
                continue
            col, row = int(np.floor(camera.fx * x / z + camera.cx)), int(np.floor(camera.fy * y / z + camera.cy))
            if not (0 <= col < camera.width and 0 <= row < camera.height):
                continue
            if abs(depth[row, col] - z) > 0.003 + 0.003 * z:  # occluded (or seen edge-on)
                continue
            assert part_ids[row, col] == part.id, (frame.name, part.label)
            seen[part.id] += 1
    # The check must have bitten: most parts were tested in some view of this 9-view scene.
    assert sum(seen.values()) >= 25, seen
    assert sum(count > 0 for count in seen.values()) >= 14, seen


def test_depth_matches_geometry_of_the_id_maps(scene):
    info = scene.synthetic
    for frame in scene.frames:
        object_ids, part_ids = info.load_ids(frame)
        depth = info.load_depth(frame)
        assert np.isfinite(depth).all() and (depth > 0).all()  # a closed room: every ray hits
        # A part id always belongs to the object id of the same pixel.
        parts = part_ids[part_ids > 0]
        owners = np.array([info.part(int(p)).object_id for p in np.unique(parts)])
        for part_id, owner in zip(np.unique(parts), owners):
            assert (object_ids[part_ids == part_id] == owner).all()
        assert ((part_ids == 0) == (object_ids == 0)).all()


def test_annotations_list_visible_prompts_with_masks_and_boxes(scene):
    info = scene.synthetic
    min_pixels = info.min_prompt_pixels
    assert min_pixels == max(4, round(0.001 * 96 * 72))
    total = 0
    for frame in scene.split("test"):
        object_ids, part_ids = info.load_ids(frame)
        prompts = info.annotations(frame)
        listed = {(p.kind, p.object_id, p.part_id) for p in prompts}
        for entry in info.objects:
            visible = (object_ids == entry.id).sum() >= min_pixels
            assert (("object", entry.id, None) in listed) == visible
            for part in entry.parts:
                assert (("part", entry.id, part.id) in listed) == ((part_ids == part.id).sum() >= min_pixels)
        for prompt in prompts:
            expected = object_ids == prompt.object_id if prompt.kind == "object" else part_ids == prompt.part_id
            assert (prompt.mask == expected).all()
            rows, cols = np.nonzero(prompt.mask)
            assert prompt.box == (cols.min(), rows.min(), cols.max(), rows.max())
            if prompt.kind == "part":
                part = info.part(prompt.part_id)
                assert prompt.prompt == part.label == f"{part.name} of the {info.object(part.object_id).label}"
            else:
                assert prompt.prompt == info.object(prompt.object_id).label
        total += len(prompts)
    assert total >= 10
    assert info.annotations(scene.split("train")[0]) == []


def test_surfaces_are_textured_and_points_carry_their_colours(scene):
    info = scene.synthetic
    frame = scene.split("train")[0]
    image = scene.load_image(frame).astype(np.float64)
    object_ids, part_ids = info.load_ids(frame)
    floor = image[object_ids == 0]
    assert floor.std(axis=0).max() > 10.0  # checker floor and plaster walls are not flat
    largest = np.bincount(part_ids[part_ids > 0]).argmax()
    assert image[part_ids == largest].std(axis=0).max() > 3.0
    assert 2000 <= len(scene.points) <= 6000
    assert scene.colors.min() >= 0.0 and scene.colors.max() <= 1.0
    init = scene.scene_init()
    assert (init.points.min(0).values >= init.bounds_min).all() and (init.points.max(0).values <= init.bounds_max).all()


def test_test_cameras_differ_from_training_cameras(scene):
    train = np.stack([f.camera.camera_to_world[:3, 3].numpy() for f in scene.split("train")])
    test = np.stack([f.camera.camera_to_world[:3, 3].numpy() for f in scene.split("test")])
    distances = np.linalg.norm(train[:, None] - test[None], axis=-1)
    assert distances.min() > 0.1
    heights = np.concatenate([train[:, 2], test[:, 2]])
    assert heights.max() - heights.min() > 0.3  # varied heights
    assert (np.abs(train[:, :2]).max(axis=1) < 3.0).all()  # inside the room


def test_same_seed_same_scene_other_seed_other_views(tmp_path):
    config = SynthConfig(seed=5, train_views=2, test_views=1, width=32, height=24, surface_points=500)
    generate_scene(tmp_path / "a", config, progress=False)
    generate_scene(tmp_path / "b", config, progress=False)
    other = SynthConfig(seed=6, train_views=2, test_views=1, width=32, height=24, surface_points=500)
    generate_scene(tmp_path / "c", other, progress=False)
    image = "images/frame_00000.png"
    a, b, c = (np.asarray(Image.open(tmp_path / d / image)) for d in "abc")
    assert (a == b).all() and not (a == c).all()


def test_rle_round_trip():
    rng = np.random.default_rng(0)
    for shape in [(5, 7), (1, 1), (4, 3)]:
        for share in (0.0, 0.5, 1.0):
            mask = rng.random(shape) < share
            assert (decode_rle(encode_rle(mask)) == mask).all()


def test_cli_synth_writes_a_scene_and_rejects_bad_settings(tmp_path, capsys):
    out = tmp_path / "scene"
    assert main(["synth", str(out), "--train-views", "2", "--test-views", "1", "--width", "32",
                 "--height", "24", "--set", "synth.surface_points=300", "--quiet"]) == 0
    assert load_scene(out).source == "synthetic"
    bad = tmp_path / "bad"
    assert main(["synth", str(bad), "--width", "4", "--quiet"]) == 2
    assert "synth.width" in capsys.readouterr().err
    assert not bad.exists() and not list(tmp_path.glob(".bad*"))
    precious = tmp_path / "precious"
    precious.mkdir()
    (precious / "notes.txt").write_text("keep me")
    assert main(["synth", str(precious), "--train-views", "1", "--test-views", "1", "--quiet"]) == 2
    assert "refusing to overwrite" in capsys.readouterr().err
    assert [p.name for p in precious.iterdir()] == ["notes.txt"]
