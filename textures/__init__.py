"""Prompt-templated texture augmentation: category tag -> language model -> description -> texture -> new asset.

Public API (heavy backends import their dependencies only when built):

- :func:`augment_library` runs the whole pipeline on an asset library (pipelines/augment_textures.py calls it).
- :func:`load_config` reads configs/textures.yaml with dotlist overrides.
- :func:`build_llm`, :data:`LLM_BACKENDS`: ``template`` | ``openai`` | ``transformers``.
- :func:`build_texture_backend`, :data:`TEXTURE_BACKENDS`: ``procedural`` | ``diffusers``.
- :func:`describe`, :class:`AnswerCache`: level 1 with caching and validated fallback.
- :func:`parse_description`, :func:`synthesize_procedural`: description -> appearance -> texture.
- :func:`ensure_uv`, :func:`write_textured_obj`: UVs and the OBJ + MTL + PNG writer.
- :func:`contact_sheet`: assets x variants, rendered and captioned, as one PNG.

Layer rule (tests/test_layers.py): ``textures`` imports ``assets``, ``dataset`` and ``geometry``; never ``datagen``,
``training`` or ``inference`` (its siblings).
"""
from textures.appearance import Appearance, parse_description
from textures.augment import AugmentSummary, augment_library
from textures.config import load_config
from textures.describe import AnswerCache, Description, describe, fill_level1, fill_level2, validate_answer
from textures.llm import LLM_BACKENDS, LLMBackend, LLMError, build_llm
from textures.obj_io import write_textured_obj
from textures.procedural import synthesize as synthesize_procedural
from textures.sheet import contact_sheet
from textures.synth import TEXTURE_BACKENDS, Texture, TextureBackend, build_texture_backend
from textures.uv import UVMesh, ensure_uv
from textures.variants import variant_key, variant_seed

__all__ = [
    "AnswerCache", "Appearance", "AugmentSummary", "Description", "LLMBackend", "LLMError", "LLM_BACKENDS",
    "TEXTURE_BACKENDS", "Texture", "TextureBackend", "UVMesh", "augment_library", "build_llm",
    "build_texture_backend", "contact_sheet", "describe", "ensure_uv", "fill_level1", "fill_level2",
    "load_config", "parse_description", "synthesize_procedural", "validate_answer", "variant_key", "variant_seed",
    "write_textured_obj",
]
