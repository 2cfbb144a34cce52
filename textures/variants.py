"""Texture variants as library entries: stable keys, per-variant seeds, and the entry itself.

A variant is a new asset whose geometry is the original's (same collision mesh, same size) and whose visual
mesh carries a new texture. Its key is a hash of everything that decides the texture, so re-running with the same
settings finds it again (resume) and changing any of them makes a new variant instead of overwriting one.
"""
from __future__ import annotations

import hashlib
import json
from typing import Any

KEY_LENGTH = 16   # hex characters, as for original assets


def variant_seed(run_seed: int, original_key: str, index: int) -> int:
    """Seed (in [0, 2**31)) of variant ``index`` of asset ``original_key`` in a run seeded ``run_seed``."""
    digest = hashlib.sha256(f"{int(run_seed)}:{original_key}:{int(index)}".encode()).digest()
    return int.from_bytes(digest[:4], "big") & 0x7FFFFFFF


def template_id(name: str, level1: str, level2: str) -> str:
    """``name:hash`` of the two prompt templates, so editing a template's text changes the variant keys."""
    digest = hashlib.sha256(f"{level1}\x00{level2}".encode()).hexdigest()[:12]
    return f"{name}:{digest}"


def variant_key(original_key: str, llm_backend: str, llm_model: str, template: str, texture_backend: str,
                seed: int) -> str:
    """sha256 of (original key, LLM backend, LLM model, template id, texture backend, seed), 16 hex chars."""
    payload = json.dumps([original_key, llm_backend, llm_model, template, texture_backend, int(seed)])
    return hashlib.sha256(payload.encode()).hexdigest()[:KEY_LENGTH]


def make_variant_entry(original: dict[str, Any], key: str, *, index: int, files: dict[str, str],
                       fields: dict[str, Any]) -> dict[str, Any]:
    """A library entry for a texture variant of ``original``.

    Geometry fields (diameter, extents, split, symmetries, collision and convex parts) are copied: the texture
    does not change the shape, and a val object's variants stay in val. Symmetries stay geometric, which a texture
    can break: ``symmetries_geometric_only`` says so. ``files`` holds the new visual and texture paths (relative to
    LIB); ``fields`` the provenance (prompt, description, backends, seed, uv_source, fallback, pbr ...).
    """
    entry = json.loads(json.dumps(original))          # deep copy of plain JSON data
    entry.update({
        "key": key,
        "source": "texture_variant",
        "source_id": f"{original['key']}/{index}",
        "variant_of": original["key"],
        "variant_index": int(index),
        "symmetries_geometric_only": True,
    })
    entry["files"] = {
        "visual": files["visual"],
        "texture": files["texture"],
        "collision": original["files"].get("collision"),
        "convex_parts": original["files"].get("convex_parts"),
    }
    entry.update(fields)
    return entry
