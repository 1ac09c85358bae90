"""`openhype export`: a splat run as a 3DGS PLY with f_hyp_*, a NeRF run as a surface point cloud, bad input."""

import shutil

import numpy as np
import torch
from plyfile import PlyData

from openhype.cli import main
from openhype.core.run_store import RunStore

INRIA_HEAD = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
INRIA_TAIL = ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]


def header_comments(ply):
    return dict(line[len("openhype "):].split("=", 1) for line in ply.comments if line.startswith("openhype "))


def test_splat_export_is_a_3dgs_ply_with_the_field_features(tiny_run, tmp_path):
    out = tmp_path / "scene.ply"
    assert main(["export", str(tiny_run), str(out), "--field", "splat"]) == 0
    ply = PlyData.read(str(out))
    vertex = ply["vertex"]
    names = [p.name for p in vertex.properties]
    field = RunStore(tiny_run).load_field("splat")
    gaussians = field.to_gaussians()
    n_rest, dim = gaussians.shN.shape[1] * 3, gaussians.features.shape[1]
    assert names == (INRIA_HEAD + [f"f_rest_{i}" for i in range(n_rest)] + INRIA_TAIL
                     + [f"f_hyp_{i}" for i in range(dim)])
    assert all(p.val_dtype in ("f4", "float32", "float") for p in vertex.properties)
    features = np.stack([vertex[f"f_hyp_{i}"] for i in range(dim)], -1)
    # the default per-Gaussian features are the lifted ones, not the learned parameters
    np.testing.assert_array_equal(features, field.lifted_features()[0].numpy())
    assert not np.array_equal(features, gaussians.features.numpy())
    np.testing.assert_array_equal(np.stack([vertex[a] for a in "xyz"], -1), gaussians.means.numpy())
    comments = header_comments(ply)
    assert comments["curvature"] == "1" and comments["field"] == "splat" and comments["format"] == "3dgs"
    assert "tangent vectors at the origin of the Lorentz model" in comments["features"]
    assert comments["feature_model"].startswith("label-minilm")
    assert comments["features_of"].startswith("each Gaussian (lifted")


def test_splat_export_of_the_learned_features(tiny_run, tmp_path):
    out = tmp_path / "learned.ply"
    assert main(["export", str(tiny_run), str(out), "--field", "splat",
                 "--set", "query.gaussian_features=learned"]) == 0
    vertex = PlyData.read(str(out))["vertex"]
    gaussians = RunStore(tiny_run).load_field("splat").to_gaussians()
    features = np.stack([vertex[f"f_hyp_{i}"] for i in range(gaussians.features.shape[1])], -1)
    np.testing.assert_array_equal(features, gaussians.features.numpy())


def test_nerf_export_is_a_point_cloud_of_surface_features(tiny_run, tmp_path):
    out = tmp_path / "points.ply"
    assert main(["export", str(tiny_run), str(out), "--field", "nerf", "--max-points", "400"]) == 0
    vertex = PlyData.read(str(out))["vertex"]
    field = RunStore(tiny_run).load_field("nerf")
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


def test_bad_input_exits_2_and_writes_nothing(tiny_run, tmp_path, capsys):
    out = tmp_path / "x.ply"
    assert main(["export", str(tmp_path / "missing"), str(out)]) == 2
    assert "no such run directory" in capsys.readouterr().err
    untrained = tmp_path / "untrained"
    shutil.copytree(tiny_run, untrained, ignore=shutil.ignore_patterns("field"))
    assert main(["export", str(untrained), str(out), "--field", "splat"]) == 2
    assert "no trained field" in capsys.readouterr().err
    assert main(["export", str(tiny_run), str(tmp_path / "x.txt"), "--field", "splat"]) == 2
    assert main(["export", str(tiny_run), str(out), "--field", "nerf", "--max-points", "0"]) == 2
    assert main(["export", str(tiny_run), str(out), "--field", "voxels"]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["untrained"]
