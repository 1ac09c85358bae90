"""Every path inside a run directory, derived by one object.

Layout of `RUN/`:
    config.yaml            the resolved config of the latest command
    run.json               what the run was made from (scene path, encoder name, ...)
    preprocess/            masks, containment trees, crop features (`openhype preprocess`)
    autoencoder/           checkpoint, per-mask latents and extrapolated targets (`openhype train-ae`)
    field/KIND/            field checkpoints (`openhype train --field KIND`)
    eval/results.json      metrics (`openhype eval`)
    pictures/              relevancy strips, Poincare-disk plots
"""

from __future__ import annotations

import dataclasses
from pathlib import Path


@dataclasses.dataclass(frozen=True)
class RunPaths:
    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    @property
    def config(self) -> Path:
        return self.root / "config.yaml"

    @property
    def run_info(self) -> Path:
        return self.root / "run.json"

    @property
    def preprocess(self) -> Path:
        return self.root / "preprocess"

    @property
    def preprocess_manifest(self) -> Path:
        """What preprocess made, and the per-image files (layout: `openhype.preprocess`)."""
        return self.preprocess / "manifest.json"

    def preprocess_split(self, split: str) -> Path:
        """RUN/preprocess/train or RUN/preprocess/test: one .npz per frame."""
        return self.preprocess / split

    @property
    def autoencoder(self) -> Path:
        return self.root / "autoencoder"

    @property
    def autoencoder_checkpoint(self) -> Path:
        return self.autoencoder / "autoencoder.pt"

    @property
    def latents(self) -> Path:
        return self.autoencoder / "latents.npz"

    def field(self, kind: str) -> Path:
        return self.root / "field" / kind

    def field_checkpoint(self, kind: str) -> Path:
        return self.field(kind) / "checkpoint.pt"

    @property
    def eval(self) -> Path:
        return self.root / "eval"

    @property
    def results(self) -> Path:
        return self.eval / "results.json"

    @property
    def pictures(self) -> Path:
        return self.root / "pictures"
