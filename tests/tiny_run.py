"""A tiny trained run for the picture and export tests (built once per test module)."""

from pathlib import Path

from openhype.cli import main

# Overrides that keep each field's few training steps fast on a 2-core CPU. The NeRF's density bias is
# raised so that two steps already give opaque surfaces (the export keeps rays with opacity > 0.5).
FAST_FIELDS = {
    "splat": [],
    "nerf": ["field.nerf.rays_per_batch=256", "field.nerf.compile=false", "field.nerf.density_bias=3.0"],
}


def build_tiny_run(root: Path, fields: tuple[str, ...], steps: int = 2) -> Path:
    """synth (4 train, 2 test views, 48x36) -> preprocess -> train-ae (5 epochs) -> train each field."""
    scene, run = root / "scene", root / "run"
    assert main(["synth", str(scene), "--train-views", "4", "--test-views", "2", "--width", "48",
                 "--height", "36", "--set", "synth.surface_points=1500"]) == 0
    assert main(["preprocess", str(scene), str(run), "--quiet"]) == 0
    assert main(["train-ae", str(run), "--epochs", "5", "--quiet"]) == 0
    for kind in fields:
        assert main(["train", str(run), "--field", kind, "--steps", str(steps), "--quiet", *overrides_for(kind)]) == 0
    return run


def overrides_for(kind: str) -> list[str]:
    """The same overrides as CLI arguments for later verbs on the run."""
    return [arg for item in FAST_FIELDS[kind] for arg in ("--set", item)]
