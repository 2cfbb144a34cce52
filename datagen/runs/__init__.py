"""The parts of a generation run, one job each; :func:`datagen.generate.generate_dataset` puts them together.

* ``manifest``: ``dataset.json``, ``objects.json``, ``failures.json``;
* ``models``: the BOP models of the obj_ids the scenes use (``ModelWriter``, ``rewrite_models``);
* ``shards``: which shard is due when, and writing it (``ShardScheduler``, ``write_chunk_shard``);
* ``processes``: the scene worker processes (locks, waiting, killing a worker's whole group);
* ``jobs``: one scene job wherever it runs (``SceneJobs``, ``run_scene_job``, ``scene_done``);
* ``local``: the local thread pool; ``distributed``: Ray, one task per shard chunk;
* ``state``: what a run reports (``GenerateSummary``, ``RunState``).

Imports go one way, down this list's dependencies (``generate`` -> ``local``/``distributed`` -> ``jobs`` ->
``processes``, ``models``, ``shards``, ``manifest``): no cycle, no function-level import to hide one (the
only function-level imports are of optional packages: usd-core, Ray).

Layer rule (tests/test_layers.py): part of ``datagen``, which imports ``assets``, ``dataset`` and ``geometry``.
"""
