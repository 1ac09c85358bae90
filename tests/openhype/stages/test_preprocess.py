"""Preprocessing end to end on a small synthetic scene: layout, trees, cache, bad input, CLI."""

import errno
import json

import numpy as np
import pytest

from openhype.cli import main
from openhype.core.config import PreprocessConfig
from openhype.core.errors import InputError
from openhype.core.mask_data import load_mask_data
from openhype.core.run_store import RunStore
from openhype.query.engine import text_encoder
from openhype.stages.preprocess import preprocess, process_image, relevant_settings


@pytest.fixture(scope="module")
def scene(generated_scene):
    return generated_scene(train_views=3, test_views=2, width=96, height=72)


@pytest.fixture(scope="module")
def gt_run(scene, tmp_path_factory):
    run = RunStore(tmp_path_factory.mktemp("runs") / "gt")
    result = preprocess(scene, run, PreprocessConfig(), progress=False)
    return run, result


def scene_ancestors(info, level, region):
    """The scene tree above region (level, id): [(level, id), ...] nearest first, ending at the room."""
    chain = []
    if level == "part":
        region = info.part(region).object_id
        chain.append(("object", region))
        level = "object"
    if level == "object" and info.object(region).group_id is not None:
        chain.append(("group", info.object(region).group_id))
    if level != "room":
        chain.append(("room", 0))
    return chain


def test_layout_and_mask_data_api(scene, gt_run):
    run, result = gt_run
    assert not result.reused and (run.preprocess_dir / "manifest.json").is_file()
    data = load_mask_data(run.preprocess_dir)
    assert len(data.train) == 3 and len(data.test) == 2
    assert [r.name for r in data.train] == [f.name for f in scene.split("train")]
    assert data.encoder_dim == 384 and data.encoder_name.startswith("label-minilm") and "σ=" in data.encoder_name
    assert data.encoder_spec["kind"] == "label" and data.mask_generator["name"] == "gt"
    for record in data.train + data.test:
        count = len(record)
        assert record.masks.shape == (count, 72, 96) and record.masks.dtype == bool
        assert record.features.shape == (count, 384) and record.features.dtype == np.float32
        assert np.allclose(np.linalg.norm(record.features, axis=1), 1.0, atol=1e-5)
        areas = record.masks.reshape(count, -1).sum(axis=1)
        assert (np.diff(areas) >= 0).all()  # ascending area
        tree = record.tree
        assert tree.parent.tolist() == [p[0] if p else -1 for p in tree.parents]
        for k, parents in enumerate(tree.parents):
            assert all(k in tree.children[p] for p in parents)
        assert tree.as_tree()[0]["parents"] == tree.parents[0]
        assert record.smallest_covering().shape == (72, 96)
    text = text_encoder(data.encoder_spec)(["leg of the red chair"])
    assert text.shape == (1, 384)
    info = json.loads(run.run_info_file.read_text())
    assert info["scene"] == str(scene.root.resolve()) and info["scene_source"] == "synthetic"
    assert run.preprocess_stamp().key == result.cache_key


def test_ground_truth_trees_match_the_scene_tree(scene, gt_run):
    run, _ = gt_run
    info = scene.synthetic
    for record in load_mask_data(run.preprocess_dir).train:
        kept = {(lv, int(r)): k for k, (lv, r) in enumerate(zip(record.levels, record.region_ids))}
        assert ("room", 0) in kept
        for k, (level, region) in enumerate(zip(record.levels, record.region_ids)):
            # The immediate parent is the nearest ancestor in the scene tree that survived
            # de-duplication (an object equal to its only visible part is dropped, for instance).
            expected = next((kept[a] for a in scene_ancestors(info, level, int(region)) if a in kept), -1)
            assert record.tree.parent[k] == expected, (record.name, level, region)
        levels = set(record.levels)
        assert {"part", "object", "room"} <= levels


def test_second_run_reuses_and_a_changed_setting_recomputes(scene, gt_run):
    run, first = gt_run
    manifest = run.preprocess_dir / "manifest.json"
    stamp = manifest.stat().st_mtime_ns
    again = preprocess(scene, run, PreprocessConfig(), progress=False)
    assert again.reused and again.cache_key == first.cache_key
    assert manifest.stat().st_mtime_ns == stamp
    before = load_mask_data(run.preprocess_dir).train[0].features
    changed = preprocess(scene, run, PreprocessConfig(label_noise_seed=1), progress=False)
    assert not changed.reused and changed.cache_key != first.cache_key
    after = load_mask_data(run.preprocess_dir).train[0].features
    assert before.shape == after.shape and not np.allclose(before, after)
    back = preprocess(scene, run, PreprocessConfig(), progress=False)  # recomputed: same numbers
    assert not back.reused and np.array_equal(load_mask_data(run.preprocess_dir).train[0].features, before)


def test_the_sam_generator_settings_key_a_sam_run_and_leave_earlier_keys_as_they_were():
    earlier = relevant_settings(PreprocessConfig(masks="sam", sam_checkpoint="sam.pth"))
    assert not any(key in earlier for key in ("sam_points_per_side", "sam_pred_iou_thresh",
                                              "sam_stability_score_thresh"))
    for key, value in (("sam_points_per_side", 16), ("sam_pred_iou_thresh", 0.5), ("sam_stability_score_thresh", 0.5)):
        assert relevant_settings(PreprocessConfig(masks="sam", sam_checkpoint="sam.pth", **{key: value}))[key] == value


def test_classical_masks_are_described_by_majority_vote(scene, tmp_path):
    run = RunStore(tmp_path / "classical")
    preprocess(scene, run, PreprocessConfig(masks="classical"), progress=False)
    data = load_mask_data(run.preprocess_dir)
    assert data.mask_generator["name"] == "classical"
    record = data.train[0]
    assert len(record) > 5 and all(record.descriptions)
    assert {"part", "room"} <= set(record.levels)


def test_empty_mask_set_is_an_input_error_and_writes_nothing(scene, tmp_path):
    run = RunStore(tmp_path / "empty")
    with pytest.raises(InputError, match=r"frame_00000.*found no masks"):
        preprocess(scene, run, PreprocessConfig(min_mask_pixels=10**6), progress=False)
    assert not run.preprocess_dir.exists()


class NanEncoder:
    name, dim, spec = "nan", 4, {"kind": "nan"}

    def encode_crops(self, image, masks, pose=None):
        return np.full((len(masks), 4), np.nan, dtype=np.float32)


def test_nan_features_are_an_input_error(scene):
    from openhype.stages.masks.classical import ClassicalMasks

    frame = scene.split("train")[0]
    with pytest.raises(InputError, match=r"frame_00000: features: contains NaN"):
        process_image(scene.load_image(frame), frame, "train", ClassicalMasks(), NanEncoder(), scene.synthetic)


def test_corrupt_outputs_and_missing_runs_are_input_errors(scene, gt_run, tmp_path):
    with pytest.raises(InputError, match="run `openhype preprocess` first"):
        load_mask_data(tmp_path / "nothing")
    run, _ = gt_run
    copy = RunStore(tmp_path / "copy")
    import shutil

    shutil.copytree(run.root, copy.root)
    path = copy.preprocess_dir / "train" / "00000.npz"
    with np.load(path) as data:
        arrays = dict(data)
    arrays["features"][0, 0] = np.nan
    np.savez(path, **arrays)
    with pytest.raises(InputError, match="00000.npz: features contain NaN"):
        load_mask_data(copy.preprocess_dir)


def test_cli_preprocess_and_bad_input(scene, tmp_path, capsys, monkeypatch):
    # Only this verb: the test should not depend on other verbs' modules being importable.
    monkeypatch.setattr("openhype.cli.VERBS", {"preprocess": "openhype.verbs.preprocess"})
    run = tmp_path / "cli"
    assert main(["preprocess", str(scene.root), str(run), "--masks", "gt", "--encoder", "label", "--quiet"]) == 0
    assert "wrote" in capsys.readouterr().out and (run / "config.yaml").is_file()
    assert main(["preprocess", str(scene.root), str(run), "--quiet"]) == 0
    assert "reused cached outputs" in capsys.readouterr().out
    assert main(["preprocess", str(tmp_path / "missing"), str(tmp_path / "r2"), "--quiet"]) == 2
    assert main(["preprocess", str(scene.root), str(tmp_path / "r3"), "--masks", "sam", "--quiet"]) == 2
    assert "sam_checkpoint" in capsys.readouterr().err
    assert not (tmp_path / "r3" / "preprocess").exists()


def test_noisy_views_get_noise_on_a_seeded_share_of_the_train_views(scene, gt_run, tmp_path):
    run, _ = gt_run
    clean = {r.name: r.features for r in load_mask_data(run.preprocess_dir).train}
    noisy_run = RunStore(tmp_path / "noisy")
    result = preprocess(scene, noisy_run, PreprocessConfig(noisy_view_fraction=0.34, noisy_view_sigma=0.2),
                        progress=False)
    noisy_names = result.manifest["noisy_views"]
    assert len(noisy_names) == 1  # round(0.34 * 3)
    for record in load_mask_data(noisy_run.preprocess_dir).train:
        cosine = (record.features * clean[record.name]).sum(1)
        if record.name in noisy_names:
            # at D = 384, sigma 0.2: expected cosine ~ 1 / sqrt(1 + 384 * 0.04) = 0.25
            assert 0.15 < cosine.mean() < 0.35
            assert np.allclose(np.linalg.norm(record.features, axis=1), 1.0, atol=1e-5)
        else:
            assert np.allclose(cosine, 1.0, atol=1e-6)
    test_features = [r.features for r in load_mask_data(noisy_run.preprocess_dir).test]
    clean_test = [r.features for r in load_mask_data(run.preprocess_dir).test]
    assert all(np.array_equal(a, b) for a, b in zip(test_features, clean_test))  # test views stay clean


def _same_outputs(first: RunStore, second: RunStore) -> None:
    """The two runs' preprocess folders hold the same manifest and, file by file, the same arrays."""
    manifest = json.loads((first.preprocess_dir / "manifest.json").read_text())
    assert json.loads((second.preprocess_dir / "manifest.json").read_text()) == manifest
    for split in ("train", "test"):
        for entry in manifest["splits"][split]:
            with np.load(first.preprocess_dir / entry["file"]) as a, \
                    np.load(second.preprocess_dir / entry["file"]) as b:
                assert sorted(a.files) == sorted(b.files)
                for name in a.files:
                    np.testing.assert_array_equal(a[name], b[name], err_msg=f"{entry['file']}: {name}")


def test_an_interrupted_run_resumes_with_the_images_it_had_not_finished(scene, gt_run, tmp_path, monkeypatch):
    from openhype.stages import preprocess as stage

    run, calls, real = RunStore(tmp_path / "resumed"), [], stage.process_image

    def interrupted(*args, **kwargs):
        if len(calls) == 3:
            raise KeyboardInterrupt
        calls.append(args[1].name)
        return real(*args, **kwargs)

    monkeypatch.setattr(stage, "process_image", interrupted)
    with pytest.raises(KeyboardInterrupt):
        preprocess(scene, run, PreprocessConfig(), progress=False)
    assert not run.preprocess_dir.exists() and len(list(run.preprocess_staged_dir.rglob("*.npz"))) == 3
    calls.clear()
    monkeypatch.setattr(stage, "process_image", lambda *a, **k: calls.append(a[1].name) or real(*a, **k))
    result = preprocess(scene, run, PreprocessConfig(), progress=False)
    assert result.resumed == 3 and len(calls) == 5 - 3  # 3 train + 2 test images, 3 of them finished before
    assert not run.preprocess_staged_dir.exists()
    _same_outputs(gt_run[0], run)  # the label encoder's noise stream as in one pass


def test_a_failed_final_write_keeps_the_finished_images_for_the_rerun(scene, gt_run, tmp_path, monkeypatch):
    from openhype.stages import preprocess as stage

    run, calls, real_stamp, real_image = RunStore(tmp_path / "full"), [], RunStore.__dict__["write_preprocess_stamp"], \
        stage.process_image
    monkeypatch.setattr(stage, "encodes_in_order", lambda config: False)  # the staged files are the final ones

    def disk_full(*args, **kwargs):  # the last write, once every image is in the new folder
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(RunStore, "write_preprocess_stamp", staticmethod(disk_full))
    with pytest.raises(OSError, match="No space left"):
        preprocess(scene, run, PreprocessConfig(), progress=False)
    assert not run.preprocess_dir.exists() and len(list(run.preprocess_staged_dir.rglob("*.npz"))) == 5
    monkeypatch.setattr(RunStore, "write_preprocess_stamp", real_stamp)
    monkeypatch.setattr(stage, "process_image", lambda *a, **k: calls.append(a[1].name) or real_image(*a, **k))
    result = preprocess(scene, run, PreprocessConfig(), progress=False)
    assert result.resumed == 5 and calls == [] and not run.preprocess_staged_dir.exists()
    assert len(load_mask_data(run.preprocess_dir).train) == 3


def test_a_staging_of_other_settings_is_not_resumed(scene, gt_run, tmp_path, monkeypatch):
    from openhype.stages import preprocess as stage

    run = RunStore(tmp_path / "other")
    real = stage.process_image
    monkeypatch.setattr(stage, "process_image", lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt)
                        if a[1].name.endswith("2") else real(*a, **k))
    with pytest.raises(KeyboardInterrupt):
        preprocess(scene, run, PreprocessConfig(label_noise_seed=5), progress=False)
    monkeypatch.setattr(stage, "process_image", real)
    assert preprocess(scene, run, PreprocessConfig(), progress=False).resumed == 0
    _same_outputs(gt_run[0], run)


def test_ray_preprocessing_writes_the_files_of_the_local_run(scene, gt_run, tmp_path, capsys):
    run = tmp_path / "ray"
    assert main(["preprocess", str(scene.root), str(run), "--executor", "ray", "--workers", "2", "--quiet"]) == 0
    assert "3 train / 2 test images" in capsys.readouterr().out
    _same_outputs(gt_run[0], RunStore(run))
    assert main(["preprocess", str(scene.root), str(tmp_path / "bad"), "--ray-address", "127.0.0.1:1"]) == 2
    assert "--ray-address: only with --executor ray" in capsys.readouterr().err
    assert main(["preprocess", str(scene.root), str(tmp_path / "bad"), "--workers", "2"]) == 2
    assert "--workers: only with --executor ray" in capsys.readouterr().err
    nobody = ["preprocess", str(scene.root), str(tmp_path / "bad"), "--executor", "ray", "--ray-address", "127.0.0.1:1"]
    assert main(nobody) == 2
    assert "127.0.0.1:1: unreachable" in capsys.readouterr().err
    assert not any((tmp_path / "bad").glob("preprocess*"))  # nothing staged, nothing written


@pytest.mark.parametrize("workers", ["0", "-3"])
def test_a_workers_count_below_one_is_refused_before_any_work(scene, tmp_path, capsys, workers):
    run = tmp_path / "bad"
    assert main(["preprocess", str(scene.root), str(run), "--executor", "ray", "--workers", workers, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"--workers: must be at least 1, got {workers}" in err, err
    assert not any(run.glob("preprocess*"))
