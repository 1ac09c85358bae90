"""Pictures people look at: relevancy heat maps over renders, geodesic strips, Poincare disks; PNG.

Convention: images are (H, W, 3) float in [0, 1] or uint8; relevancy maps (H, W) float (any range:
`heat` min-max scales each map; the geodesic strip uses one colour scale for all its panels and says
so). Hyperbolic points are Lorentz space components with curvature -c (`hyperbolic.lorentz`); the
Poincare disk is the unit disk, radius tanh(sqrt(c) d / 2) for distance d to the origin. Figures are
drawn with `matplotlib.figure.Figure` on its own Agg canvas (no pyplot, no global backend). Every
write is atomic (`openhype.core.atomic`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from matplotlib import colormaps
from PIL import Image

from hyperbolic import lorentz
from openhype.core import atomic
from openhype.core.config import Config
from openhype.core.errors import InputError
from openhype.core.run_store import RunStore
from openhype.core.scaling import min_max
from openhype.outputs.segments import SegmentLevels
from openhype.query.engine import engine_for, query_view, renders_language


def to_uint8(image: np.ndarray) -> np.ndarray:
    if image.dtype == np.uint8:
        return image
    return (np.clip(image, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


# the colour map of every relevancy the project draws: pictures, the viewer's Gaussians, `query --gaussians`
HEAT_COLORMAP = "turbo"


def heat(relevancy: np.ndarray) -> np.ndarray:
    """(...) relevancy (a map (H, W) or per Gaussian (N,)) -> (..., 3) float colours in [0, 1] of its min-max
    scaled values."""
    return colormaps[HEAT_COLORMAP](min_max(relevancy))[..., :3]


def overlay(rgb: np.ndarray, relevancy: np.ndarray, strength: float = 0.6) -> np.ndarray:
    """The heat map blended over a (dimmed) render: (H, W, 3) float."""
    base = rgb.astype(np.float64) / (255.0 if rgb.dtype == np.uint8 else 1.0)
    return (1 - strength) * base + strength * heat(relevancy)


def write_png(path: str | Path, image: np.ndarray) -> None:
    """Write (H, W, 3) float or uint8 as PNG, atomically."""
    with atomic.atomic_path(Path(path)) as temporary:
        Image.fromarray(to_uint8(image)).save(temporary, format="PNG")


def side_by_side(*images: np.ndarray, gap: int = 2) -> np.ndarray:
    """Images of one height next to each other with white gaps: (H, sum W, 3) float."""
    height = images[0].shape[0]
    spacer = np.ones((height, gap, 3))
    parts = []
    for index, image in enumerate(images):
        parts.append(to_uint8(image).astype(np.float64) / 255.0)
        if index < len(images) - 1:
            parts.append(spacer)
    return np.concatenate(parts, axis=1)


# ------------------------------------------------------------------ figures (matplotlib, no pyplot)
DISK_INCHES = (9.0, 4.8)  # figure size of the two-panel Poincare-disk picture
# Colours of the hierarchy levels in the Poincare-disk picture (openhype.stages.preprocess levels).
LEVEL_COLOURS: dict[str, str] = {"part": "#d62728", "object": "#1f77b4", "group": "#2ca02c",
                                 "room": "#9467bd", "unknown": "#7f7f7f"}


def _new_figure(width_in: float, height_in: float, dpi: int):
    """A matplotlib Figure with its own Agg canvas (no pyplot, no global backend switch)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(width_in, height_in), dpi=dpi)
    FigureCanvasAgg(figure)
    return figure


def figure_to_array(figure) -> np.ndarray:
    """Render a Figure made by `_new_figure` -> (H, W, 3) uint8."""
    figure.canvas.draw()
    return np.asarray(figure.canvas.buffer_rgba())[..., :3].copy()


def step_radii(steps: int, curvature: float = 1.0) -> np.ndarray:
    """(steps,) nominal distance to the origin of each geodesic sample, boundary (finest) first.

    Measured on `hyperbolic.lorentz.geodesic_to_origin` of a boundary point, so the labels follow the
    query's sampling exactly (k * GEODESIC_SPAN / (steps sqrt(c)), the outermost clamped to the boundary). Per pixel
    the first radius reaching the pixel's own point is that point, so these are nominal values.
    """
    boundary_point = lorentz.expmap0(torch.tensor([lorentz.BOUNDARY_RADIUS / np.sqrt(curvature)],
                                                  dtype=torch.float64), c=curvature)
    samples = lorentz.geodesic_to_origin(boundary_point, steps, c=curvature)  # (steps, 1)
    return lorentz.dist0(samples, c=curvature).numpy()


def strip_steps(steps: int, levels: int) -> np.ndarray:
    """Indices (into the boundary-first step axis) of `levels` steps evenly spread, coarse -> fine:
    from the step nearest the origin (index steps-1) to the boundary (index 0)."""
    if not 1 <= levels:
        raise ValueError(f"levels must be >= 1, got {levels}")
    picked = np.round(np.linspace(steps - 1, 0, min(levels, steps))).astype(np.int64)
    return np.unique(picked)[::-1]


def strip_inches(height: int, width: int, panels: int) -> tuple[float, float]:
    """Figure size of a geodesic strip of `panels` image panels of aspect height/width, in inches."""
    return 2.0 * panels + 0.6, 2.0 * height / width + 0.9


def geodesic_strip(rgb: np.ndarray, step_relevancy: np.ndarray, final: np.ndarray, levels: int = 5, *,
                   prompt: str = "", curvature: float = 1.0, aggregation: str = "softmax",
                   dpi: int = 100) -> np.ndarray:
    """A strip: the RGB view, relevancy at `levels` points along the geodesic (coarse -> fine), the final map.

    rgb (H, W, 3); step_relevancy (H, W, T), boundary (finest) step first as `QueryEngine.step_relevancy`
    returns it; final (H, W) the aggregated map. All relevancy panels share one colour scale (so the
    strip shows where along the geodesic the prompt scores high); each step panel is labelled with its
    step (1 = finest, as `query --step` and `--pixel` number them) and nominal hyperbolic radius. Returns
    the picture, (H', W', 3) uint8 (`strip_figure` is the figure itself).
    """
    return figure_to_array(strip_figure(rgb, step_relevancy, final, levels, prompt=prompt, curvature=curvature,
                                        aggregation=aggregation, dpi=dpi))


def strip_figure(rgb: np.ndarray, step_relevancy: np.ndarray, final: np.ndarray, levels: int = 5, *,
                 prompt: str = "", curvature: float = 1.0, aggregation: str = "softmax", dpi: int = 100):
    """The matplotlib Figure of `geodesic_strip`: its axes are the RGB panel, the step panels (coarse ->
    fine) and the final map, in that order, then the colour bar."""
    height, width = final.shape
    if step_relevancy.ndim != 3 or step_relevancy.shape[:2] != (height, width) or rgb.shape[:2] != (height, width):
        raise ValueError(f"shapes differ: rgb {rgb.shape}, step_relevancy {step_relevancy.shape}, final {final.shape}")
    steps = step_relevancy.shape[2]
    chosen = strip_steps(steps, levels)
    radii = step_radii(steps, curvature)
    low = float(min(step_relevancy[..., chosen].min(), final.min()))
    high = float(max(step_relevancy[..., chosen].max(), final.max(), low + 1e-6))

    panels = 2 + len(chosen)
    figure = _new_figure(*strip_inches(height, width, panels), dpi)
    grid = figure.add_gridspec(1, panels + 1, width_ratios=[1] * panels + [0.06],
                               left=0.01, right=0.96, top=0.78, bottom=0.04, wspace=0.06)
    axes = [figure.add_subplot(grid[0, k]) for k in range(panels)]
    axes[0].imshow(to_uint8(rgb))
    axes[0].set_title("RGB render", fontsize=8)
    image = None
    for axis, index in zip(axes[1:-1], chosen):
        image = axis.imshow(step_relevancy[..., index], cmap=HEAT_COLORMAP, vmin=low, vmax=high)
        axis.set_title(f"step {index + 1}/{steps}\nr = {radii[index]:.2f}", fontsize=8)
    image = axes[-1].imshow(final, cmap=HEAT_COLORMAP, vmin=low, vmax=high)
    axes[-1].set_title(f"final\n({aggregation})", fontsize=8)
    for axis in axes:
        axis.set_axis_off()
    colourbar = figure.colorbar(image, cax=figure.add_subplot(grid[0, panels]))
    colourbar.ax.tick_params(labelsize=6)
    figure.suptitle(f"'{prompt}': relevancy along each pixel's geodesic, origin (coarse) -> boundary (fine); "
                    f"r = hyperbolic distance to the origin (c = {curvature:g}); one colour scale",
                    fontsize=7, y=0.98)
    return figure


def origin_distances(points: np.ndarray, curvature: float = 1.0) -> np.ndarray:
    """(..., D) space components -> (...) hyperbolic distance to the origin (`hyperbolic.lorentz.dist0`)."""
    return lorentz.dist0(torch.as_tensor(np.asarray(points, dtype=np.float64)), c=curvature).numpy()


def disk_radius(distance: np.ndarray, curvature: float = 1.0) -> np.ndarray:
    """Poincare-disk radius of hyperbolic distances (`hyperbolic.lorentz.poincare_radius`)."""
    return lorentz.poincare_radius(torch.as_tensor(np.asarray(distance, dtype=np.float64)), c=curvature).numpy()


def direction_angles(points: np.ndarray) -> np.ndarray:
    """(M, D) -> (M,) angles in the plane of the first two principal components of the unit directions.

    A point at the origin (no direction) gets angle 0. With D = 2 the PCA basis is orthonormal, so the
    angles equal the true ones up to a rotation and reflection.
    """
    points = np.asarray(points, dtype=np.float64)
    norms = np.linalg.norm(points, axis=-1, keepdims=True)
    directions = np.where(norms > 0, points / np.maximum(norms, 1e-300), 0.0)
    if len(points) < 2 or points.shape[1] < 2:
        return np.zeros(len(points))
    centred = directions - directions.mean(0)
    _, _, components = np.linalg.svd(centred, full_matrices=False)
    planar = directions @ components[:2].T  # (M, 2); the uncentred directions, so the origin stays put
    return np.arctan2(planar[:, 1], planar[:, 0])


def disk_projection(points: np.ndarray, curvature: float = 1.0) -> np.ndarray:
    """(M, D) Lorentz space components -> (M, 2) in the unit Poincare disk.

    The radius is exact, |p| = tanh(sqrt(c) d / 2) (the Poincare-ball radius of each point); the angle comes
    from a PCA of the directions (`direction_angles`), so angular distances are approximate.
    """
    radius = disk_radius(origin_distances(points, curvature), curvature)
    angle = direction_angles(points)
    return np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=-1)


def _ring_distances(limit: float, count: int = 4) -> list[float]:
    """A few round hyperbolic distances below `limit` for labelled rings."""
    if limit <= 0:
        return []
    magnitude = 10.0 ** np.floor(np.log10(limit / count))
    step = next(m * magnitude for m in (1, 2, 5, 10) if limit / (m * magnitude) <= count + 1)
    return [float(v) for v in np.arange(1, int(limit / step) + 1) * step if v < limit * 0.999]


def poincare_disk(latents: np.ndarray, levels: list[str], curvature: float, path: str | Path,
                  dpi: int = 110) -> Path:
    """Write a two-panel picture of mask latents (M, D) coloured by hierarchy level; returns `path`.

    Left: the Poincare disk, radius tanh(sqrt(c) d / 2) exact, angle from a PCA of the directions, with
    rings at round hyperbolic distances d. Right: the same angles with radius d / d_max (radial hyperbolic
    distance; d_max the largest latent distance), where levels that crowd the disk's rim separate.
    """
    latents = np.asarray(latents, dtype=np.float64)
    if latents.ndim != 2 or len(latents) != len(levels):
        raise ValueError(f"latents {latents.shape} and {len(levels)} levels do not match")
    path = Path(path)
    write_png(path, figure_to_array(disk_figure(latents, levels, curvature, dpi)))
    return path


def disk_figure(latents: np.ndarray, levels: list[str], curvature: float, dpi: int = 110):
    """The matplotlib Figure of `poincare_disk`: its first axis the disk, its second the radial panel;
    one scatter collection per level present, in `LEVEL_COLOURS` order."""
    latents = np.asarray(latents, dtype=np.float64)
    if latents.ndim != 2 or len(latents) != len(levels):
        raise ValueError(f"latents {latents.shape} and {len(levels)} levels do not match")
    distance = origin_distances(latents, curvature)
    angle = direction_angles(latents)
    d_max = float(distance.max()) if len(distance) and distance.max() > 0 else 1.0
    panels = {
        "Poincare disk: radius tanh(sqrt(c) d/2) (exact)":
            (disk_radius(distance, curvature), lambda d: float(disk_radius(np.float64(d), curvature))),
        f"radial distance: radius d / d_max (d_max = {d_max:.3g})": (distance / d_max, lambda d: d / d_max),
    }
    figure = _new_figure(*DISK_INCHES, dpi)
    figure.subplots_adjust(left=0.02, right=0.98, top=0.86, bottom=0.02, wspace=0.08)
    level_array = np.asarray(levels)
    for index, (title, (radius, to_radius)) in enumerate(panels.items()):
        axis = figure.add_subplot(1, 2, index + 1)
        circle = np.linspace(0, 2 * np.pi, 256)
        axis.plot(np.cos(circle), np.sin(circle), color="black", linewidth=1.0)
        axis.text(0.0, -1.04, "ideal boundary (d = inf)" if index == 0 else "d = d_max",
                  fontsize=6, ha="center", va="top")
        ring_limit = d_max if index else min(2 * d_max, lorentz.BOUNDARY_RADIUS / np.sqrt(curvature))
        for ring in _ring_distances(ring_limit):
            ring_radius = float(to_radius(ring))
            if ring_radius >= 0.999:
                continue
            axis.plot(ring_radius * np.cos(circle), ring_radius * np.sin(circle), color="0.75",
                      linewidth=0.6, linestyle="--")
            axis.text(ring_radius * np.cos(np.pi / 4), ring_radius * np.sin(np.pi / 4), f"d={ring:g}",
                      fontsize=6, color="0.4")
        for level, colour in LEVEL_COLOURS.items():
            chosen = level_array == level
            if chosen.any():
                axis.scatter(radius[chosen] * np.cos(angle[chosen]), radius[chosen] * np.sin(angle[chosen]),
                             s=9, color=colour, label=f"{level} ({int(chosen.sum())})", alpha=0.8,
                             linewidths=0)
        axis.set_xlim(-1.05, 1.05)
        axis.set_ylim(-1.12, 1.05)
        axis.set_aspect("equal")
        axis.set_axis_off()
        axis.set_title(title, fontsize=8)
        if index == 0:
            axis.legend(loc="lower left", fontsize=6, frameon=False)
    figure.suptitle(f"{len(latents)} mask latents (Lorentz model, c = {curvature:g}) coloured by hierarchy level; "
                    "2D projection: radius exact (hyperbolic distance d to the origin), angle from PCA of "
                    "directions", fontsize=7)
    return figure


# ------------------------------------------------------------------ the pictures of a run
def picture_slug(text: str) -> str:
    """A readable, collision-free file-name part for any prompt: its ASCII letters and digits (accents
    folded), joined by '-', at most 48 characters, then 8 hex digits of the prompt's hash (so prompts that
    fold to the same letters, or have none, still get their own file)."""
    import hashlib
    import re
    import unicodedata

    folded = unicodedata.normalize("NFKD", text).encode("ascii", "ignore").decode().lower()
    readable = re.sub(r"[^a-z0-9]+", "-", folded).strip("-")[:48] or "prompt"
    return f"{readable}-{hashlib.sha256(text.encode()).hexdigest()[:8]}"


def latent_levels(latents, mask_data) -> list[str]:
    """The hierarchy level of every row of a `MaskLatents` (train masks, matched by image name)."""
    by_name = {record.name: record for record in mask_data.train}
    levels: list[str] = []
    for image, name in enumerate(latents.image_names):
        rows = latents.rows(image)
        record = by_name.get(name)
        if record is None or len(record.levels) != rows.stop - rows.start:
            raise InputError(f"latents.npz: image {name!r} does not match the preprocessed train masks; "
                             "rerun `openhype train-ae RUN`")
        levels += list(record.levels)
    return levels


def default_prompts(scene, frame) -> list[str]:
    """One object and one part prompt of a test frame: the annotated ones covering most pixels."""
    annotations = scene.synthetic.annotations(frame) if scene.synthetic is not None else []
    prompts = []
    for kind in ("object", "part"):
        of_kind = [a for a in annotations if a.kind == kind]
        if of_kind:
            prompts.append(max(of_kind, key=lambda a: int(a.mask.sum())).prompt)
    return prompts


def write_run_pictures(store: RunStore, config: Config, kind: str, prompts: list[str] | None = None,
                       view: int = 0, levels: int = 5) -> list[Path]:
    """Write the pictures of a trained run under RUN/pictures; returns their paths.

    `poincare-disk.png`: the train mask latents (`poincare_disk`); `geodesic-KIND-VIEW-PROMPT.png`: for
    each prompt on test view `view` (default prompts: `default_prompts`) the `geodesic_strip`. The view is
    rendered and decoded once for all prompts.
    """
    latents = store.latents()
    engine = engine_for(store, config.query)
    field = store.load_field(kind, engine.device)
    frames = store.scene().split("test")
    if not 0 <= view < len(frames):
        raise InputError(f"view {view}: the scene has {len(frames)} test views")
    frame = frames[view]
    prompts = default_prompts(store.scene(), frame) if prompts is None else list(prompts)
    if any(not prompt.strip() for prompt in prompts):
        raise InputError("prompts: an empty prompt")

    written = [poincare_disk(latents.latents, latent_levels(latents, store.mask_data(splits=("train",))),
                             latents.curvature, store.picture_file("poincare-disk.png"))]
    if not prompts:
        return written
    rendered = query_view(field, engine, frame.camera, renders_language(store, kind))
    for prompt in prompts:
        steps = engine.step_relevancy(rendered.decoded, prompt)
        final = engine.relevancy(rendered.decoded, prompt).cpu().numpy()
        picture = geodesic_strip(rendered.rgb, steps.cpu().numpy(), final, levels, prompt=prompt,
                                 curvature=engine.autoencoder.curvature, aggregation=engine.config.aggregation)
        path = store.picture_file(f"geodesic-{kind}-{view}-{picture_slug(prompt)}.png")
        write_png(path, picture)
        written.append(path)
    return written


def segment_colours(segments: np.ndarray) -> np.ndarray:
    """(N,) segment ids -> (N, 3) colours in [0, 1]: a distinct hue per segment, grey for none (-1)."""
    from matplotlib import colormaps

    palette = colormaps["tab20"](np.arange(20))[:, :3]
    colours = palette[np.maximum(segments, 0) % 20]
    colours[segments < 0] = 0.5
    return colours


@torch.no_grad()
def write_segments_picture(path: Path, field, device: torch.device, scene, levels: SegmentLevels,
                           nodes: list[dict[str, Any]]) -> None:
    """`openhype segment`'s picture: a test view's render beside its segments at each level, and the tree (its
    largest segments with their best phrase) in the segments' colours."""
    from matplotlib.patches import Rectangle

    frame = scene.split("test")[0] if scene.split("test") else scene.frames[0]
    rgb = field.render(frame.camera).rgb.clamp(0, 1).cpu().numpy()
    maps = []
    for segments in levels.segments:
        values = torch.from_numpy(segment_colours(segments)).float().to(device)
        colour, alpha = field.composite_values(frame.camera, values)
        shown = colour.cpu().numpy() + (1 - alpha.cpu().numpy()[..., None]) * 0.15  # the background dark
        maps.append(np.clip(shown, 0, 1))
    figure = _new_figure(14, 4.2, 100)
    grid = figure.add_gridspec(1, 4, width_ratios=[1, 1, 1, 1.3], left=0.01, right=0.99, top=0.86, bottom=0.02,
                               wspace=0.05)
    titles = ["render", "level 0 (objects)", "level 1 (parts)"]
    for column, (picture, title) in enumerate(zip([rgb, *maps], titles)):
        axis = figure.add_subplot(grid[0, column])
        axis.imshow(to_uint8(picture))
        axis.set_title(title, fontsize=8)
        axis.set_axis_off()
    axis = figure.add_subplot(grid[0, 3])
    axis.set_axis_off()
    lines = []
    for node in sorted((n for n in nodes if n["level"] == 0), key=lambda n: -len(n["gaussians"]))[:12]:
        lines.append((0, node))
        children = sorted((n for n in nodes if n["parent"] == node["id"]), key=lambda n: -len(n["gaussians"]))
        lines += [(1, child) for child in children[:3]]
    for row, (depth, node) in enumerate(lines[:36]):
        y = 1 - (row + 0.5) / 36
        colour = segment_colours(np.array([node["segment"]]))[0]  # as its level's panel shows it
        axis.add_patch(Rectangle((0.02 + 0.06 * depth, y - 0.01), 0.03, 0.02, color=colour, transform=axis.transAxes))
        label = node["labels"][0][0] if node["labels"] else "(no phrase)"
        axis.text(0.07 + 0.06 * depth, y, f"{label}  ({len(node['gaussians'])} Gaussians)", fontsize=6,
                  va="center", transform=axis.transAxes)
    axis.set_title("the tree (largest segments; best phrase)", fontsize=8)
    figure.suptitle(f"segments of the Gaussians, test view {frame.name}: level 0 and level 1 (grey: none)", fontsize=8)
    write_png(path, figure_to_array(figure))
