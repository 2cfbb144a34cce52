"""Scene generation with Blender: pure seeded scene specs (``scene_spec``; their sampling, ``scene_sampling``;
``catalogue``), their execution in Blender (``datagen.blender``, the only code that imports ``bpy``), labels, the
scene worker process (``worker``) and generation runs (``generate`` on ``runs``: local pool, Ray, a scene's
``scene.usda``). The dataset format and the dataset-level tools (merge, split, reindex, inspect, USD) are the
``dataset`` layer's.

Layer rule (tests/test_layers.py): ``datagen`` imports ``assets``, ``dataset`` and ``geometry``; never
``textures``, ``training`` or ``inference`` (its siblings).
"""
