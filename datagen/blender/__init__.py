"""Blender execution of scene specs. The only package that imports ``bpy``.

Import :mod:`datagen.blender.execute` inside a worker process, never in the scheduler: Blender grows in memory
over many scenes, so a worker renders a bounded number of them, each from factory settings, and then a fresh
process takes over (see :mod:`datagen.worker` and :mod:`datagen.runs.processes`).
"""


def require_bpy():
    """Import and return ``bpy`` with an error that says how to install it."""
    try:
        import bpy
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError(
            "scene generation needs Blender as a Python module (bpy 5.0.1, Python 3.11, numpy<2): "
            "pip install -e '.[datagen]'") from exc
    return bpy
