"""Export a trained field as a PLY file with per-point hyperbolic features.

Convention: what the points are comes from the field kind's exporter (`representations.base.FieldKind`:
a splat gives its Gaussians in the 3DGS layout, a NeRF a surface point cloud); this module adds what the
features mean and writes the file with the one PLY writer (`representations.ply`), atomically. The
features `f_hyp_0..f_hyp_{D-1}` (float32) are what the field composites per pixel: tangent vectors at the
origin of the Lorentz model with curvature -c, c read from the run's auto-encoder checkpoint;
`hyperbolic.lorentz.expmap0` maps them onto the hyperboloid and the run's auto-encoder decodes them into
the feature model's space. Metadata goes into header comment lines `comment openhype <key>=<value>`
(ASCII; viewers ignore them). Bad input raises `InputError` before anything is written.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from hyperbolic import lorentz
from openhype.core import atomic
from openhype.core.config import Config
from openhype.core.device import resolve_device
from openhype.core.errors import InputError
from openhype.core.run_store import RunStore
from representations.base import ExportOptions
from representations.ply import check_output_path, write_ply
from representations.registry import export_field, field_kind


def ascii_line(value: Any) -> str:
    """One ASCII line (header comments; encoder names carry e.g. a sigma)."""
    return str(value).replace("\n", " ").replace("\r", " ").encode("ascii", "backslashreplace").decode()


def feature_comments(store: RunStore, name: str, kind: str) -> dict[str, str]:
    """The header comments every export carries: what the features are and how to decode them."""
    curvature = store.autoencoder().curvature
    return {
        "field": name,
        "kind": kind,
        "features": "f_hyp_* = tangent vectors at the origin of the Lorentz model (curvature -c); "
                    "expmap0 maps them to the hyperboloid",
        "curvature": f"{curvature:g}",
        "curvature_source": ascii_line(store.autoencoder_file),
        "boundary_radius": f"{lorentz.BOUNDARY_RADIUS / math.sqrt(curvature):.6f}",
        "feature_model": ascii_line(store.mask_data(splits=()).encoder_name),
        "decoder": "the auto-encoder of curvature_source decodes expmap0(f_hyp) into feature_model space",
    }


def ply_path(out: str | Path) -> Path:
    """`out` as the Path of a PLY to write, or `InputError` saying why it cannot be one (its name, or a
    place that cannot be written)."""
    try:
        out = check_output_path(out)
    except ValueError as error:
        raise InputError(str(error)) from None
    atomic.check_writable(out)
    return out


def write_exported_ply(out: Path, table, comments: dict[str, Any]) -> None:
    """Write a vertex table atomically; an unwritable place is bad input naming it."""
    try:
        atomic.remove_partials_of(out)  # an earlier export to `out` that was killed
        with atomic.atomic_path(out) as temporary:
            write_ply(temporary, table, {key: ascii_line(value) for key, value in comments.items()})
    except PermissionError:
        raise InputError(f"{out.parent}: not writable") from None
    except OSError as error:  # a full disk, a read-only file system
        raise InputError(f"{out}: cannot write ({error.strerror})") from None


def export_run(store: RunStore, config: Config, out: str | Path, kind: str,
               options: ExportOptions = ExportOptions()) -> dict[str, Any]:
    """Write the trained field `kind` of the run to `out` (.ply); returns a summary
    (path, field, format, points, feature_dim)."""
    out = ply_path(out)
    if options.max_points < 1:
        raise InputError(f"--max-points: must be at least 1, got {options.max_points}")
    if field_kind(kind).exporter is None:
        raise InputError(f"--field {kind}: this field kind has no exporter")
    field = store.load_field(kind, resolve_device(config.query.device, "query.device"))
    cameras = [frame.camera for frame in store.scene().split("train")]
    try:
        exported = export_field(kind, field, cameras, options)
    except ValueError as error:
        raise InputError(f"{store.field_dir(kind)}: {error}") from None
    comments = {**feature_comments(store, kind, kind), "format": exported.format, **exported.comments}
    write_exported_ply(out, exported.table, comments)
    return {"path": str(out), "field": kind, "format": exported.format, "points": len(exported),
            "feature_dim": exported.feature_dim}


def write_relevancy_ply(out: str | Path, store: RunStore, gaussians, relevancy, keep, prompt: str,
                        what: str) -> int:
    """A 3DGS PLY of the Gaussians `keep` (N,) bool selects, coloured by their relevancy (N,) to `prompt`
    (turbo, view-independent: f_dc from the colour, f_rest zero), with the INRIA properties, f_hyp_* and a
    float `relevancy` property; returns the number written."""
    import torch

    from openhype.outputs.pictures import heat
    from representations.sh import rgb_to_sh0
    from representations.splat.gaussians import Gaussians
    from representations.splat.ply import splat_table

    out = ply_path(out)
    values = relevancy.detach().cpu().double().numpy()
    colours = torch.from_numpy(heat(values)).float()
    index = torch.nonzero(torch.as_tensor(keep)).squeeze(-1)
    if len(index) == 0:
        raise InputError(f"'{prompt}': no Gaussian is above the threshold; lower --threshold")
    every = len(index) == len(values)  # no copy of every Gaussian's parameters when all are written

    def pick(tensor: torch.Tensor) -> torch.Tensor:
        return tensor if every else tensor[index]

    chosen = Gaussians(means=pick(gaussians.means), quats=pick(gaussians.quats),
                       log_scales=pick(gaussians.log_scales), opacity_logits=pick(gaussians.opacity_logits),
                       sh0=rgb_to_sh0(pick(colours))[:, None, :], shN=torch.zeros(len(index), *gaussians.shN.shape[1:]),
                       features=pick(gaussians.features))
    table = splat_table(chosen, {"relevancy": values[index.numpy()].astype("<f4")})
    comments = {**feature_comments(store, "splat", "splat"), "format": "3dgs", "query": prompt,
                "relevancy": what, "colour": "turbo colour map of the min-max scaled relevancy (f_dc; f_rest zero)"}
    write_exported_ply(out, table, comments)
    return len(table)
