"""Write a textured mesh as OBJ + MTL + PNG that Blender's OBJ importer and trimesh both read.

The MTL carries the texture as ``map_Kd`` (diffuse colour, Kd = 1 so the image is not tinted) and the PBR scalars
as ``Pr`` (roughness) and ``Pm`` (metallic), the PBR extension that Blender's importer maps onto the Principled
BSDF; ``Ns`` is set consistently for readers that only know the classic fields. Every file is written atomically;
the OBJ last, so an OBJ on disk always has its MTL and PNG beside it.
"""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image

from dataset.io import atomic_path
from textures.uv import UVMesh

MATERIAL_NAME = "texture_variant"


def png_bytes(image: np.ndarray) -> bytes:
    """Deterministic PNG encoding of an (H, W, 3) uint8 image (no timestamps or other metadata)."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8)).save(buf, format="PNG", compress_level=6)
    return buf.getvalue()


def mtl_text(texture_name: str, roughness: float, metallic: float) -> str:
    ns = 1000.0 * (1.0 - roughness) ** 2      # Blender's inverse: roughness = 1 - sqrt(Ns / 1000)
    return (f"# texture variant (textures/obj_io.py)\nnewmtl {MATERIAL_NAME}\n"
            f"Ka 1.000000 1.000000 1.000000\nKd 1.000000 1.000000 1.000000\nKs 0.500000 0.500000 0.500000\n"
            f"Ns {ns:.3f}\nd 1.000000\nillum 2\nPr {roughness:.4f}\nPm {metallic:.4f}\nmap_Kd {texture_name}\n")


def obj_text(mesh: UVMesh, mtl_name: str) -> str:
    buf = io.StringIO()
    buf.write(f"# texture variant (textures/obj_io.py), uv_source {mesh.uv_source}\nmtllib {mtl_name}\n"
              f"o {MATERIAL_NAME}\n")
    np.savetxt(buf, mesh.vertices, fmt="v %.8f %.8f %.8f")
    np.savetxt(buf, mesh.uv, fmt="vt %.8f %.8f")
    n = mesh.normals / np.maximum(np.linalg.norm(mesh.normals, axis=1, keepdims=True), 1e-12)
    np.savetxt(buf, n, fmt="vn %.6f %.6f %.6f")
    buf.write(f"usemtl {MATERIAL_NAME}\ns 1\n")
    np.savetxt(buf, np.repeat(mesh.faces + 1, 3, axis=1), fmt="f %d/%d/%d %d/%d/%d %d/%d/%d")
    return buf.getvalue()


def write_textured_obj(obj_path: str | Path, mesh: UVMesh, image: np.ndarray, roughness: float, metallic: float,
                       texture_name: str = "texture.png") -> dict[str, Path]:
    """Write ``obj_path``, its ``.mtl`` and ``texture_name`` (beside it). Returns {"obj", "mtl", "texture"} paths."""
    obj_path = Path(obj_path)
    mtl_path = obj_path.with_suffix(".mtl")
    png_path = obj_path.with_name(texture_name)
    with atomic_path(png_path) as tmp:
        tmp.write_bytes(png_bytes(image))
    with atomic_path(mtl_path) as tmp:
        tmp.write_text(mtl_text(texture_name, roughness, metallic))
    with atomic_path(obj_path) as tmp:
        tmp.write_text(obj_text(mesh, mtl_path.name))
    return {"obj": obj_path, "mtl": mtl_path, "texture": png_path}
