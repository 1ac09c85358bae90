"""Per-pixel feature supervision of a field from the auto-encoder's latents (or the masks' features).

Convention: every train pixel is supervised by the target of the SMALLEST mask covering it (the lowest
level of its hierarchy); pixels covered by no mask are not supervised. Targets are tangent vectors at
the origin: by default the mask latent extrapolated along its geodesic to the boundary (the paper);
`train.target = latent` uses the mask's own latent (ablation: no extrapolation); `train.target = clip`
uses the mask's encoder feature itself (the paper's CLIP row; the field renders language features).
The loss is `train.feature_loss` (`pixel_loss`): the tangent MSE (the default), the paper's geodesic field
loss of `hyperbolic.losses`, the angle + norm loss, or the geodesic at a reference radius. With
`train.consensus = matched`, `matched_targets` replaces every target, part way through training, by the
target of the mean encoder feature of the masks that show the same region in other views (matched through
the field's depth and chained into tracks; `train.consensus_space = targets` averages the targets'
directions instead), so each region has one target instead of one per view.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable

import numpy as np
import torch

from hyperbolic import losses
from openhype.core.config import TrainConfig
from openhype.core.data import Scene
from openhype.core.errors import InputError
from openhype.core.latents import MaskLatents
from openhype.core.mask_data import MaskData
from openhype.stages.mask_matching import ViewGeometry, consensus_targets, scored_matches, track_targets, tracks
from representations.base import Camera, SceneField

PixelLoss = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # (P, D), (P, D) -> (P,)


@dataclasses.dataclass
class FeatureSupervision:
    """Per-pixel feature targets of the train frames.

    targets: (K, D) target tangent vectors (one per mask); index_maps: frame name -> (H, W) long index
    into `targets`, -1 where no mask covers the pixel (not supervised); loss: per-pixel loss.
    """

    targets: torch.Tensor
    index_maps: dict[str, torch.Tensor]
    loss: PixelLoss
    weight: float = 1.0

    def to(self, device: torch.device) -> FeatureSupervision:
        return FeatureSupervision(self.targets.to(device), {k: v.to(device) for k, v in self.index_maps.items()},
                                  self.loss, self.weight)


LANGUAGE_LOSSES = ("tangent_mse", "angle_norm")  # losses that make sense on encoder features (target clip)


def pixel_loss(config: TrainConfig, curvature: float) -> PixelLoss:
    """The per-pixel loss `config.feature_loss` names: (P, D), (P, D) -> (P,)."""
    name = config.feature_loss
    if name == "geodesic":
        return functools.partial(losses.field_feature_loss, c=curvature)
    if name == "tangent_mse":
        return losses.tangent_mse_loss
    if name == "angle_norm":
        return losses.angle_norm_loss
    if name == "geodesic_at_radius":
        return functools.partial(losses.geodesic_at_radius_loss, radius=config.reference_radius, c=curvature)
    raise ValueError(f"train.feature_loss: no loss {name!r}")


def build_supervision(mask_data: MaskData, latents: MaskLatents, config: TrainConfig) -> FeatureSupervision:
    """Index maps (train frame -> (H, W) row of the target table) and the target table (M, D)."""
    if [r.name for r in mask_data.train] != latents.image_names:
        raise InputError("RUN/autoencoder/latents.npz does not match RUN/preprocess (run `openhype train-ae` again)")
    if config.target == "clip" and config.feature_loss not in LANGUAGE_LOSSES:
        raise InputError(f"train.feature_loss: {config.feature_loss} is a loss on hyperbolic features; with "
                         f"train.target=clip use {' or '.join(LANGUAGE_LOSSES)}")
    if config.target == "clip":
        table = torch.from_numpy(mask_data.train_features()).float()
    else:
        table = torch.from_numpy(latents.targets if config.target == "extrapolated" else latents.tangents).float()
        table = with_roots_at_origin(table, mask_data.train_view_roots(), config.root_target)
    index_maps = {}
    for image, record in enumerate(mask_data.train):
        smallest = torch.from_numpy(record.smallest_covering()) if len(record) else None
        if smallest is None:
            continue
        rows = latents.rows(image)
        index_maps[record.name] = torch.where(smallest >= 0, smallest + rows.start, smallest)
    return FeatureSupervision(table, index_maps, pixel_loss(config, latents.curvature), config.feature_loss_weight)


def with_roots_at_origin(targets: torch.Tensor, roots: np.ndarray, root_target: str) -> torch.Tensor:
    """(K, D) targets with the `roots` (K,) bool rows (`MaskTree.view_roots`) at the origin (zero) under
    `root_target` (`train.root_target`) = origin; `targets` itself otherwise (a copy where changed)."""
    if root_target != "origin" or not roots.any():
        return targets
    targets = targets.clone()
    targets[torch.from_numpy(roots).to(targets.device)] = 0
    return targets


def nearest_resized(values: torch.Tensor, camera: Camera) -> torch.Tensor:
    """(..., H, W) values sampled at the pixel centres of the camera's resolution (nearest): index maps
    and masks at a training view's size."""
    height, width = values.shape[-2:]
    if (height, width) == (camera.height, camera.width):
        return values
    device = values.device
    rows = ((torch.arange(camera.height, device=device) + 0.5) * height / camera.height).long().clamp_max(height - 1)
    cols = ((torch.arange(camera.width, device=device) + 0.5) * width / camera.width).long().clamp_max(width - 1)
    return values[..., rows[:, None], cols[None, :]]


MATCH_OPACITY = 0.5  # pixels the field renders less opaque than this have no depth to match by


@torch.no_grad()
def match_geometry(field: SceneField, cameras: list[Camera], mask_data: MaskData,
                   scale: float) -> list[ViewGeometry]:
    """What matching needs of each train record (in order, with its camera in `cameras`): the depth `field`
    renders at `scale` of the resolution (0 below `MATCH_OPACITY`) and the masks sampled there (unpacked a
    chunk at a time at full size; kept as bits at the small one)."""
    was_training = field.training
    field.eval()
    views = []
    for record, camera in zip(mask_data.train, cameras):
        small = camera.scaled(scale)
        out = field.render_rgb(small)  # depth and opacity are all matching reads: no feature channels
        depth = torch.where(out.opacity > MATCH_OPACITY, out.depth, torch.zeros_like(out.depth)).cpu()
        masks = np.zeros((len(record), small.height, small.width), dtype=bool)
        for start, chunk in record.mask_chunks():
            masks[start:start + len(chunk)] = nearest_resized(torch.from_numpy(chunk), small).numpy()
        views.append(ViewGeometry.of(small, depth, masks))
    field.train(was_training)
    return views


def initial_tracks(scene: Scene, mask_data: MaskData, field_config, config: TrainConfig,
                   progress: bool = False) -> np.ndarray:
    """(K,) the track of each train mask (`mask_matching.tracks`, rows in the train records' order), the
    masks matched as `matched_targets` matches them but through the depth of the untrained splat the scene's
    points initialise (`field_config`: the splat's settings; drawn with seed 0, whatever `train.seed`): what
    the auto-encoder's `track_copies` read before any field is trained. Memory: one view's depth and masks at
    `train.consensus_match_scale` at a time, plus every view's masks as bits at that scale."""
    from representations.registry import build_field

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        field = build_field("splat", field_config, scene.scene_init())
    cameras = [scene.frame(record.name).camera for record in mask_data.train]
    views = match_geometry(field, cameras, mask_data, config.consensus_match_scale)
    edges, scores = scored_matches(views, config.consensus_overlap, config.consensus_depth_tolerance,
                                   config.consensus_neighbours, progress=progress)
    return tracks(edges, scores, np.repeat(np.arange(len(views)), [view.count for view in views]))


# The train masks' encoder features (K, F) -> their (K, D) supervision targets (`train.target`), for the
# consensus of features: the run's auto-encoder (`openhype.core.latents.encode_masks`).
FeatureTargets = Callable[[torch.Tensor], torch.Tensor]


def matched_targets(field: SceneField, cameras: list[Camera], mask_data: MaskData, targets: torch.Tensor,
                    config: TrainConfig, progress: bool = False, encode: FeatureTargets | None = None
                    ) -> tuple[torch.Tensor, dict[str, float]]:
    """(K, D) targets (rows in the train records' mask order, as `build_supervision`'s table) -> their
    multi-view consensus (`mask_matching.track_targets` or `consensus_targets`) and what matching found: the train masks
    matched through the field's depth (`match_geometry`). With `train.consensus_space = features` the
    masks' encoder features are merged and `encode` turns them into targets (not needed for
    `train.target = clip`, whose targets are the features). Each mask is averaged over its track
    (`train.consensus_sets = tracks`, `mask_matching.tracks`) or its direct matches."""
    started = time.perf_counter()
    views = match_geometry(field, cameras, mask_data, config.consensus_match_scale)
    edges, scores = scored_matches(views, config.consensus_overlap, config.consensus_depth_tolerance,
                                   config.consensus_neighbours, progress=progress)
    matched = np.zeros(len(targets), dtype=bool)
    matched[edges.reshape(-1)] = True
    info = {"matches": int(len(edges)), "matched_share": float(matched.mean()) if len(matched) else 0.0}
    # area: a view that shows a mask by more pixels counts for more (a small or partly hidden view of a
    # region is the one a crop encoder reads most by its surroundings)
    weights = torch.from_numpy(mask_data.train_mask_pixels()).double() if config.consensus_weight == "area" else None
    labels = None
    if config.consensus_sets == "tracks":
        labels = tracks(edges, scores, np.repeat(np.arange(len(views)), [view.count for view in views]))
        info["tracks"] = int(len(np.unique(labels[matched]))) if matched.any() else 0

    def merged(values: torch.Tensor) -> torch.Tensor:  # each row's set: its track, or itself and its matches
        if labels is not None:
            return track_targets(values, labels, config.consensus_average, weights)
        return consensus_targets(values, edges, config.consensus_average, weights)

    if config.consensus_space == "features" and config.target != "clip":
        if encode is None:
            raise ValueError("matched_targets: train.consensus_space=features needs `encode`")
        features = torch.from_numpy(mask_data.train_features())
        # unit rows (mask_data) stay unit
        new_targets = encode(merged(features).to(targets.device)).to(targets.dtype)
        new_targets = with_roots_at_origin(new_targets, mask_data.train_view_roots(), config.root_target)
    else:
        new_targets = merged(targets.cpu()).to(targets.device)
    info["seconds"] = time.perf_counter() - started
    return new_targets, info
