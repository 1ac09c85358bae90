"""Mask generators: MaskSet, the classical segmenter, SAM (tiny random model), ground truth."""

import functools

import numpy as np
import pytest
import torch

from openhype.core.config import PreprocessConfig
from openhype.core.errors import InputError
from openhype.core.mask_tree import build_hierarchy
from openhype.stages.masks import MaskSet, build_mask_generator, drop_small
from openhype.stages.masks.classical import ClassicalMasks
from openhype.stages.masks.sam import SamMasks, load_sam, masks_from_sam_records


def drawn_image():
    """A room-like picture: wall, floor, two objects each with a differently coloured part."""
    rng = np.random.default_rng(0)
    image = np.full((72, 96, 3), 200, np.uint8)
    image[40:] = (120, 100, 80)
    image[20:50, 10:40] = (200, 30, 30)
    image[22:30, 12:38] = (150, 20, 20)
    image[20:60, 55:90] = (30, 30, 200)
    image[25:35, 60:85] = (70, 70, 235)
    return np.clip(image + rng.normal(0, 5, image.shape), 0, 255).astype(np.uint8)


def tree_depth(hierarchy):
    def depth(k):
        return 1 + (depth(hierarchy.tree.parents[k][0]) if hierarchy.tree.parents[k] else 0)
    return max(depth(k) for k in range(len(hierarchy.masks)))


def test_mask_set_checks_metadata_and_subsets_in_step():
    masks = np.zeros((2, 4, 5), dtype=bool)
    mask_set = MaskSet(masks, levels=("part", "object"), region_ids=[3, 1], descriptions=("a", "b"))
    sub = mask_set.subset(np.array([False, True]))
    assert len(sub) == 1 and sub.levels == ("object",) and sub.region_ids.tolist() == [1]
    assert sub.descriptions == ("b",) and mask_set.shape == (4, 5) and mask_set.described
    assert MaskSet(masks).levels == ("unknown", "unknown") and not MaskSet(masks).described
    with pytest.raises(InputError, match="levels has 1 entries for 2 masks"):
        MaskSet(masks, levels=("part",))
    with pytest.raises(InputError, match="unknown level"):
        MaskSet(masks, levels=("part", "thing"))
    with pytest.raises(InputError, match=r"\(N, H, W\)"):
        MaskSet(np.zeros((4, 5), dtype=bool))


def test_classical_levels_are_nested_by_construction():
    generator = ClassicalMasks(min_pixels=1)
    maps = generator.label_maps(drawn_image())
    assert len(maps) >= 3
    for finer, coarser in zip(maps, maps[1:]):
        # Every finer region lies inside exactly one coarser region.
        for value in np.unique(finer):
            assert len(np.unique(coarser[finer == value])) == 1
        assert len(np.unique(coarser)) <= len(np.unique(finer))


def test_classical_masks_give_a_three_level_tree_on_a_drawn_image():
    masks = ClassicalMasks().generate(drawn_image())
    assert len(masks) >= 3 and masks.masks.shape[1:] == (72, 96)
    assert tree_depth(build_hierarchy(masks.masks)) >= 3


def test_classical_rejects_a_bad_image():
    with pytest.raises(InputError, match=r"\(H, W, 3\)"):
        ClassicalMasks().generate(np.zeros((10, 10), np.uint8))
    with pytest.raises(InputError, match="uint8"):
        ClassicalMasks().generate(np.zeros((10, 10, 3), np.float32))


def test_sam_without_checkpoint_or_with_a_bad_one_is_a_clear_error(tmp_path):
    with pytest.raises(InputError, match="preprocess.sam_checkpoint: --masks sam needs a SAM checkpoint"):
        build_mask_generator(PreprocessConfig(masks="sam"))
    with pytest.raises(InputError, match="no such file"):
        load_sam(tmp_path / "missing.pth")
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="not a vit_b SAM checkpoint"):
        load_sam(junk, "vit_b")
    with pytest.raises(InputError, match="sam_model_type"):
        load_sam(junk, "vit_x")


def tiny_sam():
    """A randomly initialised SAM of the real architecture, 64 px input, 32-d embeddings."""
    from segment_anything.modeling import ImageEncoderViT, MaskDecoder, PromptEncoder, Sam, TwoWayTransformer

    torch.manual_seed(0)
    size, patch, dim = 64, 16, 32
    encoder = ImageEncoderViT(img_size=size, patch_size=patch, embed_dim=dim, depth=1, num_heads=2,
                              mlp_ratio=2, out_chans=dim, qkv_bias=True, window_size=0,
                              norm_layer=functools.partial(torch.nn.LayerNorm, eps=1e-6))
    prompts = PromptEncoder(embed_dim=dim, image_embedding_size=(size // patch, size // patch),
                            input_image_size=(size, size), mask_in_chans=4)
    decoder = MaskDecoder(num_multimask_outputs=3, transformer_dim=dim, iou_head_depth=1,
                          iou_head_hidden_dim=16,
                          transformer=TwoWayTransformer(depth=1, embedding_dim=dim, mlp_dim=64, num_heads=2))
    return Sam(image_encoder=encoder, prompt_encoder=prompts, mask_decoder=decoder).eval()


def test_sam_generator_runs_the_real_automatic_mask_path_with_a_tiny_model():
    # Random weights predict poor masks; open the quality filters so some come through.
    generator = SamMasks(tiny_sam(), min_pixels=5, points_per_side=4, pred_iou_thresh=-100.0,
                         stability_score_thresh=0.0)
    image = drawn_image()
    masks = generator.generate(image)
    assert len(masks) > 0 and masks.masks.dtype == bool and masks.shape == image.shape[:2]
    assert (masks.masks.reshape(len(masks), -1).sum(axis=1) >= 5).all()
    assert generator.settings()["points_per_side"] == 4


def test_the_sam_settings_reach_the_automatic_mask_generator(monkeypatch):
    # the checkpoint's loading is the one part replaced: the tiny model has no registry type
    monkeypatch.setattr("openhype.stages.masks.sam.load_sam", lambda *args, **kwargs: tiny_sam())
    opened = build_mask_generator(PreprocessConfig(masks="sam", sam_checkpoint="sam.pth", sam_points_per_side=4,
                                                   sam_pred_iou_thresh=-100.0, sam_stability_score_thresh=0.0,
                                                   min_mask_pixels=5))
    assert {key: opened.settings()[key] for key in ("points_per_side", "pred_iou_thresh", "stability_score_thresh")} \
        == {"points_per_side": 4, "pred_iou_thresh": -100.0, "stability_score_thresh": 0.0}
    assert len(opened._generator.point_grids[0]) == 16
    assert len(opened.generate(drawn_image())) > 0
    # segment-anything's defaults keep none of a random model's masks (what the opened filters are for)
    default = build_mask_generator(PreprocessConfig(masks="sam", sam_checkpoint="sam.pth", sam_points_per_side=4))
    assert default.settings()["pred_iou_thresh"] == 0.88 and default.settings()["stability_score_thresh"] == 0.95
    assert len(default.generate(drawn_image())) == 0


def test_dropping_small_masks_of_an_empty_set_gives_an_empty_set():
    # a generator that keeps nothing (SAM's filters) must reach preprocess's "found no masks", not a traceback
    kept = drop_small(MaskSet(masks=np.zeros((0, 6, 8), dtype=bool)), 5)
    assert len(kept) == 0 and kept.shape == (6, 8)


def test_sam_records_convert_to_masks_including_rle():
    from segment_anything.utils.amg import mask_to_rle_pytorch

    a = np.zeros((6, 8), dtype=bool)
    a[1:4, 2:6] = True
    rle = mask_to_rle_pytorch(torch.from_numpy(a[None]))[0]
    masks = masks_from_sam_records([{"segmentation": a, "area": 12}, {"segmentation": rle}], (6, 8))
    assert masks.shape == (2, 6, 8) and (masks[0] == a).all() and (masks[1] == a).all()
    assert masks_from_sam_records([], (6, 8)).shape == (0, 6, 8)
    with pytest.raises(InputError, match="record 0"):
        masks_from_sam_records([{"segmentation": a}], (5, 8))


def test_unknown_generator_and_gt_without_synthetic_scene():
    with pytest.raises(InputError, match="unknown mask generator 'magic'"):
        build_mask_generator(PreprocessConfig(masks="magic"))
    with pytest.raises(InputError, match="not synthetic"):
        build_mask_generator(PreprocessConfig(masks="gt"), scene=None)


# ------------------------------------------------------------------ on a real synthetic scene
@pytest.fixture(scope="module")
def scene(generated_scene):
    return generated_scene(train_views=2, test_views=1, width=96, height=72)


def test_ground_truth_masks_are_the_id_map_regions_with_their_labels(scene):
    frame = scene.split("train")[0]
    generator = build_mask_generator(PreprocessConfig(masks="gt", min_mask_pixels=10), scene)
    masks = generator.generate(scene.load_image(frame), frame)
    object_ids, part_ids = scene.synthetic.load_ids(frame)
    info = scene.synthetic
    assert masks.described and set(masks.levels) == {"part", "object", "group", "room"}
    for mask, level, region, text in zip(masks.masks, masks.levels, masks.region_ids, masks.descriptions):
        assert mask.sum() >= 10
        if level == "part":
            assert (mask == (part_ids == region)).all() and text == info.part(region).label
        elif level == "object":
            assert (mask == (object_ids == region)).all() and text == info.object(region).label
        elif level == "group":
            members = info.group(region).object_ids
            assert (mask == np.isin(object_ids, members)).all()
            assert text == " and ".join(info.object(o).label for o in members)
        else:
            assert mask.all() and text == "room"
    # Every visible part of >= 10 px is there; invisible ones are not.
    visible = {int(p) for p in np.unique(part_ids) if p and (part_ids == p).sum() >= 10}
    assert visible == {int(r) for lv, r in zip(masks.levels, masks.region_ids) if lv == "part"}


def test_ground_truth_generator_needs_the_frame(scene):
    generator = build_mask_generator(PreprocessConfig(masks="gt"), scene)
    with pytest.raises(InputError, match="need the scene frame"):
        generator.generate(np.zeros((72, 96, 3), np.uint8))


def test_classical_masks_on_a_synthetic_view_nest_three_levels_and_match_regions(scene):
    from openhype.stages.masks.regions import describe_with_ground_truth

    frame = scene.split("train")[0]
    masks = ClassicalMasks().generate(scene.load_image(frame), frame)
    assert tree_depth(build_hierarchy(masks.masks, min_area=20)) >= 3
    object_ids, part_ids = scene.synthetic.load_ids(frame)
    matched = describe_with_ground_truth(masks, scene.synthetic, object_ids, part_ids)
    assert matched.described
    for mask, level, region in zip(matched.masks, matched.levels, matched.region_ids):
        id_map = {"part": part_ids, "object": object_ids}.get(level)
        if id_map is not None:  # the matched region holds more than half of the mask
            assert (id_map[mask] == region).mean() > 0.5
