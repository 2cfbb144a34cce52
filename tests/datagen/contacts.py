"""What the physics tests assert about the contacts of a settled pile, in one place, so that the check is itself
tested on meshes built to touch, sink into or miss each other (``tests/datagen/test_pile_check.py``)."""
from __future__ import annotations

import trimesh

from datagen.pile_check import pair_depths

MAX_DEPTH = 3e-3
"""Metres: the deepest one settled object may reach into another (README, "Tests")."""
TOUCH_GAP = 2e-3
"""Metres: the widest vertex-to-surface gap of a pair that rests on each other. Bullet keeps resting hulls two
collision margins apart (0.5 mm each); the rest is room for the vertices of curved surfaces, which miss the very
point of contact."""


def assert_contacts(world: list[trimesh.Trimesh], min_touching: int = 0) -> dict[tuple[int, int], float]:
    """Assert that no two of the posed meshes ``world`` interpenetrate deeper than :data:`MAX_DEPTH` and that at
    least ``min_touching`` pairs touch (within :data:`TOUCH_GAP`); returns the depths of the pairs measured
    (:func:`datagen.pile_check.pair_depths`)."""
    depths = pair_depths(world, reach=TOUCH_GAP)
    for (i, j), d in sorted(depths.items()):
        assert d < MAX_DEPTH, f"objects {i} and {j} interpenetrate by {d * 1000:.1f} mm (at most {MAX_DEPTH * 1000:g})"
    touching = sorted(p for p, d in depths.items() if d > -TOUCH_GAP)
    gaps = {p: round(-d * 1000, 1) for p, d in sorted(depths.items())}
    assert len(touching) >= min_touching, \
        f"{len(touching)} pairs touch {touching}, expected at least {min_touching} (gaps in mm: {gaps})"
    return depths
