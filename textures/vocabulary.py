"""Curated vocabularies for the offline ``template`` language-model backend.

Every colour, material, pattern, finish and wear word used here is one that textures/appearance.py parses, so a
template description always turns into the texture it describes (a test checks this over many seeds).
Bump ``VOCAB_VERSION`` whenever the lists change: it is the backend's ``model`` and so part of every cache key.
"""
from __future__ import annotations

VOCAB_VERSION = "vocab-v1"

# Per material: noun phrases (what the object is made of), colours that suit it, finishes, and the pattern that
# comes naturally with the material (e.g. grain for wood) in addition to the family's patterns.
MATERIALS: dict[str, dict[str, list[str]]] = {
    "wood": {
        "nouns": ["oak", "walnut", "beech wood", "birch plywood", "bamboo", "pine", "maple", "teak",
                  "painted wood"],
        "colours": ["honey brown", "dark walnut brown", "light tan", "warm caramel", "natural beige",
                    "reddish mahogany", "pale birch", "chocolate brown", "grey"],
        "finishes": ["oiled", "varnished", "lacquered", "matte", "waxed", "unfinished"],
        "own_patterns": ["grain", "grain", "grain"],
    },
    "metal": {
        "nouns": ["stainless steel", "anodised aluminium", "brass", "copper", "cast iron",
                  "chrome-plated steel", "powder-coated steel", "aluminium", "tin"],
        "colours": ["silver", "steel grey", "gunmetal", "gold", "copper", "bronze", "matte black",
                    "deep red", "navy blue", "olive green"],
        "finishes": ["brushed", "polished", "satin", "matte", "mirror-polished"],
        "own_patterns": [],
    },
    "plastic": {
        "nouns": ["plastic", "ABS plastic", "polypropylene", "soft-touch plastic", "acrylic",
                  "rubberised plastic", "vinyl"],
        "colours": ["bright red", "sky blue", "lemon yellow", "lime green", "orange", "white", "black",
                    "charcoal", "teal", "pink", "purple", "mint green", "light grey", "royal blue", "coral"],
        "finishes": ["glossy", "matte", "satin", "semi-gloss", "textured"],
        "own_patterns": [],
    },
    "ceramic": {
        "nouns": ["glazed ceramic", "porcelain", "stoneware", "earthenware", "terracotta", "enamel"],
        "colours": ["white", "cream", "ivory", "sage green", "cobalt blue", "terracotta", "pale blue",
                    "mustard yellow", "charcoal", "blush pink", "turquoise", "sand"],
        "finishes": ["glossy", "satin", "matte", "glazed", "crackle-glazed"],
        "own_patterns": ["speckle"],
    },
    "fabric": {
        "nouns": ["cotton canvas", "denim", "linen", "wool felt", "knitted wool", "nylon", "leather",
                  "suede", "corduroy", "tweed"],
        "colours": ["navy blue", "heather grey", "olive green", "burgundy", "mustard yellow", "tan", "black",
                    "cream", "denim blue", "forest green", "rust orange", "chocolate brown"],
        "finishes": ["soft", "matte", "tightly woven", "coarse", "durable"],
        "own_patterns": [],
    },
    "paper": {
        "nouns": ["corrugated cardboard", "kraft paper", "printed cardboard", "paperboard", "recycled paper",
                  "coated card"],
        "colours": ["kraft brown", "white", "off-white", "beige", "bright red", "royal blue", "yellow",
                    "black", "green", "orange"],
        "finishes": ["matte", "glossy", "uncoated", "satin"],
        "own_patterns": ["labels", "labels"],
    },
    "glass": {
        "nouns": ["glass", "tinted glass", "thick glass", "crystal glass", "recycled glass"],
        "colours": ["clear", "amber", "bottle green", "cobalt blue", "smoky grey", "pale aqua"],
        "finishes": ["glossy", "polished", "frosted"],
        "own_patterns": [],
    },
}

# Colours for patterns, labels and second tones, chosen to contrast with most bases.
ACCENT_COLOURS = ["white", "black", "red", "navy blue", "yellow", "gold", "green", "orange", "cream",
                  "light blue", "burgundy", "teal", "charcoal", "pink", "silver"]

# Category families: which tags belong (substring match on the normalized tag), material weights, and patterns.
FAMILIES: dict[str, dict] = {
    "kitchenware": {
        "tags": ["mug", "cup", "bowl", "plate", "pot", "pan", "kettle", "jar", "teapot", "spoon", "fork", "knife",
                 "bottle", "vase", "pitcher", "jug", "saucer", "tray", "dish", "glass", "tumbler", "flask",
                 "spatula", "ladle", "colander", "grater", "canister", "thermos", "lid"],
        "materials": {"ceramic": 4, "glass": 1.5, "metal": 2, "plastic": 1.5, "wood": 1},
        "patterns": ["stripes", "dots", "speckle", "marble", "checks", "labels", "plain", "plain"],
    },
    "container": {
        "tags": ["box", "carton", "package", "can", "tin", "crate", "case", "bin", "basket", "container",
                 "packet", "pouch", "tube", "bucket", "chest", "cereal", "toolbox"],
        "materials": {"paper": 4, "metal": 2.5, "plastic": 2.5, "wood": 1},
        "patterns": ["labels", "labels", "labels", "stripes", "checks", "dots", "plain"],
    },
    "tool": {
        "tags": ["hammer", "screwdriver", "wrench", "spanner", "pliers", "drill", "saw", "clamp", "tape",
                 "scissors", "chisel", "mallet", "level", "knife", "cutter", "trowel", "shovel", "tool"],
        "materials": {"metal": 4.5, "plastic": 3.5, "wood": 2},
        "patterns": ["labels", "stripes", "plain", "plain", "speckle"],
    },
    "toy": {
        "tags": ["toy", "block", "figure", "figurine", "car", "truck", "doll", "puzzle", "lego", "train",
                 "robot", "dinosaur", "teddy", "duck", "animal", "plush", "rattle", "top"],
        "materials": {"plastic": 6, "wood": 2.5, "fabric": 1.5},
        "patterns": ["dots", "stripes", "checks", "labels", "plain", "speckle"],
    },
    "sports": {
        "tags": ["ball", "racket", "bat", "helmet", "glove", "frisbee", "puck", "shuttlecock", "dumbbell",
                 "skateboard", "cone"],
        "materials": {"plastic": 4, "fabric": 3, "metal": 1},
        "patterns": ["stripes", "stripes", "labels", "checks", "plain"],
    },
    "electronics": {
        "tags": ["phone", "remote", "mouse", "keyboard", "camera", "speaker", "headphone", "controller",
                 "charger", "router", "radio", "calculator", "laptop", "tablet", "console", "battery", "lamp",
                 "flashlight", "torch", "clock", "watch"],
        "materials": {"plastic": 6, "metal": 3.5, "glass": 0.5},
        "patterns": ["labels", "labels", "plain", "plain", "speckle", "stripes"],
    },
    "stationery": {
        "tags": ["pen", "pencil", "book", "notebook", "stapler", "ruler", "eraser", "marker", "folder",
                 "binder", "envelope", "sharpener", "crayon", "brush", "highlighter"],
        "materials": {"paper": 3.5, "plastic": 4, "wood": 1.5, "metal": 1},
        "patterns": ["labels", "stripes", "checks", "dots", "plain"],
    },
    "apparel": {
        "tags": ["shoe", "sneaker", "boot", "hat", "cap", "bag", "backpack", "wallet", "purse", "sock",
                 "scarf", "slipper", "belt"],
        "materials": {"fabric": 7, "plastic": 1.5, "metal": 0.5},
        "patterns": ["stripes", "checks", "dots", "plain", "plain", "labels"],
    },
    "decor": {
        "tags": ["candle", "frame", "planter", "figurine", "statue", "ornament", "sculpture", "bookend",
                 "coaster", "chair", "stool", "table", "shelf"],
        "materials": {"ceramic": 3, "wood": 3, "metal": 2, "glass": 1, "plastic": 1},
        "patterns": ["marble", "speckle", "stripes", "plain", "grain"],
    },
    "generic": {
        "tags": [],
        "materials": {"plastic": 3, "metal": 2, "wood": 2, "ceramic": 1.5, "fabric": 1, "paper": 1, "glass": 0.5},
        "patterns": ["stripes", "dots", "checks", "speckle", "marble", "labels", "plain", "plain"],
    },
}

# Pattern clauses; {accent} and {accent2} are colour names, {tag} the category tag.
PATTERN_PHRASES: dict[str, list[str]] = {
    "stripes": ["with {accent} stripes", "with thin {accent} pinstripes", "banded with broad {accent} stripes",
                "with two {accent} stripes around the middle", "with alternating {accent} and {accent2} stripes"],
    "dots": ["covered in small {accent} polka dots", "with scattered {accent} dots",
             "dotted with little {accent} spots"],
    "checks": ["with a {accent} and {accent2} checkered pattern", "in a {accent} gingham check",
               "with a {accent} plaid pattern"],
    "grain": ["showing a pronounced wood grain", "with a fine straight grain",
              "with a visible open grain and a few knots"],
    "marble": ["with {accent} marble veining", "marbled with soft {accent} veins"],
    "speckle": ["with fine {accent} speckles", "flecked with {accent}", "with a speckled {accent} finish"],
    "labels": ["with a printed {accent} label band", "with a {accent} logo printed on the side",
               "with a {accent} paper label carrying black lettering", "with a small {accent} sticker"],
    "plain": ["with a smooth, even surface", "in a single solid colour", "with crisp, simple lines"],
}

# Wear clauses by level (low, medium, high). Each uses words the parser maps to a wear amount.
# Wear clauses by level (low, medium, high), usable after a comma or "It is". Each uses words the parser maps
# to a wear amount.
WEAR_PHRASES: list[list[str]] = [
    ["like new", "clean and pristine", "brand-new and spotless"],
    ["lightly scuffed along the edges", "slightly faded from sunlight", "marked by a few fine scratches",
     "gently worn from daily use"],
    ["heavily worn, scratched and stained", "chipped at the edges, faded and weathered",
     "scuffed and dirty from years of use", "distressed and scratched all over"],
]

# Noun phrases whose colour is part of the noun (a brass object is brass-coloured); others use the material's list.
NOUN_COLOURS: dict[str, list[str]] = {
    "oak": ["honey brown", "light tan", "warm caramel"],
    "walnut": ["dark walnut brown", "chocolate brown"],
    "bamboo": ["natural beige", "pale birch", "light tan"],
    "pine": ["light tan", "honey brown", "natural beige"],
    "maple": ["pale birch", "natural beige", "warm caramel"],
    "teak": ["warm caramel", "honey brown", "reddish mahogany"],
    "painted wood": ["bright red", "sky blue", "lemon yellow", "mint green", "white", "navy blue", "orange"],
    "stainless steel": ["silver", "steel grey"],
    "aluminium": ["silver", "light grey"],
    "brass": ["gold", "brass"],
    "copper": ["copper"],
    "cast iron": ["black", "charcoal", "gunmetal"],
    "chrome-plated steel": ["silver", "chrome"],
    "tin": ["silver", "gold", "bright red", "royal blue"],
    "terracotta": ["terracotta", "rust orange"],
    "denim": ["denim blue", "navy blue", "light blue", "black"],
    "leather": ["tan", "chocolate brown", "black", "burgundy", "caramel"],
    "suede": ["tan", "sand", "olive green", "chocolate brown"],
    "kraft paper": ["kraft brown"],
    "corrugated cardboard": ["kraft brown", "kraft brown", "white"],
}

LABEL_PHRASES: list[str] = ["a small {accent} logo is printed near the base",
                            "a {accent} label with black text wraps around it",
                            "a barcode sticker sits on the back", "a {accent} brand name is printed on the front"]
