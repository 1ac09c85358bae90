"""`openhype export`: a splat run as a 3DGS PLY with f_hyp_*, a NeRF run as a surface point cloud, bad input."""

import argparse
import shutil

import numpy as np
import pytest
import torch
from plyfile import PlyData

from openhype.cli import main
from openhype.export import surface_points
from openhype.pipeline import Run, load_trained_field
from openhype.run_dir import RunPaths
from openhype.verbs.common import resolve_config
from representations.base import Camera, RenderOutput
from tests.tiny_run import FAST_FIELDS, build_tiny_run, overrides_for

INRIA_HEAD = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
INRIA_TAIL = ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    return build_tiny_run(tmp_path_factory.mktemp("export"), ("splat", "nerf"))


def run_of(run_dir, kind):
    """The run as the CLI sees it: RUN/config.yaml (what `train` resolved) plus the fast overrides."""
    paths = RunPaths(run_dir)
    return Run(paths, resolve_config(argparse.Namespace(overrides=FAST_FIELDS[kind]), paths))


def header_comments(ply):
    return dict(line[len("openhype "):].split("=", 1) for line in ply.comments if line.startswith("openhype "))


def test_splat_export_is_a_3dgs_ply_with_the_field_features(tiny_run, tmp_path):
    out = tmp_path / "scene.ply"
    assert main(["export", str(tiny_run), str(out), "--field", "splat"]) == 0
    ply = PlyData.read(str(out))
    vertex = ply["vertex"]
    names = [p.name for p in vertex.properties]
    gaussians = load_trained_field(run_of(tiny_run, "splat"), "splat").to_gaussians()
    n_rest, dim = gaussians.shN.shape[1] * 3, gaussians.features.shape[1]
    assert names == (INRIA_HEAD + [f"f_rest_{i}" for i in range(n_rest)] + INRIA_TAIL
                     + [f"f_hyp_{i}" for i in range(dim)])
    assert all(p.val_dtype in ("f4", "float32", "float") for p in vertex.properties)
    features = np.stack([vertex[f"f_hyp_{i}"] for i in range(dim)], -1)
    np.testing.assert_array_equal(features, gaussians.features.numpy())
    np.testing.assert_array_equal(np.stack([vertex[a] for a in "xyz"], -1), gaussians.means.numpy())
    comments = header_comments(ply)
    assert comments["curvature"] == "1" and comments["field"] == "splat" and comments["format"] == "3dgs"
    assert "tangent vectors at the origin of the Lorentz model" in comments["features"]
    assert comments["feature_model"].startswith("label-minilm")


def test_nerf_export_is_a_point_cloud_of_surface_features(tiny_run, tmp_path):
    out = tmp_path / "points.ply"
    assert main(["export", str(tiny_run), str(out), "--field", "nerf", "--max-points", "400",
                 *overrides_for("nerf")]) == 0
    vertex = PlyData.read(str(out))["vertex"]
    field = load_trained_field(run_of(tiny_run, "nerf"), "nerf")
    dim = field.feature_dim
    assert [p.name for p in vertex.properties] == (["x", "y", "z", "red", "green", "blue"]
                                                    + [f"f_hyp_{i}" for i in range(dim)])
    assert 0 < len(vertex.data) <= 400
    assert vertex["red"].dtype == np.uint8 and vertex["x"].dtype == np.float32
    points = np.stack([vertex[a] for a in "xyz"], -1)
    features = np.stack([vertex[f"f_hyp_{i}"] for i in range(dim)], -1)
    assert np.isfinite(points).all() and np.isfinite(features).all()
    # ray marching only samples inside the field's box, so the surface points lie in it
    assert (points >= field.aabb_min.numpy() - 1e-4).all() and (points <= field.aabb_max.numpy() + 1e-4).all()
    with torch.no_grad():
        expected = field.feature_at(torch.from_numpy(points)).numpy()
    np.testing.assert_allclose(features, expected, atol=1e-5)


class PlaneField:
    """A stand-in field: an opaque plane z = 2 in front of the camera on the left half of the image only;
    its feature at a point is the point itself."""

    feature_dim = 3

    def render(self, camera, pixels):
        origins, directions = camera.rays(pixels)
        depth = (2.0 - origins[:, 2]) / directions[:, 2]
        columns = pixels % camera.width
        opacity = torch.where(columns < camera.width // 2, 0.8, 0.1)
        return RenderOutput(rgb=opacity[:, None] * torch.tensor([0.5, 0.25, 1.0]), feature=torch.zeros(len(pixels), 3),
                            depth=depth, opacity=opacity)

    def feature_at(self, positions):
        return positions.clone()


def test_surface_points_back_project_the_expected_depth():
    camera = Camera(20.0, 20.0, 8.0, 6.0, 16, 12, torch.eye(4))
    points = surface_points(PlaneField(), [camera, camera], max_points=50, seed=1)
    assert 0 < len(points.positions) <= 50
    np.testing.assert_allclose(points.positions[:, 2].numpy(), 2.0, atol=1e-5)
    assert (points.positions[:, 0] < 0).all()  # only the opaque left half (x < 0 in OpenCV)
    np.testing.assert_allclose(points.colours.numpy(), np.tile([0.5, 0.25, 1.0], (len(points.positions), 1)),
                               atol=1e-6)  # colour divided by the opacity
    np.testing.assert_array_equal(points.features.numpy(), points.positions.numpy())


def test_bad_input_exits_2_and_writes_nothing(tiny_run, tmp_path, capsys):
    out = tmp_path / "x.ply"
    assert main(["export", str(tmp_path / "missing"), str(out)]) == 2
    assert "no such run directory" in capsys.readouterr().err
    untrained = tmp_path / "untrained"
    shutil.copytree(tiny_run, untrained, ignore=shutil.ignore_patterns("field"))
    assert main(["export", str(untrained), str(out), "--field", "splat"]) == 2
    assert "field.pt" in capsys.readouterr().err
    assert main(["export", str(tiny_run), str(tmp_path / "x.txt"), "--field", "splat"]) == 2
    assert main(["export", str(tiny_run), str(out), "--field", "nerf", "--max-points", "0"]) == 2
    assert main(["export", str(tiny_run), str(out), "--field", "voxels"]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["untrained"]
