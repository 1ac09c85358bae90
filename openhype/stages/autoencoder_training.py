"""The auto-encoder stage: training the hyperbolic auto-encoder over per-image hierarchies.

Convention: one `ImageHierarchy` per image: `features (N, F)` language features of its masks and
`parent_index (N,)` the immediate parent of each mask within the image (-1 for roots). A batch holds
`images_per_batch` whole images; negatives never cross images (`hyperbolic.losses`). The optimiser and
schedule are the authors' (AdamW + OneCycleLR stepped every batch); the state with the lowest epoch
loss is kept. Training runs in `autoencoder.precision` (float64 by default: in float32 the kernels'
rounding grows into another latent layout) and the model is returned in float32.
`train_run_autoencoder` is the stage over a run: it trains on RUN/preprocess's train masks and stores the
model and every mask's latent and extrapolated target (RUN/autoencoder); when the stored auto-encoder's
stamp says it was made from the same masks and settings, it is reused instead.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from hyperbolic import lorentz, losses
from hyperbolic.autoencoder import AutoencoderSpec, HyperbolicAutoencoder
from openhype.core.config import AutoencoderConfig, Config
from openhype.core.config_loader import keyed_settings, to_dict
from openhype.core.errors import InputError
from openhype.core.latents import compute_mask_latents
from openhype.core.progress import progress_bar
from openhype.core.run_store import RunStore, stamp_key
from openhype.stages.mask_matching import track_targets
from openhype.stages.supervision import initial_tracks


@dataclasses.dataclass
class ImageHierarchy:
    features: torch.Tensor  # (N, F)
    parent_index: torch.Tensor  # (N,) long, -1 for roots

    def __post_init__(self) -> None:
        self.features = torch.as_tensor(self.features, dtype=torch.float32)
        self.parent_index = torch.as_tensor(self.parent_index, dtype=torch.long)
        if self.features.ndim != 2 or self.parent_index.shape != (self.features.shape[0],):
            raise InputError(f"hierarchy: features {tuple(self.features.shape)} and parent_index "
                             f"{tuple(self.parent_index.shape)} do not match (expected (N, F) and (N,))")
        if not torch.isfinite(self.features).all():
            raise InputError("hierarchy: features contain NaN or infinite values")
        if (self.parent_index >= self.features.shape[0]).any() or (self.parent_index < -1).any():
            raise InputError("hierarchy: parent_index out of range")


@dataclasses.dataclass
class AutoencoderTrainingResult:
    model: HyperbolicAutoencoder
    epoch_losses: list[float]
    best_epoch: int
    seconds_per_epoch: float


def collate(hierarchies: Sequence[ImageHierarchy]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Flatten images into one batch: features (N, F), parent_index (N,) in batch indices, image_index (N,)."""
    features, parents, images = [], [], []
    offset = 0
    for image, hierarchy in enumerate(hierarchies):
        count = hierarchy.features.shape[0]
        features.append(hierarchy.features)
        parents.append(torch.where(hierarchy.parent_index >= 0, hierarchy.parent_index + offset,
                                   hierarchy.parent_index))
        images.append(torch.full((count,), image, dtype=torch.long))
        offset += count
    return torch.cat(features), torch.cat(parents), torch.cat(images)


# `autoencoder.precision` -> the dtype training runs in
PRECISIONS = {"float32": torch.float32, "float64": torch.float64}

# `autoencoder.loss` -> the contrastive terms added to L_r
LOSS_TERMS = {"distance_angle": ("distance", "angle"), "distance": ("distance",), "angle": ("angle",)}


def autoencoder_loss(model: HyperbolicAutoencoder, features: torch.Tensor, parent_index: torch.Tensor,
                     image_index: torch.Tensor, temperature: float,
                     loss: str = "distance_angle", boundary_weight: float = 0.0,
                     boundary_masks: str = "leaves") -> dict[str, torch.Tensor]:
    """L_r plus the contrastive terms `loss` names (`LOSS_TERMS`: L_d + L_a by default) on one batch, plus
    `boundary_weight` times L_r at the boundary (where it is > 0): each leaf mask's latent pushed along its
    geodesic to the boundary (its extrapolated target, `lorentz.to_boundary`, where a query's walk starts)
    decodes to the mask's feature. Returns each term (the paper's three always, for the record) and the sum
    of the chosen ones under "total"."""
    latents, decoded = model(features)
    blocks = losses.contrast_blocks(parent_index, image_index)  # shared by both terms
    terms = {
        "reconstruction": losses.reconstruction_loss(decoded, features),
        "distance": losses.contrastive_distance_loss(latents, parent_index, image_index,
                                                     temperature=temperature, c=model.curvature, blocks=blocks),
        "angle": losses.contrastive_angle_loss(latents, parent_index, image_index,
                                               temperature=temperature, c=model.curvature, blocks=blocks),
    }
    terms["total"] = terms["reconstruction"] + sum(terms[name] for name in LOSS_TERMS[loss])
    if boundary_weight > 0:
        leaf = losses.leaves(parent_index) if boundary_masks == "leaves" else \
            torch.ones(len(parent_index), dtype=torch.bool, device=parent_index.device)
        boundary = lorentz.to_boundary(lorentz.logmap0(latents[leaf], c=model.curvature), c=model.curvature)
        terms["boundary"] = losses.reconstruction_loss(model.decode_tangent(boundary), features[leaf])
        terms["total"] = terms["total"] + boundary_weight * terms["boundary"]
    return terms


def denoised_copies(hierarchies: Sequence[ImageHierarchy], rank: int) -> list[ImageHierarchy]:
    """Each image's hierarchy again, every feature projected onto the `rank` leading principal directions
    (uncentred) of all the images' unit features and normalised: the same labels with most of the
    encoder's per-mask noise gone, as in a region's features averaged over views."""
    unit = torch.nn.functional.normalize(torch.cat([h.features for h in hierarchies]), dim=-1)
    basis = torch.linalg.svd(unit.double(), full_matrices=False).Vh[:rank].float()  # (rank, F)
    projected = torch.nn.functional.normalize(unit @ basis.T @ basis, dim=-1)
    pieces = projected.split([len(h.features) for h in hierarchies])
    return [ImageHierarchy(piece, h.parent_index) for piece, h in zip(pieces, hierarchies)]


def track_copies(hierarchies: Sequence[ImageHierarchy], labels: np.ndarray) -> list[ImageHierarchy]:
    """Each image's hierarchy again, every feature replaced by the mean unit feature of its track (`labels`
    (K,), one per mask of `hierarchies` in order, from `supervision.initial_tracks`), normalised: the input
    the consensus of features gives the auto-encoder for that mask (`mask_matching.track_targets`)."""
    unit = torch.nn.functional.normalize(torch.cat([h.features for h in hierarchies]), dim=-1)
    merged = track_targets(unit, labels).float()
    pieces = merged.split([len(h.features) for h in hierarchies])
    return [ImageHierarchy(piece, h.parent_index) for piece, h in zip(pieces, hierarchies)]


def train_autoencoder(hierarchies: Sequence[ImageHierarchy], config: AutoencoderConfig,
                      progress: bool = True, copies: Sequence[ImageHierarchy] = ()) -> AutoencoderTrainingResult:
    """Train an auto-encoder on `hierarchies` (input dimension taken from the features) and `copies` (more
    images, e.g. `track_copies`), and on the `denoised_copies` of `hierarchies` when `config.denoised_rank` > 0."""
    import time

    if not hierarchies:
        raise InputError("auto-encoder training: no image hierarchies (empty mask set)")
    input_dims = {h.features.shape[1] for h in hierarchies}
    if len(input_dims) != 1:
        raise InputError(f"auto-encoder training: images have different feature dimensions {sorted(input_dims)}")
    if config.denoised_rank > 0:
        copies = [*copies, *denoised_copies(hierarchies, config.denoised_rank)]
    hierarchies = [*hierarchies, *copies]
    spec = AutoencoderSpec(input_dim=input_dims.pop(), hidden_dims=tuple(config.hidden_dims),
                           latent_dim=config.latent_dim, curvature=config.curvature)
    dtype = PRECISIONS[config.precision]
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        model = HyperbolicAutoencoder(spec).to(dtype)  # drawn in float32, so both precisions start alike
    generator = torch.Generator().manual_seed(config.seed)
    batches_per_epoch = math.ceil(len(hierarchies) / config.images_per_batch)
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    # OneCycleLR divides by the length of its warm-up phase: keep it >= 1 step on very short runs
    total_steps = max(4, config.epochs * batches_per_epoch)
    scheduler = torch.optim.lr_scheduler.OneCycleLR(
        optimizer, max_lr=config.max_lr, total_steps=total_steps,
        pct_start=max(config.pct_start, 2.0 / total_steps), div_factor=config.div_factor,
        final_div_factor=config.final_div_factor)

    epoch_losses: list[float] = []
    best_loss, best_epoch, best_state = math.inf, -1, None
    started = time.perf_counter()
    bar = progress_bar(range(config.epochs), desc="auto-encoder", unit="epoch", enabled=progress)
    for epoch in bar:
        order = torch.randperm(len(hierarchies), generator=generator).tolist()
        running = 0.0
        for start in range(0, len(order), config.images_per_batch):
            batch = [hierarchies[i] for i in order[start:start + config.images_per_batch]]
            features, parent_index, image_index = collate(batch)
            terms = autoencoder_loss(model, features.to(dtype), parent_index, image_index,
                                     temperature=config.temperature, loss=config.loss,
                                     boundary_weight=config.boundary_weight, boundary_masks=config.boundary_masks)
            optimizer.zero_grad(set_to_none=True)
            terms["total"].backward()
            optimizer.step()
            scheduler.step()
            running += float(terms["total"].detach())
        epoch_loss = running / batches_per_epoch
        epoch_losses.append(epoch_loss)
        if epoch_loss < best_loss:
            best_loss, best_epoch = epoch_loss, epoch
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        bar.set_postfix(loss=f"{epoch_loss:.3f}", best=f"{best_loss:.3f}", refresh=False)
    seconds_per_epoch = (time.perf_counter() - started) / max(1, config.epochs)
    if best_state is not None:
        model.load_state_dict(best_state)
    model.float().eval()
    return AutoencoderTrainingResult(model, epoch_losses, best_epoch, seconds_per_epoch)


# the train settings `initial_tracks` matches by (keying the auto-encoder when it trains on `track_copies`)
MATCHING_SETTINGS = ("consensus_match_scale", "consensus_overlap", "consensus_depth_tolerance",
                     "consensus_neighbours")


def autoencoder_settings(config: Config) -> dict[str, Any]:
    """The settings the auto-encoder's stamp key covers: all of `config.autoencoder`, those added later (`loss`,
    `boundary_weight`, `denoised_rank`, `precision`, `track_copies`) only away from the values that reproduce the
    earlier training, so auto-encoders trained before they existed keep their stamps
    (`config_loader.EARLIER_VALUES`); with `track_copies`, also what the tracks are matched by (the splat's
    settings and `MATCHING_SETTINGS`)."""
    settings = keyed_settings(to_dict(config.autoencoder), "autoencoder")
    if config.autoencoder.track_copies:
        train = to_dict(config.train)
        settings["matching"] = {"splat": to_dict(config.field.of("splat")),
                                **{name: train[name] for name in MATCHING_SETTINGS}}
    return settings


def autoencoder_key(store: RunStore, config: Config) -> tuple[str, dict[str, str]]:
    """The stamp key of the run's auto-encoder under `config`, and its inputs (the preprocess digest)."""
    preprocess = store.preprocess_stamp()
    if preprocess is None:
        raise InputError(f"{store.preprocess_dir}: missing or unfinished; run `openhype preprocess SCENE "
                         f"{store.root}` first")
    inputs = {"preprocess": preprocess.digest}
    return stamp_key(autoencoder_settings(config), inputs), inputs


def train_run_autoencoder(store: RunStore, config: Config, progress: bool = True,
                          force: bool = False) -> dict[str, Any]:
    """Train (or reuse) the run's auto-encoder under `config.autoencoder`; returns a summary (images, masks,
    best loss and epoch, seconds per epoch, reused, and with `track_copies` the tracks' count and share of
    masks in a track of two or more)."""
    key, inputs = autoencoder_key(store, config)
    current = store.autoencoder_stamp()
    if not force and current is not None and current.key == key:
        return {**current.info, "reused": True}
    mask_data = store.mask_data(splits=("train",))
    hierarchies = [ImageHierarchy(record.features, record.tree.parent) for record in mask_data.train if len(record)]
    copies, found = [], {}
    if config.autoencoder.track_copies:
        labels = initial_tracks(store.scene(), mask_data, config.field.of("splat"), config.train, progress)
        sizes = np.bincount(labels)
        found = {"tracks": int((sizes > 1).sum()), "tracked_share": float((sizes[labels] > 1).mean())}
        copies = track_copies(hierarchies, labels)
    result = train_autoencoder(hierarchies, config.autoencoder, progress=progress, copies=copies)
    latents = compute_mask_latents(result.model, [r.name for r in mask_data.train],
                                   [r.features for r in mask_data.train])
    summary = {"images": len(hierarchies), "masks": len(latents.latents), "best_loss": min(result.epoch_losses),
               "best_epoch": result.best_epoch, "seconds_per_epoch": result.seconds_per_epoch, **found}
    metadata = {"encoder": mask_data.encoder_name, "epoch_losses": result.epoch_losses, **summary}
    store.save_autoencoder(result.model, metadata, latents, key, inputs, summary)
    return {**summary, "reused": False}
