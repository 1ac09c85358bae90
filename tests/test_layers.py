"""The import direction of DESIGN.md, checked on every import of every module (top-level and inside
functions): `hyperbolic` imports neither other package, `representations` does not import `openhype` (nor
`hyperbolic`: it knows nothing of hyperbolic geometry), and inside `openhype` no module imports a higher
layer: storage/config -> stages -> evaluation/export/pictures -> compare -> verbs -> cli."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("hyperbolic", "representations", "openhype")

# Inside openhype: module-name prefix -> layer (the longest matching prefix wins). Every module must match.
OPENHYPE_LAYERS = {
    # 0: storage and config (what every stage reads and writes)
    "openhype": 0, "openhype.errors": 0, "openhype.atomic": 0, "openhype.config": 0, "openhype.device": 0,
    "openhype.memory": 0, "openhype.run_store": 0, "openhype.mask_data": 0, "openhype.latents": 0,
    "openhype.hierarchy": 0,
    "openhype.image_metrics": 0, "openhype.data": 0, "openhype.labels": 0,
    # 1: the stages
    "openhype.masks": 1, "openhype.encoders": 1, "openhype.synth": 1, "openhype.preprocess": 1,
    "openhype.autoencoder_training": 1, "openhype.supervision": 1, "openhype.training": 1, "openhype.query": 1,
    "openhype.gaussian_query": 1, "openhype.mask_matching": 1, "openhype.lifting": 1,
    "openhype.composited_query": 1,
    # 2: what is made from trained runs
    "openhype.protocol": 2, "openhype.evaluation": 2, "openhype.evaluation3d": 2, "openhype.export": 2,
    "openhype.pictures": 2, "openhype.hierarchy_walk": 2, "openhype.viewer": 2,
    # 3..5
    "openhype.compare": 3, "openhype.sweep": 3, "openhype.verbs": 4, "openhype.cli": 5,
}
LAYER_NAMES = ["storage/config", "stages", "evaluation/export/pictures", "compare", "verbs", "cli"]


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports_of(path: Path, source: str | None = None) -> list[tuple[int, str]]:
    """(line, imported module) of every import statement in the file (or `source` as if it were that
    file), at any depth."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text() if source is None else source, str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.append((node.lineno, target))
            found += [(node.lineno, f"{target}.{alias.name}") for alias in node.names]
    return found


def layer_of(module: str) -> int | None:
    matches = [prefix for prefix in OPENHYPE_LAYERS if module == prefix or module.startswith(prefix + ".")]
    return OPENHYPE_LAYERS[max(matches, key=len)] if matches else None


def sources() -> list[Path]:
    return sorted(path for package in PACKAGES for path in (ROOT / package).rglob("*.py"))


def upward_edges() -> list[str]:
    problems = []
    for path in sources():
        importer = module_name(path)
        top = importer.split(".")[0]
        for line, target in imports_of(path):
            target_top = target.split(".")[0]
            where = f"{path.relative_to(ROOT)}:{line} imports {target}"
            if top == "hyperbolic" and target_top in ("representations", "openhype"):
                problems.append(f"{where} (hyperbolic imports torch only)")
            elif top == "representations" and target_top in ("openhype", "hyperbolic"):
                problems.append(f"{where} (representations knows nothing of openhype or hyperbolic)")
            elif top == "openhype" and target_top == "openhype":
                own, other = layer_of(importer), layer_of(target)
                if other is not None and own is not None and other > own:
                    problems.append(f"{where} ({LAYER_NAMES[own]} may not import {LAYER_NAMES[other]})")
    return problems


def test_every_openhype_module_has_a_layer():
    unplaced = [module_name(p) for p in sources() if module_name(p).startswith("openhype")
                and layer_of(module_name(p)) is None]
    assert unplaced == []


def test_no_upward_imports():
    assert upward_edges() == []


@pytest.mark.parametrize("source, expected", [
    ("def f():\n    from openhype.cli import main\n", "openhype.cli"),
    ("import openhype.compare as c\n", "openhype.compare"),
    ("from .. import compare\n", "openhype.compare"),
])
def test_the_scan_sees_imports_inside_functions_and_relative_ones(source, expected):
    probe = ROOT / "openhype" / "data" / "probe.py"  # a storage-layer module (need not exist)
    targets = [target for _, target in imports_of(probe, source)]
    assert any(t == expected or t.startswith(expected + ".") for t in targets)
    assert layer_of(expected) > layer_of("openhype.data.probe")
