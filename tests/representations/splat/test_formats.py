"""Reading the splat files other tools write: gsplat's exporter (an independent writer) writes each format, the
reader gets the same Gaussians back (exactly for the PLY, within the quantisation for the others); plyfile's
writer (another) writes the 3DGS PLY in every spelling a valid PLY may take, each read back exactly; damaged
files and files of no splat format are refused with the file named, before anything large is allocated."""

import warnings

import numpy as np
import pytest
import torch
from gsplat.exporter import export_splats
from PIL import Image
from plyfile import PlyData, PlyElement
from scipy.spatial import cKDTree

from representations.sh import sh0_to_rgb
from representations.splat.formats import read_ply, read_splat_file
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


def spelled_ply(gaussians, path, byte_order="<", text=False, types=None, shuffled=False, extra=False):
    """`gaussians` as a 3DGS PLY with their f_hyp_* features, written by plyfile (not the project's writer) in
    one spelling: `byte_order`, ascii when `text`, `types` (property -> numpy type, float32 otherwise),
    the properties in reverse order when `shuffled`, and with `extra`: normals, uchar colours, an int32
    and a double property, an element with a list property before the vertex element and one after it,
    comments and obj_info."""
    n, bands = len(gaussians), gaussians.shN.shape[1]
    shN = gaussians.shN.numpy()
    columns = {**{axis: gaussians.means[:, i].numpy() for i, axis in enumerate("xyz")},
               **{f"f_dc_{c}": gaussians.sh0[:, 0, c].numpy() for c in range(3)},
               **{f"f_rest_{c * bands + j}": shN[:, j, c] for c in range(3) for j in range(bands)},  # channel-major
               "opacity": gaussians.opacity_logits.numpy(),
               **{f"scale_{i}": gaussians.log_scales[:, i].numpy() for i in range(3)},
               **{f"rot_{i}": gaussians.quats[:, i].numpy() for i in range(4)},
               **{f"f_hyp_{i}": gaussians.features[:, i].numpy() for i in range(gaussians.features.shape[1])}}
    if extra:
        rng = np.random.default_rng(1)
        columns = {"nx": np.zeros(n, np.float32), **columns, "red": rng.integers(0, 256, n).astype(np.uint8),
                   "segment": rng.integers(-9, 9, n).astype(np.int32), "confidence": rng.random(n)}
    names = list(columns)[::-1] if shuffled else list(columns)
    types = types or {}
    table = np.empty(n, dtype=[(name, types.get(name, columns[name].dtype if extra and name in
                                                    ("red", "segment", "confidence") else np.float32))
                               for name in names])
    for name in names:
        table[name] = columns[name]
    elements = [PlyElement.describe(table, "vertex", comments=["openhype curvature=1.0"])]
    if extra:
        faces = np.empty(3, dtype=[("vertex_indices", "O"), ("flag", "u1")])
        faces["vertex_indices"] = [np.array([0, 1, 2], np.int32), np.array([2, 3, 4, 5], np.int32),
                                   np.array([], np.int32)]
        faces["flag"] = [1, 0, 1]
        camera = np.array([(np.arange(6.0),)], dtype=[("intrinsics", "O")])
        elements = [PlyElement.describe(camera, "camera"), *elements, PlyElement.describe(faces, "face")]
    PlyData(elements, text=text, byte_order=byte_order, comments=["written by another tool"],
            obj_info=["num_cols 1"]).write(str(path))
    return path


SPELLINGS = {  # name -> how plyfile spells the PLY
    "little-endian": {}, "big-endian": {"byte_order": ">"}, "ascii": {"text": True},
    "double": {"types": {name: np.float64 for name in ("x", "y", "z", "opacity", "f_dc_1", "f_rest_7", "rot_2")}},
    "extra elements and properties": {"extra": True, "shuffled": True},
    "big-endian, extra": {"byte_order": ">", "extra": True},
    "ascii, extra": {"text": True, "extra": True, "shuffled": True},
}


@pytest.mark.parametrize("spelling", SPELLINGS)
def test_every_spelling_of_a_ply_reads_back_exactly(tmp_path, spelling):
    gaussians = scene_like(degree=3)
    gaussians = Gaussians(**{**gaussians.as_dict(), "features": torch.randn(len(gaussians), 5)})
    path = spelled_ply(gaussians, tmp_path / "s.ply", **SPELLINGS[spelling])
    with warnings.catch_warnings():  # nothing but the one line of a message may reach a user's terminal
        warnings.simplefilter("error")
        loaded, comments, kind = read_splat_file(path)
    assert kind == "3dgs-ply" and comments == {"curvature": "1.0"}
    for name, value in gaussians.as_dict().items():
        assert getattr(loaded, name).dtype == torch.float32 and torch.equal(getattr(loaded, name), value), name


def test_splat_properties_of_integer_types_read_as_their_values(tmp_path):
    # a writer may store quantised values in small integers: the values are what counts
    gaussians = scene_like(n=50, degree=0)
    rounded = {**gaussians.as_dict(), "opacity_logits": gaussians.opacity_logits.round().clamp(-8, 8),
               "quats": (gaussians.quats * 40).round().clamp(-127, 127)}
    rounded["quats"][:, 0] = rounded["quats"][:, 0].abs() + 1  # no zero quaternion
    gaussians = Gaussians(**rounded)
    types = {"opacity": np.int8, **{f"rot_{i}": np.int16 for i in range(4)}}
    loaded, _, _ = read_splat_file(spelled_ply(gaussians, tmp_path / "s.ply", byte_order=">", types=types))
    for name, value in gaussians.as_dict().items():
        assert torch.equal(getattr(loaded, name), value), name


@pytest.mark.parametrize("byte_order", ["<", ">"])
def test_a_binary_vertex_element_is_memory_mapped_beside_list_elements(tmp_path, byte_order):
    path = spelled_ply(scene_like(n=20), tmp_path / "s.ply", byte_order=byte_order, extra=True)
    assert isinstance(read_ply(path)["vertex"].data, np.memmap)


def test_files_of_no_splat_format_are_refused_naming_the_file_and_the_formats(tmp_path):
    photo = tmp_path / "photo.jpg"
    Image.new("RGB", (64, 48), (200, 30, 30)).save(photo)
    renamed = tmp_path / "photo.ply"
    renamed.write_bytes(photo.read_bytes())
    for path in (photo, renamed):
        with pytest.raises(ValueError) as error:
            read_splat_file(path)
        message = str(error.value)
        assert message.startswith(f"{path}: not a splat file") and "\n" not in message
        assert all(name in message for name in ("3DGS PLY", "compressed PLY", ".splat")), message


def listed_x(path):
    """The PLY at `path` with its property x made a list of one number per vertex."""
    vertex = PlyData.read(str(path))["vertex"].data
    names = vertex.dtype.names
    table = np.empty(len(vertex), dtype=[(name, "O" if name == "x" else vertex.dtype[name]) for name in names])
    for name in names:
        table[name] = [np.array([value], np.float32) for value in vertex[name]] if name == "x" else vertex[name]
    PlyData([PlyElement.describe(table, "vertex")]).write(str(path))
    return path


def declared(path, count, other):
    """The PLY at `path` with the header's element line `element COUNT` made `element OTHER`."""
    data = path.read_bytes()
    path.write_bytes(data.replace(b"element " + count + b"\n", b"element " + other + b"\n", 1))
    return path


def cut_rows(path, keep):
    """The file at `path` with its data cut after `keep` of its bytes past the header."""
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    path.write_bytes(data[:end + keep])
    return path


@pytest.mark.parametrize("make, expected", [
    (lambda p: inria_ply(p, drop=("opacity",)), "no property 'opacity'"),
    (lambda p: inria_ply(p, values={"scale_1": float("nan")}), "1 Gaussians have NaN or infinite scales"),
    (lambda p: inria_ply(p, values={"x": float("inf")}), "NaN or infinite positions"),
    (lambda p: inria_ply(p, rest=10), "10 f_rest properties"),
    (lambda p: inria_ply(p, values={"rot_0": 0.0}), "zero rotation quaternion"),
    (lambda p: p.write_bytes(inria_ply(p).read_bytes()[:-7]) and p, "truncated"),
    (lambda p: p.write_bytes(inria_ply(p).read_bytes().replace(b"element vertex 4", b"element vertex 1000000000"))
     and p, "truncated: the header declares 1,000,000,000 vertex"),
    (lambda p: declared(spelled_ply(scene_like(n=5), p, extra=True), b"face 3", b"face 1000000000"),
     "truncated: the header declares 1 camera, 5 vertex, 1,000,000,000 face"),  # lists: none allocated
    (lambda p: declared(spelled_ply(scene_like(n=5), p, text=True), b"vertex 5", b"vertex 1000000000"),
     "truncated: the header declares 1,000,000,000 vertex"),
    (lambda p: cut_rows(spelled_ply(scene_like(n=5), p, text=True), 3000), r"truncated or corrupt PLY: element "
                                                                          r"'vertex': row \d"),
    (lambda p: cut_rows(spelled_ply(scene_like(n=5), p, extra=True), 1200), "truncated"),  # lists before the vertex
    (lambda p: p.write_bytes(spelled_ply(scene_like(n=5), p, extra=True).read_bytes()[:-3]) and p,
     "truncated or corrupt PLY: element 'face'"),  # within the lists after the vertex element
    (lambda p: p.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 0\nend_header\n") and p, "holds no Gaussians"),
    (lambda p: p.write_bytes(b"ply\nformat binary_middle_endian 1.0\nelement vertex 1\nend_header\n") and p,
     "not a valid PLY header"),
    (lambda p: p.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 1\n") and p,
     "not a valid PLY header"),
    (lambda p: p.write_bytes(b"ply\nformat binary_little_endian 1.0\n\xff\xd8\xff\n") and p, "not a valid PLY header"),
    (lambda p: p.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float x\n"
                             b"end_header\n1 2\n") and p, "not a valid PLY header"),
    (lambda p: p.write_text("not a splat") and p, "not a splat file"),
    (lambda p: listed_x(inria_ply(p)), "'x' is a list"),
])
def test_damaged_ply_files_are_refused_naming_the_file(tmp_path, make, expected):
    path = make(tmp_path / "bad.ply")
    with pytest.raises(ValueError, match=expected) as error:
        read_splat_file(path)
    assert str(error.value).startswith(str(path)) and "\n" not in str(error.value)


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
