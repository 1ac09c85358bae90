"""The preprocessing stage: masks -> containment tree -> crop features for every frame of a scene.

Writes RUN/preprocess in the mask data format (`openhype.core.mask_data`) through the run store. Cache: the
key hashes the scene's files, the settings that change the outputs, and the format version; it is the
folder's stamp (`openhype.core.run_store`). A second run with the same key reuses the outputs; any other key
recomputes them. The whole folder is written atomically, so an interrupted run leaves the previous
outputs intact (and the downstream artifacts they stamp stay valid).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from openhype.core import atomic
from openhype.core.config import PreprocessConfig
from openhype.core.config_loader import keyed_settings
from openhype.core.data.frame import SPLITS
from openhype.core.errors import InputError
from openhype.core.mask_data import FORMAT_VERSION, MANIFEST, ImageMasks, read_manifest, save_image_masks
from openhype.core.mask_tree import Hierarchy, build_hierarchy
from openhype.core.run_store import RunStore
from openhype.stages.encoders import CropEncoder, encoder_from_config, normalise_rows
from openhype.stages.masks import MaskGenerator, MaskSet, build_mask_generator


# ----------------------------------------------------------------------------------------- one image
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
        tree=hierarchy.tree,
        levels=[mask_set.levels[i] for i in source], region_ids=mask_set.region_ids[source],
        descriptions=[mask_set.descriptions[i] for i in source])


def cleaned_masks(mask_set: MaskSet, name: str, min_pixels: int = 1) -> tuple[MaskSet, Hierarchy]:
    """The masks of `mask_set` that its containment tree keeps (fewer than `min_pixels` pixels after the
    tree's majority filter: dropped), in the tree's order with the cleaned masks in place of the raw ones,
    and the tree; `name` (the image's) prefixes a tree's error."""
    try:
        hierarchy = build_hierarchy(mask_set.masks, min_area=min_pixels)
    except InputError as error:
        raise InputError(f"{name}: {error}") from None
    kept = mask_set.subset(hierarchy.source_index)
    kept.masks = hierarchy.masks  # the cleaned masks are the ones encoded and stored
    return kept, hierarchy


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
        from openhype.stages.masks.regions import describe_with_ground_truth

        object_ids, part_ids = synthetic.load_ids(frame)
        mask_set = describe_with_ground_truth(mask_set, synthetic, object_ids, part_ids)
    kept, hierarchy = cleaned_masks(mask_set, name, min_pixels)
    camera = getattr(frame, "camera", None)
    pose = None if camera is None else np.asarray(camera.camera_to_world, dtype=np.float64)
    features = encoder.encode_crops(image, kept, pose)
    return image_masks(name, split, mask_set, hierarchy, features)


def noisy_views(frames: list, config: PreprocessConfig) -> set[str]:
    """The names of the train frames whose features get the noisy-view study's noise (a seeded draw of
    round(fraction * count) frames)."""
    count = int(round(config.noisy_view_fraction * len(frames)))
    chosen = np.random.default_rng(config.noisy_view_seed).permutation(len(frames))[:count]
    return {frames[int(index)].name for index in chosen}


def with_feature_noise(record: ImageMasks, sigma: float, seed: int) -> ImageMasks:
    """`record` with N(0, sigma^2) added to every feature element, rows re-normalised (the paper's noisy
    views: at sigma 0.2 on 512-d CLIP features a feature keeps a cosine of ~0.22 to its clean self)."""
    rng = np.random.default_rng([seed, zlib.crc32(record.name.encode())])
    noisy = record.features + rng.normal(0.0, sigma, record.features.shape).astype(np.float32)
    return dataclasses.replace(record, features=normalise_rows(noisy, f"{record.name}: noisy features"))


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
    if config.noisy_view_fraction > 0:
        settings.update(noisy_view_fraction=config.noisy_view_fraction, noisy_view_sigma=config.noisy_view_sigma,
                        noisy_view_seed=config.noisy_view_seed)
    if config.encoder == "label":
        from openhype.stages.encoders.label import SENTENCE_DIM, calibrated_sigma

        sigma = config.label_noise_sigma
        settings.update(label_noise_sigma=calibrated_sigma(config.label_target_similarity, SENTENCE_DIM)
                        if sigma is None else float(sigma), label_noise_seed=config.label_noise_seed,
                        label_model=config.label_model)
    return keyed_settings(settings, "preprocess")


def cache_key(scene_root: Path, config: PreprocessConfig, skip: Path | None = None) -> str:
    payload = {"format": FORMAT_VERSION, "scene": _hash_files(scene_root, skip), "settings": relevant_settings(config)}
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()


# --------------------------------------------------------------------------------------- the run
@dataclasses.dataclass
class PreprocessResult:
    reused: bool
    cache_key: str
    manifest: dict[str, Any]


def preprocess(scene: Any, store: RunStore, config: PreprocessConfig, progress: bool = True,
               force: bool = False) -> PreprocessResult:
    """Preprocess every train and test frame of `scene` into the run (see the module docstring)."""
    from openhype.core.progress import progress_bar

    synthetic = getattr(scene, "synthetic", None)
    if config.encoder == "label" and synthetic is None:
        raise InputError(f"{scene.root}: --encoder label needs a synthetic scene (ground-truth descriptions); "
                         "use --encoder openclip")
    frames = {split: list(scene.split(split)) for split in SPLITS}
    if not frames["train"]:
        raise InputError(f"{scene.root}: the scene has no train frames")
    store.check_writable_location(Path(scene.root))
    key = cache_key(Path(scene.root), config, skip=store.root.resolve())
    if not force and store.preprocess_current(key):
        store.save_run_info(scene)
        return PreprocessResult(reused=True, cache_key=key, manifest=read_manifest(store.preprocess_dir))

    generator = build_mask_generator(config, scene)
    encoder = encoder_from_config(config)
    manifest: dict[str, Any] = {
        "format": FORMAT_VERSION, "cache_key": key, "scene": str(Path(scene.root).resolve()),
        "scene_source": scene.source, "mask_generator": generator.settings(),
        "encoder": {"name": encoder.name, "dim": encoder.dim, "spec": encoder.spec},
        "settings": relevant_settings(config), "splits": {split: [] for split in SPLITS},
    }
    total = sum(len(f) for f in frames.values())
    noisy = noisy_views(frames["train"], config) if config.noisy_view_fraction > 0 else set()
    manifest["noisy_views"] = sorted(noisy)
    with atomic.atomic_dir(store.preprocess_dir) as folder, \
            progress_bar(total=total, desc="preprocess", unit="img", enabled=progress) as bar:
        for split in SPLITS:
            (folder / split).mkdir()
            for index, frame in enumerate(frames[split]):
                record = process_image(scene.load_image(frame), frame, split, generator, encoder, synthetic,
                                       config.min_mask_pixels)
                if split == "train" and record.name in noisy:
                    record = with_feature_noise(record, config.noisy_view_sigma, config.noisy_view_seed)
                relative = f"{split}/{index:05d}.npz"
                save_image_masks(folder / relative, record)
                manifest["splits"][split].append({"name": record.name, "file": relative, "num_masks": len(record)})
                bar.set_postfix(masks=len(record), refresh=False)
                bar.update()
        atomic.write_json(folder / MANIFEST, manifest)
        store.write_preprocess_stamp(folder, key, manifest)
    store.forget_inputs()
    store.save_run_info(scene)
    return PreprocessResult(reused=False, cache_key=key, manifest=manifest)


