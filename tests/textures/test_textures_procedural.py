"""Description parsing, tileable noise and the procedural texture backend."""
from __future__ import annotations

import numpy as np
import pytest

from textures import build_texture_backend, parse_description
from textures.appearance import COLOURS
from textures.noise import checks, dots, fbm, stripes, value_noise, voronoi
from textures.obj_io import png_bytes


# --- parsing ------------------------------------------------------------------------------------------------------

def test_parse_material_colours_patterns():
    a = parse_description("A glossy white porcelain mug with thin cobalt blue stripes, lightly scuffed.")
    assert a.material == "ceramic" and a.finish == "glossy"
    assert a.base == COLOURS["white"]
    assert a.patterns == ("stripes",)
    assert a.pattern_colours["stripes"] == (tuple((x + y) / 2 for x, y in zip(COLOURS["cobalt"], COLOURS["blue"])),)
    assert a.wear > 0.1


def test_parse_two_colour_checks_and_label_colour():
    a = parse_description("A red and white checkered fabric bag.")
    assert a.material == "fabric" and a.pattern_colours["checks"] == (COLOURS["red"], COLOURS["white"])
    b = parse_description("A kraft cardboard box with a printed white label with black text.")
    assert b.material == "paper" and b.base == COLOURS["kraft"]
    assert b.pattern_colours["labels"] == (COLOURS["white"],)


def test_parse_negation_modifiers_and_defaults():
    a = parse_description("A mug with no stripes and no labels, in like-new condition.")
    assert a.patterns == () and a.wear <= 0.05 and not a.material_found and a.material == "plastic"
    dark = parse_description("dark red plastic").base
    light = parse_description("light red plastic").base
    assert sum(dark) < sum(COLOURS["red"]) < sum(light)
    assert parse_description("a steel spoon").base == COLOURS["silver"]     # material's usual colour
    assert parse_description("rusty cast iron pan").rust


# --- noise fields -------------------------------------------------------------------------------------------------

def _wrap_gap(field: np.ndarray) -> tuple[float, float]:
    """Mean |difference| across the u wrap-around seam and between interior neighbouring columns."""
    seam = np.abs(field[:, 0] - field[:, -1]).mean()
    interior = np.abs(np.diff(field, axis=1)).mean()
    return float(seam), float(interior)


@pytest.mark.parametrize("make", [
    lambda r: value_noise(64, 64, (4, 4), r),
    lambda r: fbm(64, 64, r),
    lambda r: voronoi(64, 64, 6, r)[0],
    lambda r: stripes(64, 64, 5, 0.4, (1, 1))[0],
    lambda r: dots(64, 64, 7, 0.3),
])
def test_noise_fields_tile(make):
    f = make(np.random.default_rng(0))
    for field in (f, f.T):
        seam, interior = _wrap_gap(field)
        assert seam <= 2.0 * interior + 1e-6


def test_fbm_is_standardised_and_seeded():
    a = fbm(64, 64, np.random.default_rng(3))
    b = fbm(64, 64, np.random.default_rng(3))
    assert np.array_equal(a, b)
    assert abs(a.mean()) < 1e-5 and abs(a.std() - 1) < 1e-4


def test_checks_closed_form():
    c = checks(8, 8, 2)        # 2 x 2 squares of 4 px; row 0 is v near 1 (top); an even count tiles
    assert c[0, 0] == 1 and c[0, 4] == 0 and c[4, 0] == 0 and c[4, 4] == 1
    assert c[0, 0] != c[0, 7] and c[0, 0] != c[7, 0]


# --- procedural backend -------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def backend():
    return build_texture_backend("procedural", {}, resolution=64)


def test_same_seed_same_bytes(backend):
    d = "A honey brown oak box with a printed white label, lightly scratched."
    a, b = backend.synthesize("p", d, 11), backend.synthesize("another prompt", d, 11)
    assert a.image.shape == (64, 64, 3) and a.image.dtype == np.uint8
    assert png_bytes(a.image) == png_bytes(b.image)
    assert (a.roughness, a.metallic) == (b.roughness, b.metallic)
    assert not np.array_equal(a.image, backend.synthesize("p", d, 12).image)


def test_descriptions_change_the_texture(backend):
    red = backend.synthesize("", "A glossy red plastic mug.", 0).image.reshape(-1, 3).mean(0)
    blue = backend.synthesize("", "A glossy blue plastic mug.", 0).image.reshape(-1, 3).mean(0)
    assert red[0] > red[2] + 80 and blue[2] > blue[0] + 80
    plain = backend.synthesize("", "A white ceramic plate.", 0).image.astype(float)
    striped = backend.synthesize("", "A white ceramic plate with black stripes.", 0).image.astype(float)
    assert striped.std() > 4 * plain.std()           # the pattern shows
    assert striped.mean() < plain.mean() - 30


def test_pbr_follows_material_and_finish(backend):
    metal = backend.synthesize("", "A polished stainless steel kettle.", 0)
    painted = backend.synthesize("", "A painted steel box.", 0)
    matte = backend.synthesize("", "A matte plastic box.", 0)
    glossy = backend.synthesize("", "A glossy plastic box.", 0)
    fabric = backend.synthesize("", "A cotton bag.", 0)
    assert metal.metallic == 1.0 and painted.metallic == 0.0 and matte.metallic == 0.0
    assert glossy.roughness < matte.roughness < fabric.roughness


def test_procedural_texture_tiles(backend):
    img = backend.synthesize("", "A walnut wooden board with a pronounced grain and speckles.", 4).image
    lum = img.astype(float).mean(axis=2)
    for field in (lum, lum.T):
        seam, interior = _wrap_gap(field)
        assert seam <= 2.0 * interior + 1.0
