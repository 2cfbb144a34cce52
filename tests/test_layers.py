"""The dependency rule of the packages (DESIGN.md), checked on every import, function-level ones included:

    pipelines -> {datagen, textures, training, inference} -> {assets, posenet} -> dataset -> geometry

A package imports only packages of lower layers (and itself); packages of one layer never import each other
(training and inference both stand on posenet), and nothing outside ``datagen/blender/`` imports ``bpy``.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = [("geometry",), ("dataset",), ("assets", "posenet"), ("datagen", "textures", "training", "inference"),
          ("pipelines",)]
RANK = {pkg: i for i, layer in enumerate(LAYERS) for pkg in layer}


def _imports(path: Path, root: Path = ROOT) -> list[tuple[int, str]]:
    """(line, absolute module) of every import in ``path``; relative imports resolved against its package."""
    tree = ast.parse(path.read_text(), str(path))
    parts = list(path.relative_to(root).with_suffix("").parts)
    package = parts[:-1] if parts[-1] != "__init__" else parts[:-1]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                names = [node.module] if node.module else [a.name for a in node.names]
                found += [(node.lineno, ".".join(base + [n])) for n in names]
            elif node.module:
                found.append((node.lineno, node.module))
    return found


def _sources(root: Path = ROOT) -> list[Path]:
    return sorted(p for pkg in RANK for p in (root / pkg).rglob("*.py") if "__pycache__" not in p.parts)


def _violations(root: Path = ROOT) -> list[str]:
    out = []
    for path in _sources(root):
        rel = path.relative_to(root)
        own = rel.parts[0]
        for line, module in _imports(path, root):
            top = module.split(".")[0]
            if top == "bpy" and rel.parts[:2] != ("datagen", "blender"):
                out.append(f"{rel}:{line} imports bpy outside datagen/blender/")
            if top not in RANK or top == own:
                continue
            if RANK[top] >= RANK[own]:
                how = "a package of the same layer" if RANK[top] == RANK[own] else "a higher layer"
                out.append(f"{rel}:{line} ({own}) imports {module} ({how})")
    return out


def test_every_package_exists():
    missing = [pkg for pkg in RANK if not (ROOT / pkg / "__init__.py").is_file()]
    assert not missing, f"packages of the layer rule without __init__.py: {missing}"


def test_imports_follow_the_layer_rule():
    bad = _violations()
    assert not bad, f"{len(bad)} imports break the layer rule:\n" + "\n".join(bad)


@pytest.mark.parametrize("pkg", sorted(RANK))
def test_package_docstring_states_the_rule(pkg):
    doc = ast.get_docstring(ast.parse((ROOT / pkg / "__init__.py").read_text())) or ""
    assert "Layer" in doc or "layer" in doc, f"{pkg}/__init__.py: its docstring should say which layers it may import"


def test_the_checker_sees_function_level_and_relative_imports(tmp_path):
    (tmp_path / "geometry").mkdir()
    probe = tmp_path / "geometry" / "probe.py"
    probe.write_text("import numpy\n\n\ndef f():\n    from training import train\n    from . import se3\n    import bpy\n")
    assert [m for _, m in _imports(probe, tmp_path)] == ["numpy", "training", "geometry.se3", "bpy"]
    assert _violations(tmp_path) == ["geometry/probe.py:5 (geometry) imports training (a higher layer)",
                                     "geometry/probe.py:7 imports bpy outside datagen/blender/"]
