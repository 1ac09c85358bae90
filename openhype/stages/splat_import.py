"""Bringing a splat trained elsewhere into a run: its Gaussians become the run's splat field, given the hierarchy
by the consensus and the lift alone (no training).

Convention: the file is any format `representations.splat.formats` reads (the 3DGS PLY of INRIA, gsplat and
nerfstudio, SuperSplat's compressed PLY, antimatter15's .splat); its Gaussians are the geometry and colour,
frozen. A nerfstudio splat lives in the frame its dataparser made (x -> scale (R x + t) of the capture's
frame, kept in `dataparser_transforms.json`): given that file, the splat is moved back into the capture's
frame (means, orientations, sizes and the SH bands). Before anything is lifted, the splat renders the train
views and its PSNR against the train images is printed; a splat whose renders are no closer to the images than
a flat image of each view's mean colour (`MIN_PSNR_GAIN`: another frame, other images) is refused with the file
that fixes it. The field is saved as field/splat with `steps` 0 and an `imported` record (file, format,
digest, Gaussians, PSNR).
"""

from __future__ import annotations

import dataclasses
import hashlib
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from openhype.core.config import Config
from openhype.core.config_loader import to_dict
from openhype.core.data.nerfstudio import read_dataparser_transforms
from openhype.core.data.scene import Scene
from openhype.core.device import resolve_device
from openhype.core.errors import InputError
from openhype.core.run_store import RunStore, stamp_key
from openhype.stages.image_metrics import psnr
from openhype.stages.supervision import build_supervision
from openhype.stages.training import (
    as_float,
    consensus_and_lift,
    keyed_train_settings,
    load_images,
    refuse_clip_target,
    resized,
)
from representations.splat.field import SplatField
from representations.splat.formats import read_splat_file
from representations.splat.gaussians import Gaussians, similarity_transformed

KIND = "splat"
CHECK_VIEWS = 8  # train views the frame check renders (evenly spaced)
CHECK_WIDTH = 320  # ... at most this wide
# dB a splat's renders of the train views must beat a flat image of each view's mean colour by (a splat that
# shows nothing of the views does not): in the capture's frame the demo's splat beats it by 11.6 dB, a tiny test
# splat of 300 steps by 1.0; left in a nerfstudio frame they fall 7.7 and 5.8 dB below it (docs/results, "Your
# own splat")
MIN_PSNR_GAIN = 0.0


def file_digest(path: Path) -> str:
    """sha256 of the file's bytes (read in blocks)."""
    digest = hashlib.sha256()
    with path.open("rb") as stream:
        for block in iter(lambda: stream.read(1 << 22), b""):
            digest.update(block)
    return digest.hexdigest()


def in_capture_frame(gaussians: Gaussians, transforms: Path) -> Gaussians:
    """`gaussians` exported in nerfstudio's frame, moved into the capture's (the dataparser map inverted)."""
    transform, scale = read_dataparser_transforms(transforms)
    rotation = torch.from_numpy(transform[:3, :3])
    translation = torch.from_numpy(transform[:3, 3])
    # x = R^T (x_ns / scale - t)
    return similarity_transformed(gaussians, rotation.T, -(rotation.T @ translation), 1.0 / scale)


@torch.no_grad()
def frame_check(field: SplatField, scene: Scene) -> dict[str, float]:
    """PSNR (dB) of the splat's renders of up to `CHECK_VIEWS` train views against their images, and of a flat
    image of each view's mean colour against them (what a splat that shows nothing of the view would reach):
    how well the splat and the run's cameras agree."""
    frames = scene.split("train")
    picked = [frames[int(i)] for i in np.unique(np.linspace(0, len(frames) - 1, min(CHECK_VIEWS, len(frames))).round())]
    rendered, flat = [], []
    for frame in picked:
        camera = frame.camera
        if camera.width > CHECK_WIDTH:
            camera = camera.scaled(CHECK_WIDTH / camera.width)
        target = resized(as_float(load_images(scene, [frame])[frame.name]), camera)
        rendered.append(psnr(field.render_rgb(camera).rgb.cpu(), target))
        flat.append(psnr(target.mean(dim=(0, 1)).expand_as(target), target))
    return {"psnr": float(np.mean(rendered)), "flat_psnr": float(np.mean(flat)), "views": len(picked)}


def import_key(config: Config, digest: str, transforms_digest: str | None, autoencoder: str) -> str:
    """The stamp key of a splat imported from a file of `digest`: the file, the frame map, the train settings
    the lifted features come from (`keyed_train_settings` of a field not trained), the background it renders
    on and the auto-encoder (which fixes the targets and their width: `field.splat.feature_dim` is not read)."""
    settings = {"kind": KIND, "imported": digest, "transforms": transforms_digest,
                "train": keyed_train_settings(config, trained=False),
                "background": list(config.field.of(KIND).background)}
    return stamp_key(settings, {"autoencoder": autoencoder})


def import_run_splat(store: RunStore, config: Config, path: Path, transforms: Path | None = None,
                     progress: bool = True, force: bool = False) -> dict[str, Any]:
    """Make the splat of file `path` (moved by nerfstudio's `transforms` when given) the run's splat field:
    check it against the train views, then the consensus and the lift. Returns the summary written to
    train.json, with `reused` (a field imported from the same file under the same settings is kept)."""
    started = time.perf_counter()
    autoencoder = store.autoencoder_stamp()
    if autoencoder is None:
        raise InputError(f"{store.autoencoder_dir}: missing or unfinished; run `openhype train-ae {store.root}` first")
    refuse_clip_target(config)
    if not path.is_file():
        raise InputError(f"{path}: no such splat file")
    if transforms is not None and not transforms.is_file():
        raise InputError(f"{transforms}: no such file (nerfstudio writes dataparser_transforms.json beside the "
                         "config.yml of its run)")
    digest = file_digest(path)
    transforms_digest = None if transforms is None else file_digest(transforms)
    key = import_key(config, digest, transforms_digest, autoencoder.digest)
    finished = store.field_stamp(KIND)
    if finished is not None and finished.key == key and not force:
        store.current_field_stamp(KIND)
        return {**store.train_info(KIND), "reused": True}
    if finished is not None and not force:
        raise InputError(f"{store.field_dir(KIND)}: holds another splat field; add --force to replace it")
    try:
        gaussians, _, file_format = read_splat_file(path)
    except ValueError as error:
        raise InputError(str(error)) from None
    if transforms is not None:
        gaussians = in_capture_frame(gaussians, transforms)
    mask_data = store.mask_data()
    supervision = build_supervision(mask_data, store.latents(), config.train)
    dim = supervision.targets.shape[1]
    splat_config = dataclasses.replace(config.field.of(KIND), sh_degree=gaussians.sh_degree, feature_dim=dim,
                                       densify=False)
    count, sh_degree = len(gaussians), gaussians.sh_degree
    scene = store.scene()
    device = resolve_device(config.train.device, "train.device")
    # the field adopts the read tensors (the file's features dropped): the Gaussians are held once from here on
    field = SplatField(splat_config, dataclasses.replace(gaussians, features=torch.zeros(count, dim)),
                       scene.scene_init().scene_scale, adopt=True).to(device).eval()
    del gaussians
    field.mark_features_untrained()
    check = frame_check(field, scene)
    if not check["psnr"] > check["flat_psnr"] + MIN_PSNR_GAIN:
        fix = ("check that --transforms is the dataparser_transforms.json of the run that trained it" if transforms
               else "a nerfstudio splat needs its dataparser_transforms.json (--transforms FILE, beside the "
                    "config.yml of its run)")
        raise InputError(f"{path}: its renders of the train views are no closer to the images than their mean "
                         f"colours (PSNR {check['psnr']:.1f} vs {check['flat_psnr']:.1f} dB): the splat is in another "
                         f"frame or of other images; {fix}")
    print(f"import: {count:,} Gaussians ({file_format}, SH degree {sh_degree}); renders of "
          f"{check['views']} train views: PSNR {check['psnr']:.1f} dB (mean colours: {check['flat_psnr']:.1f} dB)",
          file=sys.stderr)
    cameras = {record.name: scene.frame(record.name).camera for record in mask_data.train}
    found, lift = consensus_and_lift(store, config, field, mask_data, supervision, cameras, progress)
    summary = {"kind": KIND, "steps": 0, "train_s": time.perf_counter() - started, "device": str(device),
               "rgb_only": True, "imported": {"file": str(path.resolve()), "format": file_format, "digest": digest,
                                               "transforms": None if transforms is None else str(transforms.resolve()),
                                               "gaussians": count, "sh_degree": sh_degree,
                                               **check},
               "target": config.train.target, "consensus": config.train.consensus,
               "consensus_space": config.train.consensus_space, "consensus_found": found, "lift": lift}
    store.save_field(KIND, KIND, to_dict(splat_config), field, summary, key, {"autoencoder": autoencoder.digest})
    return {**summary, "reused": False}

