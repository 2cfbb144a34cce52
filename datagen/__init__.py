"""Scene generation with Blender: pure seeded scene specs, their execution in Blender (``datagen.blender``, the only
code that imports ``bpy``), labels, writers and generation runs (local pool, Ray).

Layer rule (tests/test_layers.py): ``datagen`` imports ``assets``, ``dataset`` and ``geometry``; never
``textures``, ``training`` or ``inference`` (its siblings).
"""
