"""Level 1 of the prompt strategy: category tag -> language model -> validated appearance description.

Every raw answer is cached on disk, keyed by (backend, model, level-1 template, tag, seed), so a re-run makes no
model calls and a dataset can always say which text made which texture. An answer that is empty, too long or a
refusal is replaced by the offline template backend's description for the same (tag, seed), and the reason is
returned in :attr:`Description.fallback`.
"""
from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from dataset.io import read_json, write_json
from textures.llm import LLMBackend
from textures.llm_template import normalize_tag, template_description


@dataclass(frozen=True)
class Description:
    """A description and where it came from. ``prompt`` is the filled level-1 prompt."""

    text: str
    raw: str                 # the model's answer before cleaning (or validation)
    prompt: str
    backend: str
    model: str
    fallback: str | None     # None, or why the template backend's answer replaced the model's
    cached: bool


def fill_level1(template: str, tag: str) -> str:
    """The level-1 prompt for a category tag ("coffee_mug" -> "... a coffee mug ...")."""
    if "{tag}" not in template:
        raise ValueError(f"level-1 prompt template has no {{tag}} placeholder: {template!r}")
    return template.replace("{tag}", normalize_tag(tag))


def fill_level2(template: str, description: str) -> str:
    """The texture synthesiser's prompt wrapping a description."""
    if "{description}" not in template:
        raise ValueError(f"level-2 prompt template has no {{description}} placeholder: {template!r}")
    return " ".join(template.replace("{description}", description.strip()).split())


class AnswerCache:
    """One JSON file per answer under ``root``; the file name is a hash of the key, the key is stored inside."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)

    @staticmethod
    def key(backend: str, model: str, template: str, tag: str, seed: int) -> dict[str, Any]:
        return {"backend": backend, "model": model, "template": template, "tag": tag, "seed": int(seed)}

    def _path(self, key: dict[str, Any]) -> Path:
        digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:24]
        return self.root / f"{digest}.json"

    def get(self, key: dict[str, Any]) -> str | None:
        path = self._path(key)
        if not path.exists():
            return None
        data = read_json(path, "texture answer cache entry")
        if data.get("key") != key:      # a hash collision or a hand-edited file: treat as a miss
            return None
        return data["answer"]

    def put(self, key: dict[str, Any], answer: str) -> None:
        write_json(self._path(key), {"key": key, "answer": answer})


def clean_answer(raw: str) -> str:
    """Strip whitespace, surrounding quotes and a leading "Description:" label; one line."""
    text = " ".join(str(raw).replace("\u2019", "'").split())
    text = re.sub(r"^(?:description|answer|appearance)\s*:\s*", "", text, flags=re.IGNORECASE)
    return text.strip().strip("\"'`").strip()


def validate_answer(text: str, min_chars: int, max_chars: int, refusal_patterns: Sequence[str]) -> str | None:
    """None when ``text`` (already cleaned) is usable, else a short reason."""
    if not text:
        return "empty answer"
    if len(text) < min_chars:
        return f"too short ({len(text)} < {min_chars} characters)"
    if len(text) > max_chars:
        return f"too long ({len(text)} > {max_chars} characters)"
    for pattern in refusal_patterns:
        match = re.search(r"\b(?:" + pattern + r")", text, flags=re.IGNORECASE)
        if match:
            return f"refusal text {match.group(0)!r}"
    return None


def describe(llm: LLMBackend, tag: str, seed: int, *, template: str, system: str = "",
             cache: AnswerCache | None = None, validation: dict | None = None) -> Description:
    """Ask ``llm`` (through ``cache``) for an appearance of a ``tag`` object; validated, with recorded fallback.

    ``template`` is the level-1 prompt template (with ``{tag}``); ``validation`` holds min_chars, max_chars and
    refusal_patterns (configs/textures.yaml, ``llm.validation``). Exceptions of the backend propagate.
    """
    validation = validation or {}
    prompt = fill_level1(template, tag)
    key = AnswerCache.key(llm.name, llm.model, template, tag, seed)
    raw = cache.get(key) if cache is not None else None
    cached = raw is not None
    if raw is None:
        raw = llm.complete(prompt, system=system, tag=tag, seed=seed)
        if cache is not None:
            cache.put(key, raw)
    text = clean_answer(raw)
    reason = validate_answer(text, int(validation.get("min_chars", 12)), int(validation.get("max_chars", 400)),
                             list(validation.get("refusal_patterns", [])))
    if reason is not None:
        text = template_description(tag, seed)
    return Description(text=text, raw=raw, prompt=prompt, backend=llm.name, model=llm.model, fallback=reason,
                       cached=cached)
