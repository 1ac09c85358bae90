"""The preprocessing stage: masks -> containment tree -> crop features for every frame of a scene.

Writes RUN/preprocess in the mask data format (`openhype.core.mask_data`) through the run store. Cache: the
key hashes the scene's files, the settings that change the outputs, and the format version; it is the
folder's stamp (`openhype.core.run_store`). A second run with the same key reuses the outputs; any other key
recomputes them. The whole folder is written atomically, so an interrupted run leaves the previous
outputs intact (and the downstream artifacts they stamp stay valid).
Images are independent tasks (masks, tree and, for encoders without a noise stream, crop features), run in
this process or on Ray (`executor`); each finished one is kept in RUN/preprocess.staged under the key, so
a run interrupted (or failed) part way resumes with the images it has not finished. The staging is removed
only once the folder is written: its files are linked into the new folder, not moved, so a final write that
fails (a full disk) keeps them too. The features of the
label encoders, whose noise is one stream over the images, are encoded at the end in image order: every
executor and every resumption writes the files one uninterrupted local run writes.
Memory: one image's masks (N x H x W bytes) at a time in this process, and one batch's per Ray worker.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from openhype.core import atomic
from openhype.core.config import PreprocessConfig
from openhype.core.config_loader import keyed_settings
from openhype.core.data.frame import SPLITS
from openhype.core.errors import InputError
from openhype.core.mask_data import (
    FORMAT_VERSION,
    MANIFEST,
    ImageMasks,
    load_image_masks,
    read_manifest,
    save_image_masks,
)
from openhype.core.mask_tree import Hierarchy, build_hierarchy
from openhype.core.ray_session import EXECUTORS, check_workers
from openhype.core.run_store import RunStore
from openhype.stages.encoders import CropEncoder, encoder_from_config, normalise_rows
from openhype.stages.masks import MaskGenerator, MaskSet, build_mask_generator


# ----------------------------------------------------------------------------------------- one image
def image_masks(name: str, split: str, mask_set: MaskSet, hierarchy: Hierarchy,
                features: np.ndarray) -> ImageMasks:
    """Assemble one image's record; mask_set is in input order, hierarchy/features in kept order."""
    source = hierarchy.source_index
    features = normalise_rows(features, f"{name}: features") if features.shape[-1] else features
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


def frame_pose(frame: Any) -> np.ndarray | None:
    """The (4, 4) float64 camera-to-world pose of `frame` an encoder reads (`CropEncoder.encode_crops`), or None
    for a frame without a camera."""
    camera = getattr(frame, "camera", None)
    return None if camera is None else np.asarray(camera.camera_to_world, dtype=np.float64)


def process_image(image: np.ndarray, frame: Any, split: str, generator: MaskGenerator,
                  encoder: CropEncoder | None, synthetic: Any = None, min_pixels: int = 1) -> ImageMasks:
    """Masks, tree and features of one frame's image (H, W, 3) uint8 (without `encoder`: (N, 0) features,
    encoded later by `encoded`); masks with fewer than `min_pixels` pixels after the tree's majority filter
    are dropped."""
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
    features = np.zeros((len(kept), 0), dtype=np.float32) if encoder is None else \
        encoder.encode_crops(image, kept, frame_pose(frame))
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
                                "min_mask_pixels": config.min_mask_pixels, "downscale_factor": config.downscale_factor}
    if config.masks == "sam":
        settings.update(sam_checkpoint=_file_identity(config.sam_checkpoint), sam_model_type=config.sam_model_type,
                        sam_points_per_side=config.sam_points_per_side, sam_pred_iou_thresh=config.sam_pred_iou_thresh,
                        sam_stability_score_thresh=config.sam_stability_score_thresh)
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
    resumed: int = 0  # images found finished in RUN/preprocess.staged


KEY_FILE = "key"  # RUN/preprocess.staged/KEY_FILE: the cache key its images were made under
TASKS_PER_WORKER = 4  # images are sent to Ray in this many batches per worker (a batch builds its models once)


def encodes_in_order(config: PreprocessConfig) -> bool:
    """Whether the encoder's features depend on the images encoded before it (the label encoders draw their
    noise from one stream): then the staged images hold masks only and the features are encoded in image
    order at the end, so that any executor and any resumption give the features of one pass."""
    return config.encoder == "label"


def frame_records(scene: Any, generator: MaskGenerator, encoder: CropEncoder | None, config: PreprocessConfig,
                  jobs: list[tuple[str, int]]) -> Iterator[tuple[str, int, ImageMasks]]:
    """(split, index, record) of each job (the frame at `index` of `split`): masks, tree and, with `encoder`,
    features ((N, 0) without: `encodes_in_order`)."""
    synthetic = getattr(scene, "synthetic", None)
    frames = {split: list(scene.split(split)) for split in SPLITS}
    for split, index in jobs:
        frame = frames[split][index]
        yield split, index, process_image(scene.load_image(frame), frame, split, generator, encoder, synthetic,
                                          config.min_mask_pixels)


def _batch_records(scene_root: str, config: PreprocessConfig, jobs: list[tuple[str, int]]
                   ) -> list[tuple[str, int, ImageMasks]]:
    """One Ray task: `frame_records` of a batch of jobs, with the scene, generator and encoder built once."""
    from openhype.core.data import load_scene

    scene = load_scene(Path(scene_root), downscale_factor=config.downscale_factor)
    encoder = None if encodes_in_order(config) else encoder_from_config(config)
    return list(frame_records(scene, build_mask_generator(config, scene), encoder, config, jobs))


def ray_records(scene_root: str, config: PreprocessConfig, jobs: list[tuple[str, int]], ray_address: str | None,
                workers: int | None) -> Iterator[tuple[str, int, ImageMasks]]:
    """`frame_records` of the jobs as Ray tasks of one CPU, a batch each, yielded as batches finish (the
    workers read the scene at `scene_root`; `openhype.core.ray_session`)."""
    from openhype.core.ray_session import finished, ray_session

    with ray_session(ray_address, workers) as (ray, cpus):
        size = max(1, -(-len(jobs) // (TASKS_PER_WORKER * max(cpus, 1))))
        remote = ray.remote(num_cpus=1, max_retries=0)(_batch_records)
        refs = [remote.remote(scene_root, config, jobs[start:start + size]) for start in range(0, len(jobs), size)]
        for _, batch in finished(ray, refs, lambda ref: "preprocess"):
            yield from batch


def _staged_file(staged: Path, split: str, index: int) -> Path:
    return staged / split / f"{index:05d}.npz"


def _open_staging(store: RunStore, key: str) -> Path:
    """RUN/preprocess.staged for `key`: kept when it was started under it, emptied otherwise."""
    staged = store.preprocess_staged_dir
    key_file = staged / KEY_FILE
    if staged.is_dir() and not (key_file.is_file() and key_file.read_text() == key):
        shutil.rmtree(staged)
    for split in SPLITS:
        (staged / split).mkdir(parents=True, exist_ok=True)
    if not key_file.is_file():
        atomic.write_text(key_file, key)
    return staged


def _finished(path: Path) -> bool:
    try:
        load_image_masks(path)
    except InputError:
        return False
    return True


def encoded(record: ImageMasks, image: np.ndarray, pose: np.ndarray | None, encoder: CropEncoder) -> ImageMasks:
    """`record` with the features `encoder` gives its masks (as `process_image` encodes the kept masks)."""
    kept = MaskSet(masks=record.masks, levels=tuple(record.levels), region_ids=record.region_ids,
                   descriptions=tuple(record.descriptions))
    features = normalise_rows(encoder.encode_crops(image, kept, pose), f"{record.name}: features")
    return dataclasses.replace(record, features=features)


def preprocess(scene: Any, store: RunStore, config: PreprocessConfig, progress: bool = True,
               force: bool = False, executor: str = "local", ray_address: str | None = None,
               workers: int | None = None) -> PreprocessResult:
    """Preprocess every train and test frame of `scene` into the run (see the module docstring): each image
    on `executor` (local: in this process; ray: Ray tasks, `ray_address` a cluster or None for a local Ray of
    `workers` CPUs), each finished image kept in RUN/preprocess.staged until the whole folder is written, so
    an interrupted run resumes where it stopped."""
    from openhype.core.progress import progress_bar

    if executor not in EXECUTORS:
        raise InputError(f"--executor: unknown {executor!r} (choose from {', '.join(EXECUTORS)})")
    if executor == "local" and (ray_address is not None or workers is not None):
        raise InputError(f"{'--ray-address' if ray_address is not None else '--workers'}: only with --executor ray")
    check_workers(workers)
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

    generator = build_mask_generator(config, scene)  # a missing checkpoint, a scene it cannot read: before any task
    encoder = encoder_from_config(config)
    staged = _open_staging(store, key)
    jobs = [(split, index) for split in SPLITS for index in range(len(frames[split]))]
    todo = [job for job in jobs if not _finished(_staged_file(staged, *job))]
    total = len(jobs)
    try:
        with progress_bar(total=total, initial=total - len(todo), desc="preprocess", unit="img",
                          enabled=progress) as bar:
            if todo:
                records = frame_records(scene, generator, None if encodes_in_order(config) else encoder, config,
                                        todo) if executor == "local" else \
                    ray_records(str(scene.root), config, todo, ray_address, workers)
                for split, index, record in records:
                    with atomic.atomic_path(_staged_file(staged, split, index)) as temporary:
                        save_image_masks(temporary, record)
                    bar.set_postfix(masks=len(record), refresh=False)
                    bar.update()
        manifest = _write_outputs(scene, store, config, generator, encoder, staged, frames, key)
    finally:  # what resumes a run is its finished images: a run that finished none leaves nothing
        if not any(staged.rglob("*.npz")):
            shutil.rmtree(staged)
    shutil.rmtree(staged, ignore_errors=True)
    store.forget_inputs()
    store.save_run_info(scene)
    return PreprocessResult(reused=False, cache_key=key, manifest=manifest, resumed=total - len(todo))


def _write_outputs(scene: Any, store: RunStore, config: PreprocessConfig, generator: MaskGenerator,
                   encoder: CropEncoder, staged: Path, frames: dict[str, list], key: str) -> dict[str, Any]:
    """RUN/preprocess from the staged images, in image order: the features of `encodes_in_order` encoders,
    the noisy views' noise, the manifest and the stamp (the folder replaced at once)."""
    manifest: dict[str, Any] = {
        "format": FORMAT_VERSION, "cache_key": key, "scene": str(Path(scene.root).resolve()),
        "scene_source": scene.source, "mask_generator": generator.settings(),
        "encoder": {"name": encoder.name, "dim": encoder.dim, "spec": encoder.spec},
        "settings": relevant_settings(config), "splits": {split: [] for split in SPLITS},
    }
    noisy = noisy_views(frames["train"], config) if config.noisy_view_fraction > 0 else set()
    manifest["noisy_views"] = sorted(noisy)
    in_order = encodes_in_order(config)
    with atomic.atomic_dir(store.preprocess_dir) as folder:
        for split in SPLITS:
            (folder / split).mkdir()
            for index, frame in enumerate(frames[split]):
                source, relative = _staged_file(staged, split, index), f"{split}/{index:05d}.npz"
                record = load_image_masks(source)
                if in_order:
                    record = encoded(record, scene.load_image(frame), frame_pose(frame), encoder)
                if split == "train" and record.name in noisy:
                    record = with_feature_noise(record, config.noisy_view_sigma, config.noisy_view_seed)
                if in_order or record.name in noisy:
                    save_image_masks(folder / relative, record)
                else:  # the staged file is the final one: linked, so it is kept if the write fails after this
                    atomic.link_or_copy(source, folder / relative)
                manifest["splits"][split].append({"name": record.name, "file": relative, "num_masks": len(record)})
        atomic.write_json(folder / MANIFEST, manifest)
        store.write_preprocess_stamp(folder, key, manifest)
    return manifest
