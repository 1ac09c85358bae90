"""The import direction of DESIGN.md, checked on every import of every module (top-level and inside
functions): `hyperbolic` imports neither other package, `representations` does not import `openhype` (nor
`hyperbolic`: it knows nothing of hyperbolic geometry), and inside `openhype` no module imports a higher
layer. A module's layer is its folder: core -> stages -> query -> outputs -> studies -> verbs -> cli.
A benchmark script is imported by its own test only (DESIGN.md, "Packages and the direction of imports")."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("hyperbolic", "representations", "openhype")

# Inside openhype: the folder (openhype/FOLDER/...) -> its layer, from the bottom. Every module lies in one,
# except the package's own __init__ (layer 0) and the console entry `cli` (the top).
LAYER_FOLDERS = ("core", "stages", "query", "outputs", "studies", "verbs")
LAYER_NAMES = [*LAYER_FOLDERS, "cli"]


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
    """The layer of a dotted openhype module name, from its folder (None: not in any layer)."""
    parts = module.split(".")
    if parts == ["openhype"]:
        return 0
    if parts[:2] == ["openhype", "cli"]:
        return len(LAYER_FOLDERS)
    if len(parts) >= 3 and parts[1] in LAYER_FOLDERS:
        return LAYER_FOLDERS.index(parts[1])
    if len(parts) == 2 and parts[1] in LAYER_FOLDERS:  # the folder's own __init__
        return LAYER_FOLDERS.index(parts[1])
    return None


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
            elif target_top in ("benchmarks", "tests"):
                problems.append(f"{where} (the product imports no benchmark, probe or test helper)")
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
    ("import openhype.studies.compare as c\n", "openhype.studies.compare"),
    ("from ...studies import compare\n", "openhype.studies.compare"),
])
def test_the_scan_sees_imports_inside_functions_and_relative_ones(source, expected):
    probe = ROOT / "openhype" / "core" / "data" / "probe.py"  # a core-layer module (need not exist)
    targets = [target for _, target in imports_of(probe, source)]
    assert any(t == expected or t.startswith(expected + ".") for t in targets)
    assert layer_of(expected) > layer_of("openhype.core.data.probe")


def test_a_module_outside_the_layer_folders_has_no_layer():
    assert layer_of("openhype.evaluation") is None and layer_of("openhype.core.errors") == 0
    assert layer_of("openhype.cli") == len(LAYER_FOLDERS) and layer_of("openhype.verbs.query") == 5


def module_edges() -> set[tuple[str, str]]:
    """(importer, imported) pairs of the project's modules (an imported name resolved to its module file)."""
    modules = {module_name(path) for path in sources()}
    edges = set()
    for path in sources():
        importer = module_name(path)
        for _, target in imports_of(path):
            while target and target not in modules:
                target = target.rpartition(".")[0]
            if target and target != importer:
                edges.add((importer, target))
    return edges


def test_no_two_modules_import_each_other():
    # type-only imports too: a pair that needs each other is one concept split in two, or a third in both
    edges = module_edges()
    mutual = sorted({tuple(sorted(edge)) for edge in edges if edge[::-1] in edges})
    # a package's __init__ re-exporting its own modules is not a cycle of concepts
    mutual = [pair for pair in mutual if not any(a == b.rpartition(".")[0] for a, b in (pair, pair[::-1]))]
    assert mutual == []


def script_imports() -> list[str]:
    """Imports of a benchmark script (benchmarks/NAME.py, but `common`) by a benchmark or a test: only the
    script's own test (tests/benchmarks/test_NAME.py) may import it; shared helpers live in `benchmarks.common`
    and `benchmarks.probes`, helpers of tests only in tests."""
    scripts = {module_name(path) for path in (ROOT / "benchmarks").glob("*.py")} - {"benchmarks", "benchmarks.common"}
    problems = []
    for path in sorted([*(ROOT / "benchmarks").rglob("*.py"), *(ROOT / "tests").rglob("*.py")]):
        importer = module_name(path)
        own = f"benchmarks.{path.stem.removeprefix('test_')}" if path.parent == ROOT / "tests" / "benchmarks" else None
        for line, target in imports_of(path):
            script = next((s for s in scripts if target == s or target.startswith(s + ".")), None)
            if script is not None and script not in (importer, own):
                problems.append(f"{path.relative_to(ROOT)}:{line} imports {target}")
    return sorted(set(problems))


def test_no_benchmark_script_is_imported_but_by_its_own_test():
    assert script_imports() == []
