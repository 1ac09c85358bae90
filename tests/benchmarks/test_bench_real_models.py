"""bench_real_models: a random-weight SAM checkpoint loaded by the product's own path, its masks and OpenCLIP's
features measured per image; the first frames of a transforms.json scene; the table."""

import json

import pytest

from benchmarks.bench_real_models import first_frames, in_own_process, random_sam_checkpoint, summary, table
from openhype.core.config import SynthConfig
from openhype.core.errors import InputError


@pytest.mark.slow
def test_vit_b_with_random_weights_is_measured_through_the_products_loaders(tmp_path):
    from openhype.stages.synth.generate import generate_scene

    scene = tmp_path / "scene"
    generate_scene(scene, SynthConfig(train_views=2, test_views=1, width=64, height=48), progress=False)
    checkpoint = random_sam_checkpoint(tmp_path / "checkpoints", "vit_b")
    stamp = checkpoint.stat().st_mtime_ns
    assert random_sam_checkpoint(tmp_path / "checkpoints", "vit_b").stat().st_mtime_ns == stamp  # written once
    measured = in_own_process(str(scene), str(checkpoint), "vit_b", 1, 4)
    assert measured["model_type"] == "vit_b" and measured["points_per_side"] == 4 and len(measured["images"]) == 1
    row = measured["images"][0]
    assert (row["width"], row["height"]) == (64, 48)
    assert row["masks"] >= row["kept"] > 0 and row["sam_s"] > 0 and row["openclip_s"] > 0
    # ViT-B's weights alone are 0.35 GiB: a peak below that was not the model's process
    assert measured["peak_gib"] > 0.35
    s = summary(measured)
    assert s["openclip_s_per_mask"] == pytest.approx(row["openclip_s"] / row["kept"])
    assert s["openclip_s_at_sa1b"] == pytest.approx(100 * s["openclip_s_per_mask"])
    text = table({"cpu": "a CPU", "threads": "1", "scene": str(scene), "models": {"vit_b": {**measured, "summary": s}}})
    assert "CPU: a CPU" in text and "| vit_b | 64x48 | 4^2 |" in text


def test_the_first_frames_with_an_image_make_a_scene_of_their_own(tmp_path):
    scene = tmp_path / "capture"
    (scene / "images").mkdir(parents=True)
    for name in ("a", "c", "d"):
        (scene / "images" / f"{name}.jpg").write_bytes(b"")
    frames = [{"file_path": f"images/{name}.jpg", "transform_matrix": [[1, 0, 0, 0]] * 4} for name in "abcd"]
    (scene / "transforms.json").write_text(json.dumps({"fl_x": 10, "frames": frames, "train_filenames": ["x"]}))
    subset = first_frames(scene, 2, tmp_path / "first2")
    meta = json.loads((subset / "transforms.json").read_text())
    assert [frame["file_path"] for frame in meta["frames"]] == ["images/a.jpg", "images/c.jpg"]
    assert meta["fl_x"] == 10 and "train_filenames" not in meta
    assert (subset / "images").resolve() == (scene / "images").resolve()
    with pytest.raises(InputError, match="--preprocess-images: .*transforms.json: not found"):
        first_frames(tmp_path / "first2" / "images", 2, tmp_path / "other")


def test_the_table_gives_each_preprocess_run_its_masks_seconds_per_image_and_exit():
    runs = [{"executor": "local", "workers": 1, "seconds": 120.0, "peak_gib": 3.5, "exit": 0, "images": 8,
             "masks_per_image": 1.5},
            {"executor": "ray", "workers": 2, "seconds": None, "peak_gib": None, "exit": 2, "images": 0,
             "masks_per_image": None}]
    text = table({"cpu": "a CPU", "threads": "2", "scene": "fox", "models": {}, "preprocess": {"vit_h": runs}})
    lines = text.splitlines()
    assert lines[0] == "CPU: a CPU, OMP_NUM_THREADS=2, scene fox"
    assert "| vit_h | 8 | 1.5 | local | 120 | 15.0 | 3.50 GiB | 0 |" in lines
    assert "| vit_h |  |  | ray --workers 2 |  |  |  | 2 |" in lines
