"""The model-free setup: a neural object field fitted to posed RGB-D reference views, turned into a mesh.

FoundationPose (CVPR 2024, Sec. 3.2) works without a CAD model: from about 16 reference views it learns a neural
object field and renders hypotheses from it like from a mesh. Here the field is extracted into a coloured mesh
that every mesh-taking API accepts (``inference.ModelFreeObject``).

Modules (one job each):

* ``references``: reading, checking and selecting reference views (``References``, ``read_references``,
  ``check_references``, ``select_views``: farthest rotation);
* ``normalize``: the object's cube from the fused masked depth (``fused_points``, ``normaliser``) and space
  carving (``carve``);
* ``field``: the field (``ObjectField``: dense multi-resolution grids + MLPs, pure torch);
* ``train``: fitting it (``FieldSettings``, ``new_field``, ``fit_field``);
* ``mesh``: marching cubes (scikit-image) and colours from the views (``extract_mesh``, ``color_vertices``), and
  the Chamfer distance between meshes (``chamfer``, ``surface_distances``);
* ``preview``: the reconstruction from the reference cameras (``render_views``, ``color_error``, ``preview_image``);
* ``reconstruct``: the whole chain (``reconstruct`` -> ``Reconstruction``).

Units: metres in every API (the field works in its normalised cube internally); cameras OpenCV; poses
``T_cam_ref`` (reference frame into camera). Same code on CPU and CUDA (``device``).

Layer rule (tests/test_layers.py): part of ``posenet``; imports ``dataset`` and ``geometry`` only.
"""
from posenet.modelfree.field import ObjectField
from posenet.modelfree.mesh import chamfer, color_vertices, extract_mesh, surface_distances
from posenet.modelfree.normalize import Normaliser, carve, fused_points, normaliser
from posenet.modelfree.preview import color_error, preview_image, render_views
from posenet.modelfree.reconstruct import MAX_VIEWS, Reconstruction, reconstruct
from posenet.modelfree.references import (MIN_VIEWS, ReferenceError, References, check_references, read_references,
                                          select_views)
from posenet.modelfree.train import FieldSettings, fit_field, new_field

__all__ = ["FieldSettings", "MAX_VIEWS", "MIN_VIEWS", "Normaliser", "ObjectField", "Reconstruction",
           "ReferenceError", "References", "carve", "chamfer", "check_references", "color_error", "color_vertices",
           "extract_mesh", "fit_field", "fused_points", "new_field", "normaliser", "preview_image", "read_references",
           "reconstruct", "render_views", "select_views", "surface_distances"]
