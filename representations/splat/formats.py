"""Reading the splat files other tools write: the 3DGS PLY, SuperSplat's compressed PLY, antimatter15's .splat.

Convention: every reader returns `Gaussians` in the layout of `gaussians.py` (raw parameters: log-scales,
opacity logits, wxyz quaternions, SH coefficients), so a splat read here renders as the tool that trained
it rendered it. The format is told by content (a PLY starts with `ply`) and then by name (`.splat`); any
other file is refused. Bad input raises ValueError naming the file and what is wrong: a file fails for what
it lacks (a splat property), never for how a valid PLY spells itself.

- Any valid PLY is read, by plyfile: ascii or binary in either byte order, with extra elements (list
  properties included), extra properties and comments, which are ignored; a property of any numeric type
  is read as float32. The sizes the header declares are checked against the file before any data is read,
  so a header that declares 10^9 vertices costs nothing. A binary element without list properties is
  memory-mapped and converted column by column (a file of millions of Gaussians is not held twice); ascii
  elements and elements with list properties are read into memory by plyfile first.
- 3DGS PLY (INRIA, gsplat's exporter, nerfstudio's `ns-export gaussian-splat`, this project's export):
  element `vertex` with x, y, z, f_dc_0..2, f_rest_0..3(K-1)-1 (channel-major), opacity, scale_0..2,
  rot_0..3 and optionally nx, ny, nz (ignored) and this project's f_hyp_* features; SH degree 0-3.
- SuperSplat's compressed PLY (gsplat's `ply_compressed`): element `chunk` (per 256 Gaussians: min/max of
  position, log-scale and colour), element `vertex` (uint packed_position 11/10/11 bits, packed_rotation:
  the largest component's index in 2 bits and the other three in 10 bits each, packed_scale 11/10/11,
  packed_color 8/8/8/8 with the sigmoid opacity), optional element `sh` (uchar f_rest_*, v -> (v + 0.5)
  / 256 - 0.5) * 8).
- antimatter15's .splat: 32 bytes per Gaussian: position (3 float32), scale (3 float32, not log), colour
  and opacity (4 uint8: 255 (SH DC colour + 0.5) and 255 sigmoid), rotation (4 uint8, wxyz: 128 q + 128).
  SH degree 0.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import torch
from plyfile import PlyData, PlyListProperty, PlyParseError

from representations.ply import COMMENT_PREFIX, FEATURE_PREFIX
from representations.sh import SH_C0
from representations.splat.gaussians import Gaussians

FORMATS = ("3dgs-ply", "compressed-ply", "splat")
CHUNK_SIZE = 256  # Gaussians per chunk of the compressed PLY
SPLAT_RECORD = np.dtype([("position", "<f4", 3), ("scale", "<f4", 3), ("rgba", "u1", 4), ("rotation", "u1", 4)])
# opacities of 0 or 1 have no logit: a quantised opacity is kept this far inside (0, 1)
OPACITY_MARGIN = 0.5 / 255


def read_splat_file(path: str | Path) -> tuple[Gaussians, dict[str, str], str]:
    """The Gaussians of a splat file in any of `FORMATS` (a PLY told by its content, a .splat by its name),
    the `openhype key=value` header comments (PLY only) and the format's name."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    with path.open("rb") as stream:
        magic = stream.read(4)
    if magic == b"ply\n" or magic == b"ply\r":
        ply = read_ply(path)
        if "chunk" in ply:
            return _compressed_gaussians(path, ply), openhype_comments(ply), "compressed-ply"
        return _ply_gaussians(path, ply), openhype_comments(ply), "3dgs-ply"
    if path.suffix.lower() == ".splat":
        return _splat_gaussians(path), {}, "splat"
    raise ValueError(f"{path}: not a splat file: neither a PLY (it does not start with 'ply') nor named .splat "
                     "(the formats read: 3DGS PLY, SuperSplat's compressed PLY, antimatter15's .splat)")


def read_ply(path: Path) -> PlyData:
    """The PLY at `path` as plyfile reads it, binary elements without list properties memory-mapped
    read-only; ValueError naming the file when it is not a valid PLY or shorter than its header declares
    (checked on the header alone, before any data is read)."""
    try:
        with path.open("rb") as stream:
            # the header alone (plyfile 1.1's, pinned: one PLY grammar), to check sizes before reading data
            header = PlyData._parse_header(stream)
            held = path.stat().st_size - stream.tell()
    except (PlyParseError, ValueError) as error:
        raise ValueError(f"{path}: not a valid PLY header: {error}") from None
    needed = _least_bytes(header)
    if held < needed:
        declared = ", ".join(f"{element.count:,} {element.name}" for element in header.elements)
        raise ValueError(f"{path}: truncated: the header declares {declared} (at least {needed:,} bytes), "
                         f"the file holds {held:,} bytes after it")
    try:
        with warnings.catch_warnings():  # numpy's, on an empty ascii list: valid PLY
            warnings.filterwarnings("ignore", message="loadtxt: input contained no data")
            return PlyData.read(str(path), mmap="r")
    except (PlyParseError, ValueError) as error:
        raise ValueError(f"{path}: a truncated or corrupt PLY: {error}") from None


def _least_bytes(header: PlyData) -> int:
    """The fewest bytes the data of `header`'s elements can take: in binary each row's scalars and its lists'
    lengths, in ascii one digit and one separator per value."""
    total = 0
    for element in header.elements:
        if header.text:
            row = 2 * len(element.properties)
        else:
            row = sum(np.dtype(prop.list_dtype()[0] if isinstance(prop, PlyListProperty) else prop.dtype()).itemsize
                      for prop in element.properties)
        total += max(element.count, 0) * row
    return total


def openhype_comments(ply: PlyData) -> dict[str, str]:
    """The `openhype key=value` comments of the header, wherever they stand in it."""
    comments = {}
    for text in [*ply.comments, *(line for element in ply.elements for line in element.comments)]:
        text = text.strip()
        if text.startswith(COMMENT_PREFIX) and "=" in text:
            key, value = text[len(COMMENT_PREFIX):].split("=", 1)
            comments[key] = value
    return comments


def _sh_rest_count(count: int) -> bool:
    """Whether `count` f_rest properties are an SH degree's 0-3 higher bands (0, 9, 24 or 45)."""
    bases = count // 3 + 1
    return count % 3 == 0 and round(math.sqrt(bases)) ** 2 == bases and bases <= 16


def _finite(path: Path, name: str, values: np.ndarray) -> np.ndarray:
    bad = ~np.isfinite(values)
    if bad.any():
        rows = int(bad.reshape(len(values), -1).any(axis=1).sum())
        raise ValueError(f"{path}: {rows:,} Gaussians have NaN or infinite {name}")
    return values


def _columns(path: Path, vertex: np.ndarray, names: list[str], what: str) -> torch.Tensor:
    """(N, len(names)) float32 of the named properties (`what` they are, for messages), filled one column at a
    time from `vertex` (a memory map read once per column, whatever the file's type and byte order);
    ValueError naming the first missing one, a list property, or when any value is not finite."""
    present = vertex.dtype.names or ()
    missing = [name for name in names if name not in present]
    if missing:
        raise ValueError(f"{path}: not a 3DGS PLY: the vertex element has no property {missing[0]!r}"
                         + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""))
    stacked = np.empty((len(vertex), len(names)), dtype=np.float32)
    for index, name in enumerate(names):
        if vertex.dtype[name].kind not in "biuf":
            raise ValueError(f"{path}: the vertex property {name!r} is a list, not one number per Gaussian")
        stacked[:, index] = vertex[name]
    return torch.from_numpy(_finite(path, what, stacked))


def _element(path: Path, ply: PlyData, name: str) -> np.ndarray:
    """Element `name`'s rows (a structured array), or ValueError when the PLY has none."""
    if name not in ply:
        raise ValueError(f"{path}: the PLY has no {name} element")
    return ply[name].data


def _ply_gaussians(path: Path, ply: PlyData) -> Gaussians:
    vertex = _element(path, ply, "vertex")
    if len(vertex) == 0:
        raise ValueError(f"{path}: the PLY holds no Gaussians")
    names = vertex.dtype.names
    n_rest = sum(name.startswith("f_rest_") for name in names)
    if not _sh_rest_count(n_rest):
        raise ValueError(f"{path}: {n_rest} f_rest properties; SH degrees 0-3 have 0, 9, 24 or 45")
    n_features = sum(name.startswith(FEATURE_PREFIX) for name in names)
    n, bands = len(vertex), n_rest // 3
    # f_rest is channel-major in the file (R bands, then G, then B): read in (band, channel) order
    rest = _columns(path, vertex, [f"f_rest_{channel * bands + band}" for band in range(bands) for channel in range(3)],
                    "f_rest")
    features = (_columns(path, vertex, [f"{FEATURE_PREFIX}{i}" for i in range(n_features)], "features") if n_features
                else torch.zeros(n, 0))
    return _checked(path, Gaussians(
        means=_columns(path, vertex, ["x", "y", "z"], "positions"),
        quats=_columns(path, vertex, [f"rot_{i}" for i in range(4)], "rotations"),
        log_scales=_columns(path, vertex, ["scale_0", "scale_1", "scale_2"], "scales"),
        opacity_logits=_columns(path, vertex, ["opacity"], "opacities")[:, 0],
        sh0=_columns(path, vertex, ["f_dc_0", "f_dc_1", "f_dc_2"], "colours")[:, None, :],
        shN=rest.reshape(n, bands, 3),
        features=features,
    ))


def _unorm(packed: np.ndarray, shift: int, bits: int) -> np.ndarray:
    return ((packed >> shift) & ((1 << bits) - 1)).astype(np.float32) / ((1 << bits) - 1)


def _logit(opacity: np.ndarray) -> np.ndarray:
    p = np.clip(opacity, OPACITY_MARGIN, 1 - OPACITY_MARGIN)
    return np.log(p / (1 - p)).astype(np.float32)


def _compressed_gaussians(path: Path, ply: PlyData) -> Gaussians:
    chunk_names = ["min_x", "min_y", "min_z", "max_x", "max_y", "max_z", "min_scale_x", "min_scale_y",
                   "min_scale_z", "max_scale_x", "max_scale_y", "max_scale_z"]
    packed_names = ["packed_position", "packed_rotation", "packed_scale", "packed_color"]
    chunks, vertex = _element(path, ply, "chunk"), _element(path, ply, "vertex")
    n = len(vertex)
    if n == 0:
        raise ValueError(f"{path}: the PLY holds no Gaussians")
    if len(chunks) != -(-n // CHUNK_SIZE):
        raise ValueError(f"{path}: {len(chunks)} chunks for {n:,} Gaussians (a compressed PLY has one per "
                         f"{CHUNK_SIZE})")
    for element, names in ((chunks, chunk_names), (vertex, packed_names)):
        missing = [name for name in names if name not in (element.dtype.names or ())]
        if missing:
            raise ValueError(f"{path}: not a compressed splat PLY: no property {missing[0]!r}")
    bounds = np.stack([np.asarray(chunks[name], dtype=np.float32) for name in chunk_names], -1)
    _finite(path, "chunk bounds", bounds)
    of = np.repeat(np.arange(len(chunks)), CHUNK_SIZE)[:n]  # the chunk of each Gaussian
    low, high = bounds[of, 0:3], bounds[of, 3:6]
    scale_low, scale_high = bounds[of, 6:9], bounds[of, 9:12]

    def triple(packed: np.ndarray) -> np.ndarray:  # 11 / 10 / 11 bits
        return np.stack([_unorm(packed, 21, 11), _unorm(packed, 11, 10), _unorm(packed, 0, 11)], -1)

    position = np.asarray(vertex["packed_position"], dtype=np.uint32)
    means = low + (high - low) * triple(position)
    log_scales = scale_low + (scale_high - scale_low) * triple(np.asarray(vertex["packed_scale"], dtype=np.uint32))
    color = np.asarray(vertex["packed_color"], dtype=np.uint32)
    rgba = np.stack([_unorm(color, 24, 8), _unorm(color, 16, 8), _unorm(color, 8, 8), _unorm(color, 0, 8)], -1)
    if "min_r" in (chunks.dtype.names or ()):
        colour_bounds = np.stack([np.asarray(chunks[k], dtype=np.float32) for k in
                                  ("min_r", "min_g", "min_b", "max_r", "max_g", "max_b")], -1)
        _finite(path, "chunk bounds", colour_bounds)
        rgb = colour_bounds[of, :3] + (colour_bounds[of, 3:] - colour_bounds[of, :3]) * rgba[:, :3]
    else:  # the first version of the format: colours in [0, 1] without per-chunk bounds
        rgb = rgba[:, :3]
    rotation = np.asarray(vertex["packed_rotation"], dtype=np.uint32)
    largest = (rotation >> 30).astype(np.int64)
    others = np.stack([(_unorm(rotation, shift, 10) - 0.5) * math.sqrt(2) for shift in (20, 10, 0)], -1)
    quats = np.empty((n, 4), dtype=np.float32)
    rows = np.arange(n)
    slots = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])[largest]  # where the three others go
    quats[rows[:, None], slots] = others
    quats[rows, largest] = np.sqrt(np.clip(1.0 - (others**2).sum(-1), 0.0, None))
    shN = torch.zeros(n, 0, 3)
    if "sh" in ply:
        sh = ply["sh"].data
        names = [name for name in (sh.dtype.names or ()) if name.startswith("f_rest_")]
        if len(sh) != n or not _sh_rest_count(len(names)):
            raise ValueError(f"{path}: the sh element has {len(sh):,} rows of {len(names)} f_rest properties "
                             f"for {n:,} Gaussians (SH degrees 0-3 have 0, 9, 24 or 45)")
        quantised = np.stack([np.asarray(sh[f"f_rest_{i}"], dtype=np.float32) for i in range(len(names))], -1)
        rest = ((quantised + 0.5) / 256.0 - 0.5) * 8.0
        shN = torch.from_numpy(rest).reshape(n, 3, -1).transpose(1, 2).contiguous()
    return _checked(path, Gaussians(
        means=torch.from_numpy(_finite(path, "positions", means)), quats=torch.from_numpy(quats),
        log_scales=torch.from_numpy(_finite(path, "scales", log_scales)),
        opacity_logits=torch.from_numpy(_logit(rgba[:, 3])),
        sh0=torch.from_numpy(((rgb - 0.5) / SH_C0).astype(np.float32))[:, None, :], shN=shN,
        features=torch.zeros(n, 0)))


def _splat_gaussians(path: Path) -> Gaussians:
    size = path.stat().st_size
    if size == 0 or size % SPLAT_RECORD.itemsize:
        raise ValueError(f"{path}: not a .splat file ({size:,} bytes is not a positive multiple of the "
                         f"{SPLAT_RECORD.itemsize}-byte record; PLY files start with 'ply')")
    records = np.memmap(path, dtype=SPLAT_RECORD, mode="r")
    scales = _finite(path, "scales", np.array(records["scale"], dtype=np.float32))
    if (scales <= 0).any():
        raise ValueError(f"{path}: {int((scales <= 0).any(1).sum()):,} Gaussians have scales <= 0")
    rgba = np.asarray(records["rgba"], dtype=np.float32) / 255.0
    quats = (np.asarray(records["rotation"], dtype=np.float32) - 128.0) / 128.0
    n = len(records)
    return _checked(path, Gaussians(
        means=torch.from_numpy(_finite(path, "positions", np.array(records["position"], dtype=np.float32))),
        quats=torch.from_numpy(quats), log_scales=torch.from_numpy(np.log(scales)),
        opacity_logits=torch.from_numpy(_logit(rgba[:, 3])),
        sh0=torch.from_numpy((rgba[:, :3] - 0.5) / SH_C0)[:, None, :], shN=torch.zeros(n, 0, 3),
        features=torch.zeros(n, 0)))


def _checked(path: Path, gaussians: Gaussians) -> Gaussians:
    """`gaussians`, or ValueError when a rotation has no direction (a zero quaternion)."""
    degenerate = gaussians.quats.norm(dim=-1) < 1e-8
    if degenerate.any():
        raise ValueError(f"{path}: {int(degenerate.sum()):,} Gaussians have a zero rotation quaternion")
    return gaussians
