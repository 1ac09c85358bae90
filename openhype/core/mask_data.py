"""The mask data file format: what `openhype preprocess` writes and every later stage reads.

Loads without importing the mask generators or the encoders (the preprocessing stage imports those).
On-disk layout (the only place it is defined):

    RUN/preprocess/manifest.json      format, cache key, scene path, mask generator and encoder
                                      (name, dim, spec), settings, and per split the list of images
                                      {"name", "file", "num_masks"}
    RUN/preprocess/train/NNNNN.npz    one file per train frame (what the auto-encoder trains on)
    RUN/preprocess/test/NNNNN.npz     one file per test frame (for the 2D baseline)

Each .npz (no pickles) holds, for the N kept masks of one image in ascending-area order:
    name            () str, the frame name          split         () str, "train" | "test"
    masks_packed    np.packbits of the (N, H, W) bool stack (flattened), with mask_shape (3,) int64
    features        (N, D) float32, L2-normalised
    parent          (N,) int64, immediate (smallest) parent, -1 for roots (derived from parents)
    parents_offsets, parents_flat    CSR form of parents[k] (all containing masks, ascending area)
    children_offsets, children_flat  CSR form of children[k]
    levels          (N,) str: part | object | group | room | unknown
    region_ids      (N,) int64 (see `openhype.stages.masks.base`), descriptions (N,) str ("" unknown)
"""

from __future__ import annotations

import dataclasses
import json
import zipfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from openhype.core.data.frame import SPLITS
from openhype.core.errors import InputError
from openhype.core.mask_tree import MaskTree, smallest_covering_mask

FORMAT_VERSION = 1
MANIFEST = "manifest.json"
CHUNK_BYTES = 64 << 20  # masks unpacked at once by the passes over one image (`ImageMasks.mask_chunks`)


@dataclasses.dataclass
class ImageMasks:
    """One image's masks, tree and features (N kept masks, ascending area). See the module docstring."""

    name: str
    split: str
    masks_packed: np.ndarray
    mask_shape: tuple[int, int, int]
    features: np.ndarray
    tree: MaskTree
    levels: list[str]
    region_ids: np.ndarray
    descriptions: list[str]

    def __len__(self) -> int:
        return int(self.mask_shape[0])

    @property
    def masks(self) -> np.ndarray:
        """(N, H, W) bool, unpacked on every access and not kept (N x H x W bytes: at 100 masks of 1000 x 700,
        70 MB a view); `mask_chunks` bounds what one pass holds."""
        return self.unpacked(0, len(self))

    def unpacked(self, start: int, stop: int) -> np.ndarray:
        """(stop - start, H, W) bool: masks start..stop-1, unpacked from their bits alone."""
        area = int(self.mask_shape[1]) * int(self.mask_shape[2])
        first, last = start * area, stop * area  # bit positions in the flattened stack
        bits = np.unpackbits(self.masks_packed[first // 8:(last + 7) // 8])
        return bits[first % 8:first % 8 + last - first].astype(bool).reshape(stop - start, *self.mask_shape[1:])

    def mask_chunks(self) -> Iterator[tuple[int, np.ndarray]]:
        """(start, (n, H, W) bool) for consecutive runs of masks of at most `CHUNK_BYTES` unpacked (one at least)."""
        step = max(1, CHUNK_BYTES // max(1, int(self.mask_shape[1]) * int(self.mask_shape[2])))
        for start in range(0, len(self), step):
            yield start, self.unpacked(start, min(start + step, len(self)))

    def pixel_counts(self) -> np.ndarray:
        """(N,) int64: each mask's pixels."""
        counts = np.zeros(len(self), dtype=np.int64)
        for start, chunk in self.mask_chunks():
            counts[start:start + len(chunk)] = chunk.reshape(len(chunk), -1).sum(axis=1)
        return counts

    def smallest_covering(self) -> np.ndarray:
        """(H, W) int32: index of the smallest (first) mask covering each pixel, -1 where none does."""
        smallest = np.full(self.mask_shape[1:], -1, dtype=np.int32)
        for start, chunk in self.mask_chunks():  # chunks in order: a pixel keeps the first chunk's answer
            local = smallest_covering_mask(chunk)
            fill = (smallest < 0) & (local >= 0)
            smallest[fill] = start + local[fill]
        return smallest


@dataclasses.dataclass
class MaskData:
    """Everything `openhype preprocess` wrote: per split a list of `ImageMasks`, and what made them
    (`encoder_spec` rebuilds the encoder for text queries: `openhype.stages.encoders.build_encoder`)."""

    train: list[ImageMasks]
    test: list[ImageMasks]
    encoder_name: str
    encoder_dim: int
    encoder_spec: dict[str, Any]
    mask_generator: dict[str, Any]
    scene_path: str
    cache_key: str

    def train_features(self) -> np.ndarray:
        """(K, F) float32: every train mask's feature, image by image (the rows of the run's latents)."""
        if not self.train:
            return np.zeros((0, self.encoder_dim), dtype=np.float32)
        return np.concatenate([record.features for record in self.train]).astype(np.float32)

    def train_view_roots(self) -> np.ndarray:
        """(K,) bool: every train mask that contains all the others of its image (`MaskTree.view_roots`), in
        the order of `train_features`."""
        if not self.train:
            return np.zeros(0, dtype=bool)
        return np.concatenate([record.tree.view_roots() for record in self.train])

    def train_mask_pixels(self) -> np.ndarray:
        """(K,) int64: every train mask's pixel count, in the order of `train_features`."""
        if not self.train:
            return np.zeros(0, dtype=np.int64)
        return np.concatenate([record.pixel_counts() for record in self.train])


# ----------------------------------------------------------------------------------- one image
def _csr(lists: list[list[int]]) -> tuple[np.ndarray, np.ndarray]:
    offsets = np.zeros(len(lists) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([len(x) for x in lists])
    flat = np.array([v for x in lists for v in x], dtype=np.int64)
    return offsets, flat


def _from_csr(offsets: np.ndarray, flat: np.ndarray) -> list[list[int]]:
    return [flat[offsets[k]:offsets[k + 1]].tolist() for k in range(len(offsets) - 1)]


def save_image_masks(path: Path, record: ImageMasks) -> None:
    parents_offsets, parents_flat = _csr(record.tree.parents)
    children_offsets, children_flat = _csr(record.tree.children)
    with open(path, "wb") as handle:
        np.savez_compressed(
            handle, name=np.array(record.name), split=np.array(record.split),
            masks_packed=record.masks_packed, mask_shape=np.array(record.mask_shape, dtype=np.int64),
            features=record.features.astype(np.float32), parent=record.tree.parent,
            parents_offsets=parents_offsets, parents_flat=parents_flat,
            children_offsets=children_offsets, children_flat=children_flat,
            levels=np.array(record.levels, dtype=str), region_ids=record.region_ids.astype(np.int64),
            descriptions=np.array(record.descriptions, dtype=str))


def load_image_masks(path: Path) -> ImageMasks:
    try:
        with np.load(path, allow_pickle=False) as data:
            record = ImageMasks(
                name=str(data["name"]), split=str(data["split"]), masks_packed=data["masks_packed"],
                mask_shape=tuple(int(s) for s in data["mask_shape"]), features=data["features"],
                tree=MaskTree(_from_csr(data["parents_offsets"], data["parents_flat"]),
                              _from_csr(data["children_offsets"], data["children_flat"])),
                levels=[str(s) for s in data["levels"]], region_ids=data["region_ids"],
                descriptions=[str(s) for s in data["descriptions"]])
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as error:
        raise InputError(f"{path}: not a readable preprocess file ({error}); run `openhype preprocess` again") from None
    if not np.isfinite(record.features).all():
        raise InputError(f"{path}: features contain NaN or infinite values")
    if record.features.shape[0] != len(record):
        raise InputError(f"{path}: {record.features.shape[0]} features for {len(record)} masks")
    return record


def read_manifest(folder: str | Path) -> dict[str, Any] | None:
    """RUN/preprocess/manifest.json, or None when it is missing or unreadable."""
    try:
        return json.loads((Path(folder) / MANIFEST).read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return None


def load_mask_data(folder: str | Path, splits: Iterable[str] = SPLITS) -> MaskData:
    """Read what `preprocess` wrote into `folder` (RUN/preprocess)."""
    folder = Path(folder)
    manifest = read_manifest(folder)
    if manifest is None:
        raise InputError(f"{folder / MANIFEST}: missing or unreadable; run `openhype preprocess` first")
    if manifest.get("format") != FORMAT_VERSION:
        raise InputError(f"{folder / MANIFEST}: format {manifest.get('format')} is not {FORMAT_VERSION}; "
                         "run `openhype preprocess` again")
    records = {split: [] for split in SPLITS}
    for split in splits:
        for entry in manifest["splits"].get(split, []):
            records[split].append(load_image_masks(folder / entry["file"]))
    dims = {r.features.shape[1] for rs in records.values() for r in rs}
    if dims - {manifest["encoder"]["dim"]}:
        raise InputError(f"{folder}: feature width {sorted(dims)} does not match the encoder's "
                         f"{manifest['encoder']['dim']}")
    return MaskData(train=records["train"], test=records["test"], encoder_name=manifest["encoder"]["name"],
                    encoder_dim=int(manifest["encoder"]["dim"]), encoder_spec=manifest["encoder"]["spec"],
                    mask_generator=manifest["mask_generator"], scene_path=manifest["scene"],
                    cache_key=manifest["cache_key"])
