"""`eval --labels DIR --format ...`: the scene's own test prompts written as LERF-OVS and ScanNet++ label
files give exactly the native numbers; LangSplat's preset follows its evaluation code; labels at another
size are scored at theirs; bad labels exit 2 writing nothing."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from openhype.cli import main
from openhype.core.config import QueryConfig
from openhype.core.labels import LabelledFrame, read_lerf_ovs, write_lerf_ovs
from openhype.outputs.protocol import Protocol, langsplat_smooth, score_steps


def results(run, name="results.json", field="splat"):
    return json.loads((run / "eval" / field / name).read_text())


@pytest.mark.parametrize("label_format", ["lerf-ovs", "scannetpp"])
def test_label_files_of_the_scene_give_the_native_numbers(run_copy, tiny_scene, label_format):
    assert main(["eval", str(run_copy), "--field", "splat", "--quiet"]) == 0
    assert main(["eval", str(run_copy), "--field", "splat", "--quiet", "--labels",
                 str(tiny_scene / "labels" / label_format), "--format", label_format]) == 0
    native = results(run_copy)
    labelled = results(run_copy, f"results-{label_format}-openhype-{label_format}.json")
    key = lambda p: (p["view"], p["prompt"])  # noqa: E731
    assert sorted(native["prompts"], key=key) == sorted(labelled["prompts"], key=key)
    assert labelled["summary"] == native["summary"] and labelled["labels"]["format"] == label_format


def test_the_langsplat_preset_and_the_negative_variants_are_named_in_the_card(run_copy, tiny_scene):
    for extra, suite in ((["--protocol", "langsplat"], "lerf-ovs-langsplat"),
                         (["--negatives", "aggregated"], "lerf-ovs-openhype-negatives-aggregated"),
                         (["--negatives", "none"], "lerf-ovs-openhype-negatives-none")):
        assert main(["eval", str(run_copy), "--field", "splat", "--quiet", "--labels",
                     str(tiny_scene / "labels" / "lerf-ovs"), "--format", "lerf-ovs", *extra]) == 0
        card = results(run_copy, f"results-{suite}-lerf-ovs.json")["protocol"]
        assert card["preset"] == suite.split("-")[2] and "negatives" in card
    langsplat = results(run_copy, "results-lerf-ovs-langsplat-lerf-ovs.json")["protocol"]
    assert langsplat["box_filter"] == 30 and langsplat["mode_filter"] == 7
    assert "reflect-101" in langsplat["filter_border"]


def test_labels_at_another_size_are_scored_at_their_size(run_copy, tiny_scene, tmp_path):
    frames = read_lerf_ovs(tiny_scene / "labels" / "lerf-ovs")
    def doubled_prompt(p):
        boxes = tuple((2 * x0, 2 * y0, 2 * x1 + 1, 2 * y1 + 1) for x0, y0, x1, y1 in p.boxes)
        return type(p)(p.prompt, p.kind, np.kron(p.mask, np.ones((2, 2), bool)), boxes)

    doubled = [LabelledFrame(f.name, f.image_name, 2 * f.height, 2 * f.width,
                             tuple(doubled_prompt(p) for p in f.prompts)) for f in frames]
    write_lerf_ovs(tmp_path / "big", doubled)
    assert main(["eval", str(run_copy), "--field", "splat", "--quiet", "--labels", str(tmp_path / "big"),
                 "--format", "lerf-ovs"]) == 0
    big = results(run_copy, "results-lerf-ovs-openhype-big.json")
    assert big["protocol"]["image_width"] == 2 * frames[0].width
    assert len(big["prompts"]) == sum(len(f.prompts) for f in frames)


def test_bad_labels_exit_2_and_write_nothing(run_copy, tiny_scene, tmp_path, capsys):
    labels = tmp_path / "labels"
    shutil.copytree(tiny_scene / "labels" / "lerf-ovs", labels)
    first = sorted(labels.glob("*.json"))[0]
    document = json.loads(first.read_text())
    document["info"]["name"] = "frame_99999.png"
    document["info"].pop("frame")  # then the image name names the frame
    first.write_text(json.dumps(document))
    before = sorted(p.name for p in (run_copy / "eval").rglob("*")) if (run_copy / "eval").exists() else []
    assert main(["eval", str(run_copy), "--field", "splat", "--quiet", "--labels", str(labels),
                 "--format", "lerf-ovs"]) == 2
    error = capsys.readouterr().err
    assert first.name in error and "frame_99999" in error and error.count("\n") == 1
    assert main(["eval", str(run_copy), "--labels", str(labels)]) == 2
    assert "--format" in capsys.readouterr().err
    after = sorted(p.name for p in (run_copy / "eval").rglob("*")) if (run_copy / "eval").exists() else []
    assert after == before


def reference_smooth(mask):
    """LangSplat's smoothing, written out as its loops (the reference for the vectorised one)."""
    h, w = mask.shape
    out = mask.copy()
    for i in range(h):
        for j in range(w):
            square = mask[max(0, i - 3):min(i + 4, h - 1), max(0, j - 3):min(j + 4, w - 1)]
            out[i, j] = np.argmax(np.bincount(square.reshape(-1)))
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_langsplat_smoothing_matches_its_loops(seed):
    mask = (np.random.default_rng(seed).random((23, 31)) > 0.55).astype(np.uint8)
    np.testing.assert_array_equal(langsplat_smooth(mask), reference_smooth(mask))


def test_langsplat_scoring_picks_the_step_with_the_highest_smoothed_maximum():
    import cv2

    rng = np.random.default_rng(0)
    height, width, steps = 60, 80, 3
    relevancy = rng.random((height, width, steps)).astype(np.float32) * 0.2
    relevancy[10:30, 20:50, 1] += 0.8  # step 1 holds the object
    truth = np.zeros((height, width), bool)
    truth[10:30, 20:50] = True
    protocol = Protocol.for_width(width, QueryConfig(protocol="langsplat"))
    value, hit = score_steps(relevancy, truth, [(20, 10, 49, 29)], protocol)
    # the same steps written out with cv2 and torch-free float32 as LangSplat does
    kernel = np.ones((30, 30)) / 900
    smoothed = [np.float32(0.5) * (cv2.filter2D(relevancy[..., t], -1, kernel) + relevancy[..., t]) for t in range(3)]
    level = int(np.argmax([s.max() for s in smoothed]))
    output = smoothed[level] - smoothed[level].min()
    output = np.clip(output / (output.max() + np.float32(1e-9)) * 2 - 1, 0, 1)
    predicted = reference_smooth((output > 0.4).astype(np.uint8))
    expected = 100 * np.logical_and(truth, predicted).sum() / np.logical_or(truth, predicted).sum()
    assert level == 1 and value == pytest.approx(expected, abs=1e-9) and hit


def _strict_json(text: str):
    def refuse(constant):
        raise ValueError(f"not JSON: {constant}")

    return json.loads(text, parse_constant=refuse)


def test_labels_without_part_prompts_write_strict_json(run_copy, tiny_scene, tmp_path):
    # LERF-OVS has no part prompts: the part means are null, not NaN (which strict parsers refuse)
    frames = read_lerf_ovs(tiny_scene / "labels" / "lerf-ovs")
    objects = [LabelledFrame(f.name, f.image_name, f.height, f.width,
                             tuple(p for p in f.prompts if p.kind == "object")) for f in frames]
    write_lerf_ovs(tmp_path / "objects", objects)
    assert main(["eval", str(run_copy), "--field", "splat", "--quiet", "--labels", str(tmp_path / "objects"),
                 "--format", "lerf-ovs"]) == 0
    text = (run_copy / "eval" / "splat" / "results-lerf-ovs-openhype-objects.json").read_text()
    written = _strict_json(text)
    assert written["summary"]["part"] == {"miou": None, "acc": None, "count": 0}
    assert written["summary"]["object"]["count"] > 0 and written["summary"]["object"]["miou"] is not None


def _relabel(source, target, change):
    """A copy of the label folder `source` at `target`, `change(document)` applied to its first file."""
    shutil.copytree(source, target)
    first = sorted(target.glob("*.json"))[0]
    document = json.loads(first.read_text())
    change(document)
    first.write_text(json.dumps(document))
    return first


@pytest.mark.parametrize("change, expected", [
    (lambda d: d["info"].update(width=100_000, height=100_000), "info.width: 100000 pixels is larger than any"),
    (lambda d: d["info"].update(width=10 * d["info"]["width"], height=10 * d["info"]["height"]), "scaled by one"),
    (lambda d: d["info"].update(width=2 * d["info"]["width"]), "the same aspect ratio"),
])
def test_a_label_size_that_cannot_be_its_frames_is_refused_before_any_mask(run_copy, tiny_scene, tmp_path, capsys,
                                                                         change, expected):
    import resource
    import time

    first = _relabel(tiny_scene / "labels" / "lerf-ovs", tmp_path / "labels", change)
    started, peak = time.monotonic(), resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    assert main(["eval", str(run_copy), "--field", "splat", "--quiet", "--labels", str(tmp_path / "labels"),
                 "--format", "lerf-ovs"]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and first.name in error and expected in error, error
    assert time.monotonic() - started < 10  # the model loads; no mask of that size is made
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - peak < 500_000  # kB: no 9 GiB allocation
    assert not list((run_copy / "eval").rglob("results-*"))


def test_label_files_without_objects_are_bad_input(run_copy, tiny_scene, tmp_path, capsys):
    labels = tmp_path / "empty"
    shutil.copytree(tiny_scene / "labels" / "lerf-ovs", labels)
    for path in labels.glob("*.json"):
        document = json.loads(path.read_text())
        path.write_text(json.dumps({**document, "objects": []}))
    assert main(["eval", str(run_copy), "--field", "splat", "--quiet", "--labels", str(labels),
                 "--format", "lerf-ovs"]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "no prompts" in error and str(labels) in error
    assert not list((run_copy / "eval").rglob("results-*"))


def test_each_label_folder_keeps_its_own_results(run_copy, tiny_scene, tmp_path):
    # three folders: two of the same name in different places, one with its objects' prompts only
    frames = read_lerf_ovs(tiny_scene / "labels" / "lerf-ovs")
    objects = [LabelledFrame(f.name, f.image_name, f.height, f.width,
                             tuple(p for p in f.prompts if p.kind == "object")) for f in frames]
    write_lerf_ovs(tmp_path / "a" / "label", frames)
    write_lerf_ovs(tmp_path / "b" / "label", objects)
    write_lerf_ovs(tmp_path / "objects", objects)
    for folder in (tmp_path / "a" / "label", tmp_path / "b" / "label", tmp_path / "objects", tmp_path / "a" / "label"):
        assert main(["eval", str(run_copy), "--field", "splat", "--quiet", "--labels", str(folder),
                     "--format", "lerf-ovs"]) == 0
    written = {path.name: json.loads(path.read_text()) for path in (run_copy / "eval" / "splat").glob("results-*")}
    assert len(written) == 3  # the second run on folder a replaced its own results only
    by_folder = {result["labels"]["folder"]: result["summary"]["overall"]["count"] for result in written.values()}
    assert by_folder == {str((tmp_path / "a" / "label").resolve()): sum(len(f.prompts) for f in frames),
                         str((tmp_path / "b" / "label").resolve()): sum(len(f.prompts) for f in objects),
                         str((tmp_path / "objects").resolve()): sum(len(f.prompts) for f in objects)}
    assert "results-lerf-ovs-openhype-label.json" in written and "results-lerf-ovs-openhype-objects.json" in written


def test_the_scenes_lerf_ovs_files_read_as_langsplats_evaluation_reads_them(tiny_scene):
    # LangSplat's eval_gt_lerfdata: it globs frame_*.json and frame_*.jpg in the label folder and takes
    # int(info.name.split('_')[-1].split('.jpg')[0]) - 1 as the frame's place among the scene's images
    import glob
    import os

    import cv2

    folder = tiny_scene / "labels" / "lerf-ovs"
    images = sorted(path.stem for path in (tiny_scene / "images").iterdir())
    json_paths = sorted(glob.glob(os.path.join(str(folder), "frame_*.json")))
    jpg_paths = sorted(glob.glob(os.path.join(str(folder), "frame_*.jpg")))
    assert json_paths and len(jpg_paths) == len(json_paths)
    for json_path, jpg_path in zip(json_paths, jpg_paths):
        info = json.loads(Path(json_path).read_text())["info"]
        index = int(info["name"].split("_")[-1].split(".jpg")[0]) - 1
        assert images[index] == info["frame"]  # its place is the frame the file labels
        picture = cv2.imread(jpg_path)
        assert picture.shape == (info["height"], info["width"], 3)
        # the frame's own picture: the scene image nearest to the JPEG is the frame's
        distances = {name: np.abs(picture.astype(int) - cv2.imread(str(tiny_scene / "images" / f"{name}.png"))
                                  .astype(int)).mean() for name in images}
        assert min(distances, key=distances.get) == info["frame"]
