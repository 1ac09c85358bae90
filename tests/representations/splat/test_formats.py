"""Reading the splat files other tools write: gsplat's exporter (an independent writer) writes each format, the
reader gets the same Gaussians back (exactly for the PLY, within the quantisation for the others), and damaged
files are refused with the file named, before anything large is allocated."""

import numpy as np
import pytest
import torch
from gsplat.exporter import export_splats
from plyfile import PlyData, PlyElement
from scipy.spatial import cKDTree

from representations.sh import sh0_to_rgb
from representations.splat.formats import read_splat_file
from representations.splat.gaussians import Gaussians


def scene_like(n=700, degree=3, seed=0):
    """Gaussians as a trained splat holds them (small log-scales, moderate SH), with distinct positions."""
    g = torch.Generator().manual_seed(seed)
    k = (degree + 1) ** 2
    return Gaussians(means=torch.rand(n, 3, generator=g) * 4 - 2, quats=torch.randn(n, 4, generator=g),
                     log_scales=torch.rand(n, 3, generator=g) * 3 - 6,
                     opacity_logits=torch.randn(n, generator=g) * 2, sh0=torch.randn(n, 1, 3, generator=g) * 0.5,
                     shN=torch.randn(n, k - 1, 3, generator=g) * 0.3, features=torch.zeros(n, 0))


def written(gaussians, path, fmt):
    export_splats(gaussians.means, gaussians.log_scales, gaussians.quats, gaussians.opacity_logits,
                  gaussians.sh0, gaussians.shN, format=fmt, save_to=str(path))
    return path


def matched(original, loaded):
    """`original` reordered to `loaded`'s order (the quantised writers sort by Morton code)."""
    _, index = cKDTree(original.means.numpy()).query(loaded.means.numpy())
    assert len(set(index.tolist())) == len(loaded)
    return Gaussians(**{name: value[torch.from_numpy(index)] for name, value in original.as_dict().items()})


def unit_quats(q):
    q = q / q.norm(dim=-1, keepdim=True)
    return q * torch.where(q[:, :1] < 0, -1.0, 1.0)  # q and -q are one rotation


@pytest.mark.parametrize("degree", [0, 1, 3])
def test_gsplats_ply_reads_back_exactly(tmp_path, degree):
    gaussians = scene_like(degree=degree)
    loaded, comments, kind = read_splat_file(written(gaussians, tmp_path / "s.ply", "ply"))
    assert kind == "3dgs-ply" and comments == {} and loaded.sh_degree == degree
    for name, value in gaussians.as_dict().items():
        assert torch.equal(getattr(loaded, name), value), name


def test_compressed_ply_reads_back_within_its_quantisation(tmp_path):
    gaussians = scene_like()
    loaded, _, kind = read_splat_file(written(gaussians, tmp_path / "s.compressed.ply", "ply_compressed"))
    assert kind == "compressed-ply" and loaded.sh_degree == 3
    kept = torch.sigmoid(gaussians.opacity_logits) > 1 / 255  # the writer leaves out the transparent ones
    original = matched(Gaussians(**{k: v[kept] for k, v in gaussians.as_dict().items()}), loaded)
    # 11 / 10 / 11 bits over a chunk's range: within half a step of a 1023rd of the scene's 4 units
    assert (loaded.means - original.means).abs().max() < 4 / 1023
    assert (loaded.log_scales - original.log_scales).abs().max() < 3 / 1023
    assert (unit_quats(loaded.quats) - unit_quats(original.quats)).abs().max() < 2e-3
    assert (sh0_to_rgb(loaded.sh0[:, 0]) - sh0_to_rgb(original.sh0[:, 0])).abs().max() < 1.01 / 255
    assert (torch.sigmoid(loaded.opacity_logits) - torch.sigmoid(original.opacity_logits)).abs().max() < 1.01 / 255
    assert (loaded.shN - original.shN).abs().max() <= 8 / 256 + 1e-6


def test_splat_reads_back_within_its_quantisation(tmp_path):
    gaussians = scene_like()
    loaded, _, kind = read_splat_file(written(gaussians, tmp_path / "s.splat", "splat"))
    assert kind == "splat" and loaded.sh_degree == 0 and len(loaded) == len(gaussians)
    original = matched(gaussians, loaded)
    assert torch.equal(loaded.means, original.means)
    assert torch.allclose(loaded.log_scales, original.log_scales, atol=1e-6)
    assert (unit_quats(loaded.quats) - unit_quats(original.quats)).abs().max() < 2 / 128
    colour = (0.5 + 0.28209479177387814 * original.sh0[:, 0]).clamp(0, 1)
    assert (sh0_to_rgb(loaded.sh0[:, 0]) - colour).abs().max() < 1.01 / 255
    assert (torch.sigmoid(loaded.opacity_logits) - torch.sigmoid(original.opacity_logits)).abs().max() < 1.01 / 255


def inria_ply(path, n=4, drop=(), rest=45, values=None, comments=()):
    """A 3DGS PLY written by plyfile (another writer), INRIA's properties with normals."""
    names = (["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"] + [f"f_rest_{i}" for i in range(rest)]
             + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"])
    names = [name for name in names if name not in drop]
    table = np.zeros(n, dtype=[(name, "<f4") for name in names])
    table["rot_0"] = 1.0
    for name, value in (values or {}).items():
        table[name][0] = value
    PlyData([PlyElement.describe(table, "vertex")], byte_order="<", comments=list(comments)).write(str(path))
    return path


def test_inria_ply_with_normals_and_comments(tmp_path):
    loaded, comments, _ = read_splat_file(inria_ply(tmp_path / "a.ply", comments=["openhype curvature=1.0",
                                                                                  "made by someone"]))
    assert len(loaded) == 4 and loaded.sh_degree == 3 and comments == {"curvature": "1.0"}


@pytest.mark.parametrize("make, expected", [
    (lambda p: inria_ply(p, drop=("opacity",)), "no property 'opacity'"),
    (lambda p: inria_ply(p, values={"scale_1": float("nan")}), "1 Gaussians have NaN or infinite scales"),
    (lambda p: inria_ply(p, values={"x": float("inf")}), "NaN or infinite positions"),
    (lambda p: inria_ply(p, rest=10), "10 f_rest properties"),
    (lambda p: inria_ply(p, values={"rot_0": 0.0}), "zero rotation quaternion"),
    (lambda p: p.write_bytes(inria_ply(p).read_bytes()[:-7]) and p, "truncated"),
    (lambda p: p.write_bytes(inria_ply(p).read_bytes().replace(b"element vertex 4", b"element vertex 1000000000"))
     and p, "truncated: the header declares 1,000,000,000 vertex"),
    (lambda p: p.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 0\nend_header\n") and p, "format ascii"),
    (lambda p: p.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 1\n") and p, "no end_header"),
    (lambda p: p.write_text("not a splat") and p, "not a PLY file"),
])
def test_damaged_ply_files_are_refused_naming_the_file(tmp_path, make, expected):
    path = make(tmp_path / "bad.ply")
    with pytest.raises(ValueError, match=expected) as error:
        read_splat_file(path)
    assert str(error.value).startswith(str(path))


def test_damaged_splat_files_are_refused(tmp_path):
    good = written(scene_like(n=3, degree=0), tmp_path / "s.splat", "splat")
    cut = tmp_path / "cut.splat"
    cut.write_bytes(good.read_bytes()[:-5])
    with pytest.raises(ValueError, match="cut.splat: not a .splat file"):
        read_splat_file(cut)
    flat = tmp_path / "flat.splat"
    record = bytearray(good.read_bytes())
    record[12:16] = np.float32(0.0).tobytes()  # the first Gaussian's first scale
    flat.write_bytes(bytes(record))
    with pytest.raises(ValueError, match="scales <= 0"):
        read_splat_file(flat)
    with pytest.raises(ValueError, match="no such file"):
        read_splat_file(tmp_path / "missing.splat")


def test_a_compressed_ply_with_the_wrong_chunk_count_is_refused(tmp_path):
    path = written(scene_like(n=300), tmp_path / "c.ply", "ply_compressed")
    data = path.read_bytes().replace(b"element chunk 2", b"element chunk 1", 1)
    path.write_bytes(data)
    with pytest.raises(ValueError, match="1 chunks for"):
        read_splat_file(path)
