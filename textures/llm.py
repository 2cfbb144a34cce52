"""Language-model backends behind one interface, and their registry.

A backend answers a level-1 prompt (already filled with the category tag) with an appearance description.
Backends: ``template`` (offline default, textures/llm_template.py), ``openai`` (any OpenAI-compatible chat
endpoint, textures/llm_openai.py), ``transformers`` (a local causal LM, textures/llm_transformers.py).
"""
from __future__ import annotations

from typing import Protocol, runtime_checkable

from textures.registry import Registry
from geometry.errors import UserError


class LLMError(UserError, RuntimeError):
    """A language-model call failed (unreachable endpoint, bad response, missing model)."""


@runtime_checkable
class LLMBackend(Protocol):
    """``name`` is the registry name; ``model`` identifies the weights/vocabulary (part of every cache key)."""

    name: str
    model: str

    def complete(self, prompt: str, *, system: str, tag: str, seed: int) -> str:
        """The raw answer to ``prompt``; ``tag`` is the category tag, ``seed`` makes sampling repeatable."""
        ...


LLM_BACKENDS: Registry[LLMBackend] = Registry("language-model")


def build_llm(name: str, cfg: dict | None = None) -> LLMBackend:
    """Build backend ``name`` from its config section (``llm.<name>`` of configs/textures.yaml)."""
    # Importing the modules registers the backends; heavy dependencies are imported only when a backend is built.
    from textures import llm_openai, llm_template, llm_transformers  # noqa: F401
    return LLM_BACKENDS.build(name, cfg)
