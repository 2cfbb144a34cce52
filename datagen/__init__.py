"""Scene generation with Blender: pure seeded scene specs (``scene_spec``, their sampling ``scene_sampling``, ``catalogue``), their execution in
Blender (``datagen.blender``, the only code that imports ``bpy``), labels, the USD writer (``writers``), the scene
worker process (``worker``), generation runs (``generate`` on ``runs``: local pool, Ray) and dataset tools
(``tools``: merge, split, reindex; ``inspect_dataset``). The dataset format itself is the ``dataset`` layer's.

Layer rule (tests/test_layers.py): ``datagen`` imports ``assets``, ``dataset`` and ``geometry``; never
``textures``, ``training`` or ``inference`` (its siblings).
"""
