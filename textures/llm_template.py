"""The offline ``template`` language-model backend: seeded sentences over curated vocabularies.

The level-1 prompt is not read (there is no model to read it); the category tag picks a family (kitchenware,
container, tool, toy, ...) whose vocabularies are in textures/vocabulary.py. Deterministic per (tag, seed).
"""
from __future__ import annotations

import hashlib

import numpy as np

from textures import vocabulary as V
from textures.appearance import colour_of
from textures.llm import LLM_BACKENDS


def normalize_tag(tag: str) -> str:
    """"coffee_mug" -> "coffee mug"."""
    return " ".join(tag.replace("_", " ").replace("-", " ").split()).lower()


def family_of(tag: str) -> str:
    """Name of the vocabulary family for a category tag ("generic" when nothing matches)."""
    words = normalize_tag(tag).split()
    stems = set(words) | {w[:-1] for w in words if w.endswith("s")} | {w[:-2] for w in words if w.endswith("es")}
    for name, fam in V.FAMILIES.items():
        if stems & set(fam["tags"]):
            return name
    return "generic"


def _rng(tag: str, seed: int) -> np.random.Generator:
    h = int.from_bytes(hashlib.sha256(normalize_tag(tag).encode()).digest()[:8], "big")
    return np.random.default_rng([int(seed) & 0xFFFFFFFFFFFFFFFF, h])


def _pick(rng: np.random.Generator, items: list[str]) -> str:
    return items[int(rng.integers(len(items)))]


def _distance(name_a: str, name_b: str) -> float:
    """Euclidean sRGB distance between two colour phrases as the parser reads them (1.0 when one is unknown)."""
    a, b = colour_of(name_a), colour_of(name_b)
    if a is None or b is None:
        return 1.0
    return float(np.linalg.norm(np.subtract(a, b)))


def _article(phrase: str) -> str:
    return "An" if phrase[:1].lower() in "aeiou" else "A"


def template_description(tag: str, seed: int) -> str:
    """One natural-sounding appearance description of a ``tag`` object; same (tag, seed), same text."""
    rng = _rng(tag, seed)
    name = normalize_tag(tag) or "object"
    fam = V.FAMILIES[family_of(tag)]
    mats = list(fam["materials"])
    w = np.array([fam["materials"][m] for m in mats], dtype=float)
    material = mats[int(rng.choice(len(mats), p=w / w.sum()))]
    mv = V.MATERIALS[material]
    noun = _pick(rng, mv["nouns"])
    colour = _pick(rng, V.NOUN_COLOURS.get(noun, mv["colours"]))
    finish = _pick(rng, mv["finishes"])
    pattern = _pick(rng, fam["patterns"] + mv["own_patterns"])
    # accents that read against the main colour (a gold stripe on mustard yellow would be invisible)
    accents = [a for a in V.ACCENT_COLOURS if _distance(a, colour) > 0.3] or list(V.ACCENT_COLOURS)
    i1, i2 = rng.choice(len(accents), size=2, replace=False)
    accent, accent2 = accents[int(i1)], accents[int(i2)]
    pattern_text = _pick(rng, V.PATTERN_PHRASES[pattern]).format(accent=accent, accent2=accent2)
    wear = _pick(rng, V.WEAR_PHRASES[int(rng.choice(3, p=[0.3, 0.5, 0.2]))])
    label = ""
    if pattern != "labels" and rng.random() < 0.3:
        label_accent = _pick(rng, [a for a in accents if a not in (accent, accent2)])
        text = _pick(rng, V.LABEL_PHRASES).format(accent=label_accent)
        label = " " + text[0].upper() + text[1:] + "."
    form = int(rng.integers(4))
    if form == 0:
        head = f"{finish} {colour} {noun} {name}"
        out = f"{_article(head)} {head} {pattern_text}, {wear}.{label}"
    elif form == 1:
        out = f"{_article(name)} {name} made of {finish} {noun} in {colour}, {pattern_text}.{label} It is {wear}."
    elif form == 2:
        head = f"{colour} {noun} {name}"
        out = f"{_article(head)} {head} with a {finish} finish, {pattern_text}; {wear}.{label}"
    else:
        head = f"{colour} {name}"
        out = f"{_article(head)} {head} in {finish} {noun} {pattern_text}.{label} The surface is {wear}."
    return out


@LLM_BACKENDS.register("template")
class TemplateLLM:
    """Offline, deterministic; ``model`` is the vocabulary version."""

    name = "template"

    def __init__(self, model: str = V.VOCAB_VERSION) -> None:
        self.model = model

    @classmethod
    def from_config(cls, cfg: dict) -> "TemplateLLM":
        return cls(model=str(cfg.get("model") or V.VOCAB_VERSION))

    def complete(self, prompt: str, *, system: str = "", tag: str, seed: int) -> str:
        return template_description(tag, seed)
