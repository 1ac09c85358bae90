"""Preprocessing: masks -> containment tree -> crop features for every frame, stored in RUN/preprocess.

On-disk layout (the only place it is defined; `load_mask_data` reads it back):

    RUN/preprocess/manifest.json      format, cache key, scene path, mask generator and encoder
                                      (name, dim, spec), settings, and per split the list of images
                                      {"name", "file", "num_masks"}
    RUN/preprocess/train/NNNNN.npz    one file per train frame (what the auto-encoder trains on)
    RUN/preprocess/test/NNNNN.npz     one file per test frame (for the 2D baseline)

Each .npz (no pickles) holds, for the N kept masks of one image in ascending-area order:
    name            () str, the frame name          split         () str, "train" | "test"
    masks_packed    np.packbits of the (N, H, W) bool stack (flattened), with mask_shape (3,) int64
    features        (N, D) float32, L2-normalised
    parent          (N,) int64, immediate (smallest) parent, -1 for roots
    parents_offsets, parents_flat    CSR form of parents[k] (all containing masks, ascending area)
    children_offsets, children_flat  CSR form of children[k]
    levels          (N,) str: part | object | group | room | unknown
    region_ids      (N,) int64 (see `openhype.masks.base`), descriptions (N,) str ("" unknown)

Cache: the key hashes the scene's files, the settings that change the outputs, and the format
version. A second run with the same key reuses the outputs; any other key recomputes them. The
whole directory is written atomically, so an interrupted run leaves the previous outputs intact.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from openhype import atomic
from openhype.config import PreprocessConfig
from openhype.encoders import CropEncoder, build_encoder, encoder_from_config, normalise_rows
from openhype.errors import InputError
from openhype.hierarchy import Hierarchy, build_hierarchy, smallest_covering_mask
from openhype.masks import MaskGenerator, MaskSet, build_mask_generator
from openhype.run_dir import RunPaths

FORMAT_VERSION = 1
SPLITS = ("train", "test")


# ----------------------------------------------------------------------------------------- data types
@dataclasses.dataclass
class ImageMasks:
    """One image's masks, tree and features (N kept masks, ascending area). See the module docstring."""

    name: str
    split: str
    masks_packed: np.ndarray
    mask_shape: tuple[int, int, int]
    features: np.ndarray
    parent: np.ndarray
    parents: list[list[int]]
    children: list[list[int]]
    levels: list[str]
    region_ids: np.ndarray
    descriptions: list[str]

    def __len__(self) -> int:
        return int(self.mask_shape[0])

    @functools.cached_property
    def masks(self) -> np.ndarray:
        """(N, H, W) bool, unpacked on first access."""
        count = int(np.prod(self.mask_shape))
        return np.unpackbits(self.masks_packed, count=count).astype(bool).reshape(self.mask_shape)

    def tree(self) -> dict[int, dict[str, list[int]]]:
        """mask index -> {"parents": [...], "children": [...]}."""
        return {k: {"parents": list(self.parents[k]), "children": list(self.children[k])} for k in range(len(self))}

    def smallest_covering(self) -> np.ndarray:
        """(H, W) int64: index of the smallest mask covering each pixel, -1 where none does."""
        return smallest_covering_mask(self.masks)


@dataclasses.dataclass
class MaskData:
    """Everything `openhype preprocess` wrote: per split a list of `ImageMasks`, and the encoder."""

    train: list[ImageMasks]
    test: list[ImageMasks]
    encoder_name: str
    encoder_dim: int
    encoder_spec: dict[str, Any]
    mask_generator: dict[str, Any]
    scene_path: str
    cache_key: str

    def build_encoder(self, device: str = "auto") -> CropEncoder:
        """The encoder that made the features (for text queries in the same space)."""
        return build_encoder(self.encoder_spec, device=device)

    @functools.cached_property
    def _encoder(self) -> CropEncoder:
        return self.build_encoder()

    def encode_text(self, strings: list[str]) -> np.ndarray:
        """M strings -> (M, D) float32 unit rows, with the preprocessing encoder (built once)."""
        return self._encoder.encode_text(strings)


# ----------------------------------------------------------------------------------- one image
def _csr(lists: list[list[int]]) -> tuple[np.ndarray, np.ndarray]:
    offsets = np.zeros(len(lists) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([len(x) for x in lists])
    flat = np.array([v for x in lists for v in x], dtype=np.int64)
    return offsets, flat


def _from_csr(offsets: np.ndarray, flat: np.ndarray) -> list[list[int]]:
    return [flat[offsets[k]:offsets[k + 1]].tolist() for k in range(len(offsets) - 1)]


def image_masks(name: str, split: str, mask_set: MaskSet, hierarchy: Hierarchy,
                features: np.ndarray) -> ImageMasks:
    """Assemble one image's record; mask_set is in input order, hierarchy/features in kept order."""
    source = hierarchy.source_index
    features = normalise_rows(features, f"{name}: features")
    if features.shape[0] != len(source):
        raise InputError(f"{name}: {features.shape[0]} features for {len(source)} masks")
    return ImageMasks(
        name=name, split=split, masks_packed=np.packbits(hierarchy.masks.reshape(-1)),
        mask_shape=tuple(int(s) for s in hierarchy.masks.shape), features=features,
        parent=hierarchy.parent, parents=hierarchy.parents, children=hierarchy.children,
        levels=[mask_set.levels[i] for i in source], region_ids=mask_set.region_ids[source],
        descriptions=[mask_set.descriptions[i] for i in source])


def process_image(image: np.ndarray, frame: Any, split: str, generator: MaskGenerator,
                  encoder: CropEncoder, synthetic: Any = None, min_pixels: int = 1) -> ImageMasks:
    """Masks, tree and features of one frame's image (H, W, 3) uint8; masks with fewer than
    `min_pixels` pixels after the tree's majority filter are dropped."""
    name = getattr(frame, "name", str(frame))
    mask_set = generator.generate(image, frame)
    if len(mask_set) == 0:
        raise InputError(f"{name}: the {generator.name!r} mask generator found no masks (of at least "
                         "preprocess.min_mask_pixels pixels)")
    if synthetic is not None and not mask_set.described:
        from openhype.masks.regions import describe_with_ground_truth

        object_ids, part_ids = synthetic.load_ids(frame)
        mask_set = describe_with_ground_truth(mask_set, synthetic, object_ids, part_ids)
    try:
        hierarchy = build_hierarchy(mask_set.masks, min_area=min_pixels)
    except InputError as error:
        raise InputError(f"{name}: {error}") from None
    kept = mask_set.subset(hierarchy.source_index)
    kept.masks = hierarchy.masks  # the cleaned masks are the ones encoded and stored
    features = encoder.encode_crops(image, kept)
    return image_masks(name, split, mask_set, hierarchy, features)


def save_image_masks(path: Path, record: ImageMasks) -> None:
    parents_offsets, parents_flat = _csr(record.parents)
    children_offsets, children_flat = _csr(record.children)
    with open(path, "wb") as handle:
        np.savez_compressed(
            handle, name=np.array(record.name), split=np.array(record.split),
            masks_packed=record.masks_packed, mask_shape=np.array(record.mask_shape, dtype=np.int64),
            features=record.features.astype(np.float32), parent=record.parent.astype(np.int64),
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
                parent=data["parent"], parents=_from_csr(data["parents_offsets"], data["parents_flat"]),
                children=_from_csr(data["children_offsets"], data["children_flat"]),
                levels=[str(s) for s in data["levels"]], region_ids=data["region_ids"],
                descriptions=[str(s) for s in data["descriptions"]])
    except (OSError, KeyError, ValueError) as error:
        raise InputError(f"{path}: not a readable preprocess file ({error})") from None
    if not np.isfinite(record.features).all():
        raise InputError(f"{path}: features contain NaN or infinite values")
    if record.features.shape[0] != len(record):
        raise InputError(f"{path}: {record.features.shape[0]} features for {len(record)} masks")
    return record


# ------------------------------------------------------------------------------------- cache key
def _hash_files(root: Path, skip: Path | None = None) -> str:
    """sha256 over the relative paths and bytes of every visible file under `root`."""
    digest = hashlib.sha256()
    for path in sorted(p for p in Path(root).rglob("*") if p.is_file()):
        relative = path.relative_to(root)
        if any(part.startswith(".") for part in relative.parts):
            continue
        if skip is not None and (path == skip or skip in path.parents):
            continue
        digest.update(str(relative).encode() + b"\0")
        with open(path, "rb") as handle:
            for chunk in iter(lambda: handle.read(1 << 20), b""):
                digest.update(chunk)
        digest.update(b"\0")
    return digest.hexdigest()


def _file_identity(path: str | None) -> Any:
    """A large weight file is identified by path, size and mtime (hashing gigabytes each run is slow)."""
    if not path or not Path(path).expanduser().is_file():
        return path
    stat = Path(path).expanduser().stat()
    return {"path": str(Path(path).expanduser().resolve()), "size": stat.st_size, "mtime": stat.st_mtime_ns}


def relevant_settings(config: PreprocessConfig) -> dict[str, Any]:
    """The settings that change the outputs: the shared ones plus those of the chosen plug-ins."""
    settings: dict[str, Any] = {"masks": config.masks, "encoder": config.encoder,
                                "min_mask_pixels": config.min_mask_pixels}
    if config.masks == "sam":
        settings.update(sam_checkpoint=_file_identity(config.sam_checkpoint), sam_model_type=config.sam_model_type)
    if config.encoder == "openclip":
        settings.update(openclip_model=config.openclip_model,
                        openclip_checkpoint=_file_identity(config.openclip_checkpoint))
    if config.encoder == "label":
        from openhype.encoders.label import SENTENCE_DIM, calibrated_sigma

        sigma = config.label_noise_sigma
        settings.update(label_noise_sigma=calibrated_sigma(config.label_target_similarity, SENTENCE_DIM)
                        if sigma is None else float(sigma), label_noise_seed=config.label_noise_seed)
    return settings


def cache_key(scene_root: Path, config: PreprocessConfig, skip: Path | None = None) -> str:
    payload = {"format": FORMAT_VERSION, "scene": _hash_files(scene_root, skip), "settings": relevant_settings(config)}
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()


# --------------------------------------------------------------------------------------- the run
@dataclasses.dataclass
class PreprocessResult:
    reused: bool
    cache_key: str
    manifest: dict[str, Any]


def _read_manifest(run: RunPaths) -> dict[str, Any] | None:
    try:
        return json.loads(run.preprocess_manifest.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _outputs_complete(run: RunPaths, manifest: dict[str, Any]) -> bool:
    return all((run.preprocess / entry["file"]).is_file()
               for split in SPLITS for entry in manifest.get("splits", {}).get(split, []))


def _update_run_info(run: RunPaths, scene: Any, manifest: dict[str, Any]) -> None:
    info: dict[str, Any] = {}
    if run.run_info.exists():
        try:
            info = json.loads(run.run_info.read_text())
        except json.JSONDecodeError:
            raise InputError(f"{run.run_info}: not valid JSON") from None
    info.update(scene=str(Path(scene.root).resolve()), scene_source=scene.source,
                preprocess={"cache_key": manifest["cache_key"], "masks": manifest["mask_generator"]["name"],
                            "encoder": manifest["encoder"]["name"], "encoder_dim": manifest["encoder"]["dim"]})
    atomic.write_json(run.run_info, info)


def preprocess(scene: Any, run: RunPaths, config: PreprocessConfig, progress: bool = True,
               force: bool = False) -> PreprocessResult:
    """Preprocess every train and test frame of `scene` into `run` (see the module docstring)."""
    from tqdm import tqdm

    synthetic = getattr(scene, "synthetic", None)
    if config.encoder == "label" and synthetic is None:
        raise InputError(f"{scene.root}: --encoder label needs a synthetic scene (ground-truth descriptions); "
                         "use --encoder openclip")
    frames = {split: list(scene.split(split)) for split in SPLITS}
    if not frames["train"]:
        raise InputError(f"{scene.root}: the scene has no train frames")
    key = cache_key(Path(scene.root), config, skip=run.root.resolve())
    previous = _read_manifest(run)
    if not force and previous and previous.get("cache_key") == key and _outputs_complete(run, previous):
        _update_run_info(run, scene, previous)
        return PreprocessResult(reused=True, cache_key=key, manifest=previous)

    generator = build_mask_generator(config, scene)
    encoder = encoder_from_config(config)
    manifest: dict[str, Any] = {
        "format": FORMAT_VERSION, "cache_key": key, "scene": str(Path(scene.root).resolve()),
        "scene_source": scene.source, "mask_generator": generator.settings(),
        "encoder": {"name": encoder.name, "dim": encoder.dim, "spec": encoder.spec},
        "settings": relevant_settings(config), "splits": {split: [] for split in SPLITS},
    }
    total = sum(len(f) for f in frames.values())
    with atomic.atomic_dir(run.preprocess) as folder, \
            tqdm(total=total, desc="preprocess", unit="img", disable=not progress) as bar:
        for split in SPLITS:
            (folder / split).mkdir()
            for index, frame in enumerate(frames[split]):
                record = process_image(scene.load_image(frame), frame, split, generator, encoder, synthetic,
                                       config.min_mask_pixels)
                relative = f"{split}/{index:05d}.npz"
                save_image_masks(folder / relative, record)
                manifest["splits"][split].append({"name": record.name, "file": relative, "num_masks": len(record)})
                bar.set_postfix(masks=len(record))
                bar.update()
        atomic.write_json(folder / "manifest.json", manifest)
    _update_run_info(run, scene, manifest)
    return PreprocessResult(reused=False, cache_key=key, manifest=manifest)


def load_mask_data(run: RunPaths | str | Path, splits: Iterable[str] = SPLITS) -> MaskData:
    """Read what `preprocess` wrote into `run` (a RunPaths or the run directory)."""
    run = run if isinstance(run, RunPaths) else RunPaths(Path(run))
    manifest = _read_manifest(run)
    if manifest is None:
        raise InputError(f"{run.preprocess_manifest}: missing or unreadable; run `openhype preprocess` first")
    if manifest.get("format") != FORMAT_VERSION:
        raise InputError(f"{run.preprocess_manifest}: format {manifest.get('format')} is not {FORMAT_VERSION}; "
                         "run `openhype preprocess` again")
    records = {split: [] for split in SPLITS}
    for split in splits:
        for entry in manifest["splits"].get(split, []):
            records[split].append(load_image_masks(run.preprocess / entry["file"]))
    dims = {r.features.shape[1] for rs in records.values() for r in rs}
    if dims - {manifest["encoder"]["dim"]}:
        raise InputError(f"{run.preprocess}: feature width {sorted(dims)} does not match the encoder's "
                         f"{manifest['encoder']['dim']}")
    return MaskData(train=records["train"], test=records["test"], encoder_name=manifest["encoder"]["name"],
                    encoder_dim=int(manifest["encoder"]["dim"]), encoder_spec=manifest["encoder"]["spec"],
                    mask_generator=manifest["mask_generator"], scene_path=manifest["scene"],
                    cache_key=manifest["cache_key"])
