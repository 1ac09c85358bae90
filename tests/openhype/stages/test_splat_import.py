"""Bringing a splat trained elsewhere into a run (`openhype train RUN --from FILE`), and RGB-only training.

The splat of a tiny run trained on RGB only is written by gsplat's exporter (an independent writer) in each
format, and as nerfstudio exports it (in a dataparser frame, with its dataparser_transforms.json); each file is
imported into a fresh copy of the run: its renders match the original's, and so do its lifted features and the
evaluation. Bad files and a splat in another frame exit 2 with one line and leave the run as it was.
"""

import json
import shutil

import pytest
import torch
from PIL import Image

from benchmarks.common import fresh_copy
from benchmarks.probes.splat_files import FORMATS, write_nerfstudio_export, write_with_gsplat
from openhype.cli import main
from openhype.core.run_store import RunStore
from openhype.stages.image_metrics import psnr
from tests.openhype.test_bad_input import fails_cleanly
from tests.representations.splat.test_formats import inria_ply

DAMAGED = {  # name -> writes that damaged 3DGS PLY at the path
    "no-opacity": lambda p: inria_ply(p, drop=("opacity",)),
    "nan": lambda p: inria_ply(p, values={"scale_1": float("nan")}),
    "inf": lambda p: inria_ply(p, values={"x": float("inf")}),
    "rest-10": lambda p: inria_ply(p, rest=10),
    "cut": lambda p: p.write_bytes(inria_ply(p).read_bytes()[:-7]),
    "billion": lambda p: p.write_bytes(inria_ply(p).read_bytes().replace(b"element vertex 4",
                                                                          b"element vertex 1000000000")),
}

STEPS = 300


@pytest.fixture(scope="module")
def rgb_only_run(tiny_run, tmp_path_factory):
    """A copy of the tiny run whose splat is trained on RGB only for `STEPS` steps (then consensus and lift)."""
    run = tmp_path_factory.mktemp("rgb-only") / "run"
    shutil.copytree(tiny_run, run, ignore=shutil.ignore_patterns(".lock"))
    assert main(["train", str(run), "--field", "splat", "--steps", str(STEPS), "--force", "--quiet",
                 "--set", "train.rgb_only=true"]) == 0
    assert main(["eval", str(run), "--field", "splat", "--quiet"]) == 0
    return run


@pytest.fixture(scope="module")
def exported(rgb_only_run, tmp_path_factory):
    """Format name -> the file gsplat's exporter wrote of the run's splat; plus the nerfstudio pair."""
    folder = tmp_path_factory.mktemp("exported")
    gaussians = dict(RunStore(rgb_only_run).load_field("splat").gaussians.items())
    files = {}
    for name, (gsplat_format, file_name) in FORMATS.items():
        write_with_gsplat(gaussians, folder / file_name, gsplat_format)
        files[name] = folder / file_name
    files["nerfstudio"], files["transforms"] = write_nerfstudio_export(gaussians, folder)
    return files


def fresh(run, tmp_path):
    """A copy of `run` without its fields and what was made from them."""
    return fresh_copy(run, tmp_path / "fresh")


def test_rgb_only_training_renders_its_lifted_features(rgb_only_run):
    store = RunStore(rgb_only_run)
    field = store.load_field("splat")
    info = store.train_info("splat")
    assert info["rgb_only"] and info["consensus_found"]["matches"] > 0 and info["lift"]["gaussians"] > 0
    assert not field.has_learned_features()
    camera = store.scene().split("test")[0].camera
    composited, _ = field.composite_values(camera, field.lifted_features()[0])
    torch.testing.assert_close(field.render(camera).feature, composited)
    assert field.render_rgb(camera).feature.shape[-1] == 0


def test_rgb_only_fields_refuse_learned_features_and_fields_without_gaussians(rgb_only_run, run_copy, capsys):
    fails_cleanly(["eval", str(rgb_only_run), "--field", "splat", "--set", "query.gaussian_features=learned"],
                  capsys, "query.gaussian_features=lifted")
    fails_cleanly(["train", str(run_copy), "--field", "nerf", "--steps", "2", "--force", "--set",
                   "train.rgb_only=true"], capsys, "train.rgb_only: the nerf field has no Gaussians")


def render_psnr(original, imported) -> float:
    first, second = RunStore(original), RunStore(imported)
    a, b = first.load_field("splat"), second.load_field("splat")
    with torch.no_grad():
        return min(psnr(b.render_rgb(f.camera).rgb.clamp(0, 1), a.render_rgb(f.camera).rgb.clamp(0, 1))
                   for f in first.scene().split("test"))


def object_miou(run) -> float:
    return json.loads((run / "eval" / "splat" / "results.json").read_text())["summary"]["object"]["miou"]


# the smallest PSNR (dB) of a round trip's renders against the original's: the PLY is exact; the quantised
# formats lose what their bits lose (on the demo: compressed 39.7, .splat 41.1 dB; docs/results/own-splat.md)
ROUND_TRIP_PSNR = {"3dgs-ply": 45.0, "compressed-ply": 30.0, "splat": 30.0, "nerfstudio": 45.0}


@pytest.mark.slow
@pytest.mark.parametrize("name", ["3dgs-ply", "compressed-ply", "splat", "nerfstudio"])
def test_a_round_trip_through_gsplats_exporter_matches_the_original(rgb_only_run, exported, tmp_path, name, capsys):
    copy = fresh(rgb_only_run, tmp_path)
    extra = ["--transforms", str(exported["transforms"])] if name == "nerfstudio" else []
    assert main(["train", str(copy), "--from", str(exported[name]), *extra, "--quiet"]) == 0
    assert "train: imported" in capsys.readouterr().out
    assert render_psnr(rgb_only_run, copy) >= ROUND_TRIP_PSNR[name]
    original, imported = (RunStore(r).load_field("splat") for r in (rgb_only_run, copy))
    if name in ("3dgs-ply", "nerfstudio"):  # the same geometry: the same consensus and lift
        torch.testing.assert_close(imported.lifted_features()[0], original.lifted_features()[0], atol=2e-3, rtol=0)
    assert main(["eval", str(copy), "--field", "splat", "--quiet"]) == 0
    assert abs(object_miou(copy) - object_miou(rgb_only_run)) <= 1.0
    info = RunStore(copy).train_info("splat")
    assert info["steps"] == 0 and info["imported"]["gaussians"] == len(imported.lifted_features()[0])
    # importing the same file again keeps the field
    assert main(["train", str(copy), "--from", str(exported[name]), *extra, "--quiet"]) == 0
    assert "kept the splat already imported" in capsys.readouterr().out


def test_a_splat_in_another_frame_is_refused_naming_the_fix(rgb_only_run, exported, tmp_path, capsys):
    copy = fresh(rgb_only_run, tmp_path)
    fails_cleanly(["train", str(copy), "--from", str(exported["nerfstudio"]), "--quiet"], capsys,
                  "dataparser_transforms.json (--transforms FILE", copy)
    assert not (copy / "field").exists()


@pytest.mark.parametrize("content, expected", [
    ("{not json", "not valid JSON"),
    ('{"scale": 0.5}', "no 'transform'"),
    ('{"transform": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]], "scale": -1}', "scale must be a positive number"),
    ('{"transform": [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]], "scale": 1}', "not rigid"),
    ('{"transform": [[1, 0, 0, NaN], [0, 1, 0, 0], [0, 0, 1, 0]], "scale": 1}', "non-finite"),
])
def test_bad_transform_files(rgb_only_run, exported, tmp_path, capsys, content, expected):
    copy = fresh(rgb_only_run, tmp_path)
    transforms = tmp_path / "dataparser_transforms.json"
    transforms.write_text(content)
    fails_cleanly(["train", str(copy), "--from", str(exported["nerfstudio"]), "--transforms", str(transforms)],
                  capsys, expected, copy)


@pytest.mark.parametrize("name, expected", [
    ("no-opacity", "no property 'opacity'"), ("nan", "NaN or infinite scales"), ("inf", "NaN or infinite positions"),
    ("rest-10", "10 f_rest properties"), ("cut", "truncated"), ("billion", "header declares 1,000,000,000 vertex"),
])
def test_damaged_splat_files_exit_2_naming_the_file(rgb_only_run, tmp_path, capsys, name, expected):
    path = tmp_path / f"{name}.ply"
    DAMAGED[name](path)
    copy = fresh(rgb_only_run, tmp_path)
    fails_cleanly(["train", str(copy), "--from", str(path)], capsys, f"{path}: ", copy)  # one line naming it
    assert main(["train", str(copy), "--from", str(path)]) == 2 and expected in capsys.readouterr().err


@pytest.mark.slow
def test_a_header_of_a_billion_vertices_costs_no_memory(rgb_only_run, tmp_path):
    # in a process of its own that reports its peak resident memory: the header is checked against the size
    import subprocess
    import sys

    path = tmp_path / "billion.ply"
    DAMAGED["billion"](path)
    copy = fresh(rgb_only_run, tmp_path)
    # VmHWM: this process's own peak (getrusage's maxrss keeps the forking parent's across exec)
    script = ("import re, sys; from openhype.cli import main; code = main(sys.argv[1:]); "
              "peak = re.search(r'VmHWM:\\s+(\\d+)', open('/proc/self/status').read()).group(1); "
              "print('peak KiB', peak, file=sys.stderr); sys.exit(code)")
    done = subprocess.run([sys.executable, "-c", script, "train", str(copy), "--from", str(path)],
                          capture_output=True, text=True)
    assert done.returncode == 2 and "1,000,000,000 vertex" in done.stderr
    peak = int(done.stderr.split("peak KiB")[1])
    assert peak < 1_500_000  # KiB: torch and the run, nothing of the declared 58 GB


def test_bad_splat_files_and_arguments(rgb_only_run, exported, tmp_path, capsys):
    copy = fresh(rgb_only_run, tmp_path)
    cut = tmp_path / "cut.ply"
    cut.write_bytes(exported["3dgs-ply"].read_bytes()[:-100])
    fails_cleanly(["train", str(copy), "--from", str(tmp_path / "none.ply")], capsys, "none.ply: no such splat", copy)
    photo = tmp_path / "photo.jpg"  # a file of no splat format: refused for what it is, not as a bad .splat
    Image.new("RGB", (64, 48), (200, 30, 30)).save(photo)
    fails_cleanly(["train", str(copy), "--from", str(photo)], capsys, f"{photo}: not a splat file", copy)
    fails_cleanly(["train", str(copy), "--transforms", str(exported["transforms"])], capsys,
                  "--transforms: only with --from", copy)
    fails_cleanly(["train", str(copy), "--from", str(cut), "--steps", "5"], capsys, "not trained (no --steps", copy)
    # a run whose splat was trained is not replaced without --force
    fails_cleanly(["train", str(rgb_only_run), "--from", str(exported["3dgs-ply"])], capsys,
                  "add --force to replace it", rgb_only_run)


def test_an_import_is_kept_only_under_the_settings_its_features_come_from(rgb_only_run, exported, tmp_path, capsys):
    copy = fresh(rgb_only_run, tmp_path)
    ply = str(exported["3dgs-ply"])
    assert main(["train", str(copy), "--from", ply, "--quiet"]) == 0
    capsys.readouterr()
    # the import sets the features' width itself: field.splat.feature_dim is not read, and keeps the splat
    assert main(["train", str(copy), "--from", ply, "--quiet", "--set", "field.splat.feature_dim=7"]) == 0
    assert "kept the splat already imported" in capsys.readouterr().out
    # the consensus reads these: the splat imported under others is another field
    for setting in ("train.consensus_neighbours=3", "train.consensus_sets=matches"):
        fails_cleanly(["train", str(copy), "--from", ply, "--quiet", "--set", setting], capsys,
                      "holds another splat field; add --force to replace it", copy)


def test_clip_targets_are_refused_where_no_features_are_rendered(rgb_only_run, exported, run_copy, tmp_path, capsys):
    expected = "train.target=clip: the clip row is queried on the features a field learns to render"
    copy = fresh(rgb_only_run, tmp_path)
    fails_cleanly(["train", str(copy), "--from", str(exported["3dgs-ply"]), "--set", "train.target=clip"], capsys,
                  expected, copy)
    fails_cleanly(["train", str(run_copy), "--field", "splat", "--steps", "2", "--force", "--set",
                   "train.rgb_only=true", "--set", "train.target=clip"], capsys, expected, run_copy)


def test_an_import_holds_the_files_gaussians_once(rgb_only_run, exported, tmp_path, monkeypatch):
    # the field's parameters are the tensors read from the file, and nothing else holds the read Gaussians while
    # the consensus and the lift run (a 3M-Gaussian file is held once, not twice)
    import weakref

    from openhype.stages import splat_import

    read, seen = {}, {}

    def reading(path):
        gaussians, comments, file_format = read_splat_file(path)
        read["pointers"] = {name: tensor.data_ptr() for name, tensor in gaussians.as_dict().items()}
        read["gaussians"] = weakref.ref(gaussians)
        return gaussians, comments, file_format

    def lifting(store, config, field, *args):
        seen["pointers"] = {name: p.data_ptr() for name, p in field.gaussians.items()}
        seen["read alive"] = read["gaussians"]() is not None
        return consensus_and_lift(store, config, field, *args)

    read_splat_file, consensus_and_lift = splat_import.read_splat_file, splat_import.consensus_and_lift
    monkeypatch.setattr(splat_import, "read_splat_file", reading)
    monkeypatch.setattr(splat_import, "consensus_and_lift", lifting)
    assert main(["train", str(fresh(rgb_only_run, tmp_path)), "--from", str(exported["3dgs-ply"]), "--quiet"]) == 0
    assert not seen["read alive"]
    shared = [name for name, pointer in seen["pointers"].items() if pointer == read["pointers"][name]]
    assert shared == [name for name in seen["pointers"] if name != "features"]  # the file's features are dropped
