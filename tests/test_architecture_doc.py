"""docs/architecture.md's layer list is the layer rule that tests/test_layers.py checks, and it covers every package."""
from __future__ import annotations

import re
from pathlib import Path

from tests.test_layers import LAYERS

DOC = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"


def documented_layers(text: str) -> list[tuple[str, ...]]:
    """The numbered list under ``## Layers`` (highest layer first), as ``LAYERS`` writes it: lowest first."""
    section = re.search(r"^## Layers\n(.*?)(?=^## )", text, re.S | re.M)
    assert section, "docs/architecture.md has no '## Layers' section"
    rows = [re.findall(r"`([a-z_]+)`", line) for line in section.group(1).splitlines() if re.match(r"\d+\. ", line)]
    return [tuple(row) for row in reversed(rows)]


def _as_sets(layers) -> list[frozenset[str]]:
    return [frozenset(layer) for layer in layers]


def test_the_documented_layers_are_the_checked_ones():
    assert _as_sets(documented_layers(DOC.read_text())) == _as_sets(LAYERS), (
        "docs/architecture.md's '## Layers' list differs from tests/test_layers.py's LAYERS: change both together")


def test_every_package_has_its_section():
    text = DOC.read_text()
    missing = [pkg for layer in LAYERS for pkg in layer if f"### `{pkg}/`" not in text]
    assert not missing, f"docs/architecture.md has no '### `pkg/`' section for {missing}"


def test_the_parser_sees_a_changed_list():
    doc = DOC.read_text()
    swapped = doc.replace("3. `assets`, `posenet`\n4. `dataset`", "3. `dataset`\n4. `assets`, `posenet`")
    moved = doc.replace("`training`, `inference`\n3. `assets`, `posenet`", "`training`\n3. `assets`, `posenet`, `inference`")
    assert swapped != doc and moved != doc
    for text in (swapped, moved):
        assert _as_sets(documented_layers(text)) != _as_sets(LAYERS)
