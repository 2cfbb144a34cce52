"""Read an appearance description (free English text) into a structured :class:`Appearance`.

What is recognised: colour names (with light/pale/dark/deep/bright/muted modifiers; consecutive colour words such as
"honey brown" or "blue grey" blend), a material (the first one mentioned: wood, metal, plastic, ceramic, fabric,
paper, glass), patterns (stripes, dots, checks, grain, marble, speckle, labels, plus crackle and brushed), wear
(worn, scratched, faded, rusty ... against new, pristine), and a finish (glossy / satin / matte). A word right after
"no", "without", "not" or "free of" is ignored ("no labels" adds no label). Pattern colours are the colour words
right before the pattern word, or right after it behind "with"/"in"/"of" (see :func:`_assign_pattern_colours`);
the base colour is the unclaimed colour closest to the material word, else the first unclaimed colour, else the
material's usual colour. Stone words (stone, marble, granite, concrete) count as ceramic.
Colours are sRGB in [0, 1].
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

RGB = tuple[float, float, float]


def _c(r: int, g: int, b: int) -> RGB:
    return (r / 255.0, g / 255.0, b / 255.0)


COLOURS: dict[str, RGB] = {
    "white": _c(240, 240, 236), "off white": _c(232, 228, 216), "ivory": _c(238, 232, 210),
    "cream": _c(236, 226, 196), "beige": _c(214, 196, 160), "tan": _c(200, 160, 115), "khaki": _c(189, 176, 130),
    "sand": _c(210, 188, 140), "black": _c(28, 28, 30), "charcoal": _c(54, 56, 60), "graphite": _c(70, 72, 76),
    "grey": _c(128, 128, 128), "gray": _c(128, 128, 128), "slate": _c(96, 108, 120), "silver": _c(192, 194, 198),
    "steel grey": _c(120, 126, 134), "steel gray": _c(120, 126, 134), "gunmetal": _c(76, 82, 90),
    "chrome": _c(205, 207, 211), "red": _c(190, 30, 35), "crimson": _c(160, 20, 45), "scarlet": _c(220, 40, 30),
    "burgundy": _c(110, 20, 40), "maroon": _c(115, 30, 35), "brick red": _c(160, 60, 45), "rust": _c(160, 75, 40),
    "orange": _c(235, 120, 30), "amber": _c(215, 140, 35), "coral": _c(240, 120, 100), "peach": _c(245, 190, 150),
    "salmon": _c(240, 140, 120), "pink": _c(235, 150, 180), "rose": _c(210, 110, 130), "magenta": _c(200, 40, 140),
    "purple": _c(110, 50, 140), "violet": _c(130, 80, 190), "lavender": _c(180, 160, 220), "plum": _c(120, 60, 100),
    "lilac": _c(200, 170, 215), "yellow": _c(240, 205, 40), "mustard": _c(205, 165, 40), "gold": _c(212, 175, 55),
    "golden": _c(212, 175, 55), "lemon": _c(245, 230, 80), "green": _c(50, 140, 60), "lime": _c(150, 200, 50),
    "olive": _c(110, 115, 50), "sage": _c(150, 170, 130), "mint": _c(160, 220, 190),
    "forest green": _c(35, 90, 45), "bottle green": _c(30, 90, 50), "emerald": _c(30, 140, 90),
    "teal": _c(20, 120, 120), "turquoise": _c(60, 190, 190), "cyan": _c(40, 180, 210), "aqua": _c(110, 200, 210),
    "blue": _c(40, 80, 180), "navy": _c(25, 35, 80), "royal blue": _c(50, 80, 200), "cobalt": _c(30, 70, 170),
    "sky blue": _c(120, 180, 230), "baby blue": _c(170, 200, 235), "denim": _c(70, 100, 150),
    "indigo": _c(60, 50, 130), "brown": _c(110, 75, 45), "chocolate": _c(85, 50, 30), "walnut": _c(95, 65, 40),
    "mahogany": _c(115, 50, 35), "chestnut": _c(130, 70, 40), "honey": _c(200, 145, 65), "caramel": _c(190, 125, 60),
    "oak": _c(185, 140, 90), "birch": _c(222, 198, 155), "pine": _c(215, 180, 120), "maple": _c(210, 165, 105),
    "teak": _c(160, 105, 60), "cherry": _c(150, 40, 40), "ebony": _c(45, 35, 30), "kraft": _c(180, 140, 95),
    "copper": _c(184, 115, 70), "brass": _c(190, 160, 80), "bronze": _c(150, 110, 60),
    "terracotta": _c(190, 95, 60), "clay": _c(180, 110, 80), "clear": _c(222, 230, 232),
}

MODIFIERS = {"light": ("tint", 0.4), "pale": ("tint", 0.5), "pastel": ("tint", 0.5), "dark": ("shade", 0.55),
             "deep": ("shade", 0.7), "bright": ("vivid", 0.3), "vivid": ("vivid", 0.3), "muted": ("mute", 0.4),
             "dusty": ("mute", 0.4), "faded": ("mute", 0.3), "smoky": ("mute", 0.3), "reddish": ("mix_red", 0.3)}

MATERIAL_WORDS: dict[str, str] = {}
for _mat, _words in {
    "wood": "wood wooden woodgrain oak walnut pine birch maple bamboo beech teak mahogany plywood timber cedar ebony",
    "metal": "metal metallic steel stainless aluminium aluminum iron chrome chromed brass copper bronze tin zinc "
             "titanium pewter nickel anodised anodized",
    "plastic": "plastic plastics polypropylene abs acrylic vinyl polymer resin silicone rubber rubberised "
               "rubberized melamine polycarbonate",
    "ceramic": "ceramic ceramics porcelain stoneware earthenware terracotta clay enamel enamelled enameled "
               "stone marble granite concrete",
    "fabric": "fabric cloth cotton canvas denim linen wool woollen woolen felt knit knitted tweed polyester nylon "
              "leather suede velvet corduroy textile woven",
    "paper": "paper cardboard card carton kraft paperboard corrugated",
    "glass": "glass crystal",
}.items():
    for _w in _words.split():
        MATERIAL_WORDS[_w] = _mat

PATTERN_WORDS: dict[str, str] = {}
for _pat, _words in {
    "stripes": "stripe stripes striped pinstripe pinstripes pinstriped banded bands",
    "dots": "dot dots dotted polka spots spotted spotty",
    "checks": "check checks checked checkered chequered checkerboard plaid gingham tartan",
    "grain": "grain grained woodgrain knots",
    "marble": "marble marbled marbling veined veins veining swirl swirled swirls",
    "speckle": "speckle speckled speckles fleck flecked flecks terrazzo mottled spattered splatter",
    "labels": "label labels labelled labeled logo logos lettering text printed print sticker stickers brand "
              "branding barcode typography writing",
    "crackle": "crackle crackled crazed",
}.items():
    for _w in _words.split():
        PATTERN_WORDS[_w] = _pat

WEAR_WORDS = {"worn": 0.3, "wear": 0.2, "scratched": 0.3, "scratches": 0.25, "scuffed": 0.3, "scuffs": 0.25,
              "weathered": 0.35, "faded": 0.2, "chipped": 0.3, "chips": 0.2, "rusty": 0.4, "rusted": 0.4,
              "patina": 0.3, "dirty": 0.35, "grime": 0.35, "grimy": 0.35, "stained": 0.3, "stains": 0.3,
              "dented": 0.2, "used": 0.15, "aged": 0.3, "vintage": 0.2, "distressed": 0.4, "peeling": 0.3}
NEW_WORDS = {"new", "pristine", "spotless", "unused", "immaculate", "clean"}
FINISH_WORDS = {"glossy": "glossy", "gloss": "glossy", "shiny": "glossy", "polished": "glossy",
                "lacquered": "glossy", "varnished": "glossy", "glazed": "glossy", "mirror": "glossy",
                "satin": "satin", "semi": "satin", "waxed": "satin", "oiled": "satin",
                "matte": "matte", "matt": "matte", "rough": "matte", "unfinished": "matte", "raw": "matte",
                "frosted": "matte", "sandblasted": "matte", "textured": "matte", "uncoated": "matte"}
PAINT_WORDS = {"painted", "powder", "coated", "enamel", "enamelled", "enameled", "lacquer"}
NEGATIONS = {"no", "without", "not", "free", "never", "lacking"}

# A material's usual colour when the description names none.
DEFAULT_COLOURS: dict[str, RGB] = {
    "wood": COLOURS["oak"], "metal": COLOURS["silver"], "plastic": COLOURS["white"], "ceramic": COLOURS["white"],
    "fabric": COLOURS["beige"], "paper": COLOURS["kraft"], "glass": COLOURS["clear"]}

# Multi-word colour names, longest first, as token tuples.
_MULTI = sorted((tuple(k.split()) for k in COLOURS if " " in k), key=len, reverse=True)


@dataclass(frozen=True)
class Appearance:
    """A description reduced to what a texture synthesiser needs. Colours are sRGB in [0, 1]."""

    material: str                       # wood | metal | plastic | ceramic | fabric | paper | glass
    base: RGB
    patterns: tuple[str, ...] = ()     # in order of mention: stripes dots checks grain marble speckle labels crackle
    pattern_colours: dict[str, tuple[RGB, ...]] = field(default_factory=dict)
    wear: float = 0.1                   # 0 (pristine) .. 1 (heavily worn)
    finish: str | None = None           # glossy | satin | matte | None
    painted: bool = False               # a painted/coated surface: never metallic
    brushed: bool = False
    rust: bool = False
    material_found: bool = False        # False when the material is the fallback (plastic)
    material_word: str | None = None    # the word that named the material ("leather", "oak", ...)
    label_style: str = "band"           # band (a wrapped label) | sticker (a small patch) | logo (marks only)
    colours: tuple[RGB, ...] = ()       # every colour mentioned, in order

    def summary(self) -> dict:
        """JSON-friendly record (colours as #rrggbb)."""
        return {"material": self.material, "material_word": self.material_word, "base": to_hex(self.base),
                "patterns": list(self.patterns),
                "wear": round(self.wear, 3), "finish": self.finish}


def to_hex(rgb: RGB) -> str:
    return "#" + "".join(f"{int(round(max(0.0, min(1.0, c)) * 255)):02x}" for c in rgb)


def tokenize(text: str) -> list[str]:
    """Lower-case word tokens; hyphens split words ("off-white" -> "off", "white")."""
    text = text.lower().replace("\u2019", "'").replace("-", " ")
    return re.findall(r"[a-z0-9]+", text)


def _modify(rgb: RGB, kind: str, amount: float) -> RGB:
    r, g, b = rgb
    grey = 0.299 * r + 0.587 * g + 0.114 * b
    if kind == "tint":
        out = [c + (1.0 - c) * amount for c in rgb]
    elif kind == "shade":
        out = [c * (1.0 - amount * 0.8) for c in rgb]
    elif kind == "vivid":
        out = [grey + (c - grey) * (1.0 + amount) for c in rgb]
    elif kind == "mute":
        out = [c + (grey - c) * amount for c in rgb]
    else:  # mix_red
        out = [r + (0.7 - r) * amount, g * (1 - amount), b * (1 - amount)]
    return tuple(float(min(1.0, max(0.0, c))) for c in out)  # type: ignore[return-value]


def _find_colours(tokens: list[str]) -> list[tuple[int, int, RGB]]:
    """(first token, last token, colour) of each colour phrase; consecutive colour words blend into one."""
    hits: list[tuple[int, int, RGB]] = []
    i = 0
    while i < len(tokens):
        match = None
        for m in _MULTI:
            if tuple(tokens[i:i + len(m)]) == m:
                match = (i, i + len(m), COLOURS[" ".join(m)])
                break
        if match is None and tokens[i] in COLOURS:
            match = (i, i + 1, COLOURS[tokens[i]])
        if match is None:
            i += 1
            continue
        start, end, rgb = match
        j = start - 1
        while j >= 0 and tokens[j] in MODIFIERS:
            rgb = _modify(rgb, *MODIFIERS[tokens[j]])
            j -= 1
        if hits and hits[-1][1] == start:        # "honey brown", "blue grey": one blended colour
            s0, _, rgb0 = hits.pop()
            rgb = tuple((a + b) / 2 for a, b in zip(rgb0, rgb))  # type: ignore[assignment]
            start = s0
        hits.append((start, end, rgb))
        i = end
    return [(s, e - 1, rgb) for s, e, rgb in hits]


def colour_of(phrase: str) -> RGB | None:
    """The first colour named in ``phrase`` ("pale sky blue" -> its sRGB), or None."""
    hits = _find_colours(tokenize(phrase))
    return hits[0][2] if hits else None


def _negated(tokens: list[str], i: int) -> bool:
    return any(t in NEGATIONS for t in tokens[max(0, i - 3):i])


# Pattern words that own a colour ("grey veins", "white label"); others ("marble", "printed", "grain") describe the
# surface and leave colours to the base.
COLOUR_OWNERS = {
    "marble": {"veins", "veined", "veining"},
    "labels": {"label", "labels", "labelled", "labeled", "sticker", "stickers", "logo", "logos", "lettering",
               "text", "print", "brand", "branding", "writing", "typography", "barcode"},
    "grain": set(),
    "crackle": set(),
}
_LINKS = {"with", "in", "of"}
# Words that may sit between a colour and its pattern word ("blue polka dots", "red printed label").
_SOFT_WORDS = set(MODIFIERS) | {"thin", "thick", "small", "large", "tiny", "little", "big", "broad", "wide",
                                "narrow", "fine", "bold", "soft", "subtle", "faint", "horizontal", "vertical",
                                "diagonal", "polka", "printed", "paper", "alternating", "two", "three", "few",
                                "contrasting", "glossy", "matte", "neat", "irregular", "gingham", "plaid", "marble",
                                "wavy", "dark", "light"}


def _assign_pattern_colours(tokens: list[str], colours: list[tuple[int, int, RGB]],
                            hits: list[tuple[str, int]]) -> tuple[dict[str, tuple[RGB, ...]], set[int]]:
    """Colours owned by patterns, and the start indices of the claimed colour phrases.

    A pattern word owns the nearest colour before it when at most one word other than size/shape adjectives sits
    between ("thin cobalt blue stripes", "blue polka dots"); stripes and checks also own a colour joined to that
    one by "and" ("red and white checked"). Failing that, after a linking word, it owns the colour right after
    it ("flecked with gold", "stripes in red"). The first owning occurrence of a pattern wins.
    """
    claimed: set[int] = set()
    out: dict[str, tuple[RGB, ...]] = {}
    for name, pos in hits:
        if name in out:
            continue
        owners = COLOUR_OWNERS.get(name)
        if owners is not None and tokens[pos] not in owners:
            continue
        picked: list[tuple[int, RGB]] = []
        before = [(s, e, c) for s, e, c in colours if e < pos and s not in claimed]
        if before:
            s, e, c = before[-1]
            if sum(t not in _SOFT_WORDS for t in tokens[e + 1:pos]) <= 1:
                picked.append((s, c))
                if name in ("checks", "stripes") and len(before) > 1:
                    s2, e2, c2 = before[-2]
                    if tokens[e2 + 1:s] and all(t in ("and", "or") or t in MODIFIERS for t in tokens[e2 + 1:s]):
                        picked.insert(0, (s2, c2))
        if not picked and pos + 1 < len(tokens) and tokens[pos + 1] in _LINKS:
            picked = [(s, c) for s, e, c in colours if pos + 2 <= s <= pos + 3 and s not in claimed][:1]
        if picked:
            claimed.update(s for s, _ in picked)
            out[name] = tuple(c for _, c in picked)
    return out, claimed


def parse_description(text: str) -> Appearance:
    """Structured appearance of ``text``; never fails (unknown words are ignored, defaults fill the gaps)."""
    tokens = tokenize(text)
    colours = _find_colours(tokens)
    material, mat_pos, material_word = None, None, None
    patterns: list[tuple[str, int]] = []
    pattern_hits: list[tuple[str, int]] = []   # every non-negated occurrence of a pattern word
    wear, new = 0.0, False
    finish = None
    painted = brushed = rust = False
    for i, t in enumerate(tokens):
        neg = _negated(tokens, i)
        if t in MATERIAL_WORDS and material is None and not neg:
            material, mat_pos, material_word = MATERIAL_WORDS[t], i, t
        if t == "brand" and tokens[i + 1:i + 2] == ["new"]:    # "brand-new" is wear, not a label
            t = "new"
        if t in PATTERN_WORDS and not neg:
            pattern_hits.append((PATTERN_WORDS[t], i))
            if PATTERN_WORDS[t] not in [p for p, _ in patterns]:
                patterns.append((PATTERN_WORDS[t], i))
        if t in WEAR_WORDS and not neg:
            wear += WEAR_WORDS[t]
            rust = rust or t in ("rusty", "rusted")
        if t in NEW_WORDS and not neg:
            new = True
        if t in FINISH_WORDS and finish is None and not neg:
            finish = FINISH_WORDS[t]
        painted = painted or t in PAINT_WORDS
        brushed = brushed or t == "brushed"
    material_found = material is not None
    words = {t for i, t in enumerate(tokens) if PATTERN_WORDS.get(t) == "labels" and not _negated(tokens, i)}
    if words & {"label", "labels", "labelled", "labeled", "lettering", "text", "writing", "typography"}:
        label_style = "band"
    elif words & {"sticker", "stickers", "barcode"}:
        label_style = "sticker"
    elif words & {"logo", "logos", "brand", "branding"}:
        label_style = "logo"
    else:
        label_style = "band"
    material = material or "plastic"
    if new:
        wear = min(wear, 0.05)
    elif wear == 0.0:
        wear = 0.1
    wear = min(1.0, wear)

    pattern_colours, claimed = _assign_pattern_colours(tokens, colours, pattern_hits)
    free = [(s, e, c) for s, e, c in colours if s not in claimed]
    base = None
    if mat_pos is not None:   # the colour right next to the material word: "white porcelain", "oak in honey"
        near = sorted((min(abs(s - mat_pos), abs(e - mat_pos)), s, c) for s, e, c in free)
        if near and near[0][0] <= 4:
            base = near[0][2]
    if base is None:
        base = free[0][2] if free else DEFAULT_COLOURS[material]
    return Appearance(material=material, base=base, patterns=tuple(p for p, _ in patterns),
                      pattern_colours=pattern_colours, wear=wear, finish=finish, painted=painted,
                      brushed=brushed, rust=rust, material_found=material_found, material_word=material_word,
                      label_style=label_style,
                      colours=tuple(c for _, _, c in colours))
