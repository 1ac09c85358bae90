"""Round trips of a run's splat through the formats other tools write, imported into fresh runs of its scene.

The splat of RUN (a trained splat field) is written by gsplat's own exporter (`gsplat.exporter.export_splats`,
an independent writer: the 3DGS PLY, antimatter15's .splat and SuperSplat's compressed PLY) and, as nerfstudio
exports it, in a dataparser frame (x -> s (R x + t), the map kept in `dataparser_transforms.json`). Each file is
brought into a copy of RUN without its field (`openhype train COPY --from FILE [--transforms JSON]`), evaluated
(`openhype eval COPY --field splat --3d`) and set beside RUN's own field evaluated the same way: the import's
seconds, the PSNR of its test renders against the original's (the loss of the format), test PSNR, object / part
mIoU rendered and in 3D, the walks. The nerfstudio file is also imported without its transforms, which must be
refused (the frame check's PSNR is printed). Everything goes to OUT/VARIANT; a variant already done is kept.

Usage: python -m benchmarks.bench_import RUN OUT
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np

from benchmarks.common import fresh_copy, metrics_of, openhype
from benchmarks.probes.splat_files import FORMATS, write_nerfstudio_export, write_with_gsplat
from openhype.core import atomic
from openhype.core.errors import InputError, run_script


def evaluated(run: Path) -> dict[str, float]:
    done = openhype("eval", str(run), "--field", "splat", "--3d", "--quiet")
    if done.returncode != 0:
        raise InputError(f"{run}: eval failed (exit {done.returncode}):\n{done.stdout[-3000:]}")
    return metrics_of(json.loads((run / "eval" / "splat" / "results.json").read_text()))


def render_agreement(original: Path, imported: Path) -> float:
    """Mean PSNR (dB) of the imported field's test renders against the original field's."""
    import torch

    from openhype.core.run_store import RunStore
    from openhype.stages.image_metrics import psnr

    first, second = RunStore(original), RunStore(imported)
    a, b = first.load_field("splat"), second.load_field("splat")
    values = []
    with torch.no_grad():
        for frame in first.scene().split("test"):
            values.append(psnr(b.render_rgb(frame.camera).rgb.clamp(0, 1), a.render_rgb(frame.camera).rgb.clamp(0, 1)))
    return float(np.mean(values))


def run_variant(run: Path, out: Path, name: str, splat_file: Path, transforms: Path | None) -> dict:
    record_file = out / name / "import.json"
    if record_file.exists():
        return json.loads(record_file.read_text())
    copy = fresh_copy(run, out / name / "run")
    extra = [] if transforms is None else ["--transforms", str(transforms)]
    started = time.perf_counter()
    done = openhype("train", str(copy), "--from", str(splat_file), *extra, "--quiet", "--force")
    seconds = time.perf_counter() - started
    if done.returncode != 0:
        raise InputError(f"{copy}: the import failed (exit {done.returncode}):\n{done.stdout[-3000:]}")
    record = {"seconds": seconds, "megabytes": splat_file.stat().st_size / 1e6,
              "gaussians": json.loads((copy / "field" / "splat" / "train.json").read_text())["imported"]["gaussians"],
              "render_psnr": render_agreement(run, copy), **evaluated(copy)}
    atomic.write_json(record_file, record)
    return record


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", metavar="RUN", help="a run with a trained splat field")
    parser.add_argument("out", metavar="OUT")
    args = parser.parse_args()
    run, out = Path(args.run).resolve(), Path(args.out)
    from openhype.core.run_store import RunStore

    field = RunStore(run).load_field("splat")  # refuses a run without a current splat field
    gaussians = dict(field.gaussians.items())
    files = out / "files"
    files.mkdir(parents=True, exist_ok=True)
    for gsplat_format, file_name in FORMATS.values():
        if not (files / file_name).exists():
            write_with_gsplat(gaussians, files / file_name, gsplat_format)
    nerfstudio_ply, transforms = write_nerfstudio_export(gaussians, files)

    original_file = out / "original" / "import.json"
    if original_file.exists():
        original = json.loads(original_file.read_text())
    else:
        original = {"gaussians": field.num_gaussians, **evaluated(_original_copy(run, out))}
        atomic.write_json(original_file, original)
    records = {name: run_variant(run, out, name, files / file_name, None)
               for name, (_, file_name) in FORMATS.items()}
    records["nerfstudio frame"] = run_variant(run, out, "nerfstudio-frame", nerfstudio_ply, transforms)
    refused = openhype("train", str(fresh_copy(run, out / "wrong-frame" / "run")), "--from", str(nerfstudio_ply),
                       "--quiet")

    print(f"{run}: its splat ({original['gaussians']:,} Gaussians) through gsplat's exporter, imported into fresh "
          "copies of the run (`openhype train COPY --from FILE`), evaluated with `openhype eval --3d`")
    columns = ("object", "part", "3d object", "3d part", "walks", "psnr")
    print(f"{'file':18s} {'MB':>6s} {'Gaussians':>9s} {'import s':>8s} {'vs original dB':>14s} "
          + " ".join(f"{c:>9s}" for c in columns))
    print(f"{'original (trained)':18s} {'':>6s} {original['gaussians']:9,d} {'':>8s} {'':>14s} "
          + " ".join(f"{original[c]:9.2f}" for c in columns))
    for name, record in records.items():
        print(f"{name:18s} {record['megabytes']:6.1f} {record['gaussians']:9,d} {record['seconds']:8.1f} "
              f"{record['render_psnr']:14.1f} " + " ".join(f"{record[c]:9.2f}" for c in columns))
    last = refused.stdout.strip().splitlines()[-1] if refused.stdout.strip() else ""
    print(f"\nthe nerfstudio file without --transforms: exit {refused.returncode}: {last}")


def _original_copy(run: Path, out: Path) -> Path:
    """A copy of RUN with its field (eval writes into it, RUN itself is left alone)."""
    target = out / "original" / "run"
    if not target.exists():
        shutil.copytree(run, target, ignore=shutil.ignore_patterns("cache", ".lock"))
    return target


if __name__ == "__main__":
    run_script(main)
