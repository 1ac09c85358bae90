"""PLY export/import of Gaussians: exact round trip, INRIA property order, plain plyfile reading."""

import numpy as np
import pytest
import torch
from plyfile import PlyData

from representations.splat.formats import read_splat_file
from representations.splat.gaussians import Gaussians
from representations.splat.ply import write_splat_ply

INRIA_DEGREE3 = (["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
                 + [f"f_rest_{i}" for i in range(45)]
                 + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"])


def random_gaussians(n=17, degree=3, dim=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    k = (degree + 1) ** 2
    return Gaussians(torch.randn(n, 3, generator=g), torch.randn(n, 4, generator=g),
                     torch.randn(n, 3, generator=g), torch.randn(n, generator=g),
                     torch.randn(n, 1, 3, generator=g), torch.randn(n, k - 1, 3, generator=g),
                     torch.randn(n, dim, generator=g))


def test_round_trip_is_exact_with_comments(tmp_path):
    gaussians = random_gaussians()
    path = tmp_path / "scene.ply"
    write_splat_ply(path, gaussians, comments={"curvature": 1.0, "feature_model": "label-minilm sigma=0.15"})
    loaded, comments, kind = read_splat_file(path)
    assert kind == "3dgs-ply"
    for name, value in gaussians.as_dict().items():
        assert torch.equal(getattr(loaded, name), value), name
    assert comments == {"curvature": "1.0", "feature_model": "label-minilm sigma=0.15"}
    assert not list(tmp_path.glob(".*tmp"))  # the temporary file was renamed away


def test_property_names_and_order_are_inria_then_features(tmp_path):
    path = tmp_path / "scene.ply"
    write_splat_ply(path, random_gaussians(dim=4))
    ply = PlyData.read(str(path))
    assert [e.name for e in ply.elements] == ["vertex"]
    names = [p.name for p in ply["vertex"].properties]
    assert names == INRIA_DEGREE3 + ["f_hyp_0", "f_hyp_1", "f_hyp_2", "f_hyp_3"]
    assert all(p.val_dtype in ("f4", "float32", "float") for p in ply["vertex"].properties)
    assert not ply.text and ply.byte_order == "<"


def test_reads_as_plain_3dgs_with_channel_major_rest(tmp_path):
    gaussians = random_gaussians(n=5)
    path = tmp_path / "scene.ply"
    write_splat_ply(path, gaussians)
    vertex = PlyData.read(str(path))["vertex"]
    # What a viewer does: position, DC colour, and f_rest_0..14 are the 15 red coefficients.
    xyz = np.stack([vertex["x"], vertex["y"], vertex["z"]], -1)
    np.testing.assert_array_equal(xyz, gaussians.means.numpy())
    red_rest = np.stack([vertex[f"f_rest_{i}"] for i in range(15)], -1)
    np.testing.assert_array_equal(red_rest, gaussians.shN[:, :, 0].numpy())
    np.testing.assert_array_equal(np.asarray(vertex["rot_0"]), gaussians.quats[:, 0].numpy())
    np.testing.assert_array_equal(np.asarray(vertex["opacity"]), gaussians.opacity_logits.numpy())


def test_lower_sh_degree_and_bad_input(tmp_path):
    gaussians = random_gaussians(degree=1, dim=2)
    write_splat_ply(tmp_path / "a.ply", gaussians)
    loaded, _, _ = read_splat_file(tmp_path / "a.ply")
    assert loaded.sh_degree == 1 and torch.equal(loaded.shN, gaussians.shN)
    bad = random_gaussians()
    bad.means[0, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        write_splat_ply(tmp_path / "b.ply", bad)
    assert not (tmp_path / "b.ply").exists()
    with pytest.raises(ValueError, match="comment"):
        write_splat_ply(tmp_path / "c.ply", gaussians, comments={"bad key": 1})
    (tmp_path / "d.ply").write_text("not a ply")
    with pytest.raises(ValueError, match="d.ply: not a splat file"):
        read_splat_file(tmp_path / "d.ply")
