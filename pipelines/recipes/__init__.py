"""Recipes: whole jobs that join the layers (assets, generation, training, export, evaluation) for one use case.

:mod:`pipelines.recipes.bop`: from a BOP dataset on disk to a trained, evaluated pose model for its objects
(``pipelines/bop_recipe.py``). Each recipe is a chain of :class:`pipelines.recipes.stages.Stages`, whose outputs
are reused when the recipe runs again with the same inputs.
"""
