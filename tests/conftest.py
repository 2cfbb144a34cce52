"""Shared fixtures: tiny meshes and folders made by the tests themselves."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def _has_bpy() -> bool:
    try:
        import bpy  # noqa: F401
    except Exception:
        return False
    return True


def pytest_collection_modifyitems(config, items):
    if _has_bpy():
        return
    skip = pytest.mark.skip(reason="bpy not installed (pip install -e '.[datagen]')")
    for item in items:
        if "blender" in item.keywords:
            item.add_marker(skip)
